"""Build the MuJoCo model of a scenario: chains of segments and passive nodes.

Frames follow the paper's DH convention. Each link's frame has x along the
chain and z along the hinge axis. A segment is two half-bodies: half A
(plate A at x = 0, facing back) and half B, hinged to A about z at x = L/2,
carrying plate B at x = L. The next link hangs off plate B, twisted about x
by the connection's alpha. Consecutive hinge axes are therefore L apart, and
(n + 1) L apart with n passive nodes between them, as in the paper.

Every plate has a site whose x axis is the plate's outward normal; those
sites are the plates' ground-truth poses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from physics.parts.geometry import matrix_from_quat, quat_from_rpy, quat_mul
from physics.plates import candidate_pairs, plate_body, plate_site
from physics.scenario import Chain, Scenario
from physics.variation import connection_slop
from physics.weld import SitePose, WeldSpec, weld_xml

ARMATURE = 0.01        # kg m^2: rotor inertia reflected through the gearbox (assumed)
JOINT_DAMPING = 0.5    # N m s/rad: gearbox friction and motor back-EMF (assumed)
SERVO_KP = 40.0        # N m/rad: the motor drive board's position loop (assumed)
SERVO_KV = 3.0         # N m s/rad
ALL_GROUPS = 0x7FFFFFFF
# The shell is rounded by the hinge so that, bent to the joint limit, one half
# never reaches past the other half's plate (a box the full width across
# would: at 90 degrees its side stands W/2 = 35 mm out, the plate only L/2 =
# 30 mm on G2). Collision shells are this much inside the plate plane.
SHELL_CLEARANCE_M = 0.003


def _fmt(values: np.ndarray | tuple[float, ...] | list[float]) -> str:
    return " ".join(f"{v:.9g}" for v in values)


@dataclass
class ModelIndex:
    """Where each module's parts live inside the compiled model."""

    joint_qpos: dict[int, int] = field(default_factory=dict)
    joint_dof: dict[int, int] = field(default_factory=dict)
    actuator: dict[int, int] = field(default_factory=dict)
    plate_sites: dict[tuple[int, int], int] = field(default_factory=dict)  # (module, face)


@dataclass
class BuiltModel:
    model: mujoco.MjModel
    index: ModelIndex
    xml: str


def build_xml(scenario: Scenario) -> str:
    gen = scenario.generation
    L, W, H, P = gen.length, gen.width, gen.height, gen.plate
    dt = scenario.time.physics_timestep_ms / 1000.0
    limit = math.radians(scenario.joint_limit_deg)
    half_mass = gen.mass / 2
    plate_t = 0.002
    parts: list[str] = []
    actuators: list[str] = []
    for ci, chain in enumerate(scenario.chains):
        group = 1 << (ci % 31)
        # Geoms of one chain do not collide with each other; other chains do.
        contact = f'contype="{group}" conaffinity="{ALL_GROUPS ^ group}"'
        slops = [connection_slop(scenario, ci, i) for i in range(len(chain.links))]
        parts.append(_chain_xml(chain, slops, L, W, H, P, plate_t, half_mass, limit, contact))
        for seg in chain.segments:
            m = seg.module_id
            actuators.append(
                f'<position name="m{m}_servo" joint="m{m}_hinge" kp="{SERVO_KP}" kv="{SERVO_KV}" '
                f'ctrlrange="{-limit:.6f} {limit:.6f}" forcerange="{-gen.torque_limit} '
                f'{gen.torque_limit}"/>'
            )
    return f"""<mujoco model="{scenario.robot}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{dt:.6f}" gravity="0 0 -9.81" integrator="implicitfast"/>
  <default>
    <joint armature="{ARMATURE}" damping="{JOINT_DAMPING}"/>
    <geom friction="0.6 0.01 0.001" solref="0.004 1"/>
  </default>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <asset>
    <material name="shell_g2" rgba="0.85 0.55 0.15 1"/>
    <material name="shell_g3" rgba="0.25 0.55 0.85 1"/>
    <material name="plate" rgba="0.2 0.2 0.2 1"/>
    <material name="node" rgba="0.6 0.6 0.6 1"/>
    <material name="frame" rgba="0.35 0.3 0.25 1"/>
  </asset>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1" directional="true"/>
    {"".join(parts)}
  </worldbody>
  <actuator>
    {"".join(actuators)}
  </actuator>
  {_contact_pairs(scenario)}
  {_with_mounts(weld_xml(_weld_specs(scenario)), scenario)}
</mujoco>
"""


def _weld_specs(scenario: Scenario) -> list[WeldSpec]:
    """An inactive weld for every candidate plate pair (physics/connectors.py)."""
    half = scenario.generation.length / 2
    pose = {0: SitePose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),   # plate A faces back
            1: SitePose((half, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))}
    return [WeldSpec(plate_body(a), plate_body(b), plate_site(a), plate_site(b),
                     pose[a[1]], pose[b[1]]) for a, b in candidate_pairs(scenario)]


def mount_weld_name(chain: Chain) -> str:
    """The weld that holds a latched chain's first plate to its frame."""
    return f"mount_{chain.name}"


def _with_mounts(equality: str, scenario: Scenario) -> str:
    """Add an active weld per latched chain: the first plate held at its frame (identity pose)."""
    welds = [f'<weld name="{mount_weld_name(c)}" body1="{c.name}_frame" '
             f'body2="m{c.segments[0].module_id}_a" relpose="0 0 0 1 0 0 0" active="true" '
             f'solref="0.004 1"/>'
             for c in scenario.chains if c.mount == "latched"]
    if not welds:
        return equality
    if not equality:
        return "<equality>" + "".join(welds) + "</equality>"
    return equality.replace("</equality>", "".join(welds) + "</equality>")


def _contact_pairs(scenario: Scenario) -> str:
    """Plates of one chain may still touch each other (a snake closing into a loop)."""
    chain_of = {s.module_id: ci for ci, c in enumerate(scenario.chains) for s in c.segments}
    pairs = [f'<pair geom1="{plate_site(a)}_geom" geom2="{plate_site(b)}_geom"/>'
             for a, b in candidate_pairs(scenario)
             if chain_of[a[0]] == chain_of[b[0]] and a[0] != b[0]]
    return f"<contact>{''.join(pairs)}</contact>" if pairs else ""


def frame_pose(chain: Chain) -> tuple[np.ndarray, np.ndarray]:
    """Where a chain's frame really is: (position, quaternion w x y z), the declared base
    moved by the chain's frame error (expressed in the declared base's axes)."""
    declared = quat_from_rpy(*(math.radians(v) for v in chain.base_rpy_deg))
    err_q = quat_from_rpy(*(math.radians(v) for v in chain.frame_error_rpy_deg))
    position = (np.asarray(chain.base_position)
                + matrix_from_quat(declared) @ np.asarray(chain.frame_error_position))
    return position, quat_mul(declared, err_q)


def _chain_xml(chain: Chain, slops: list, L: float, W: float, H: float, P: float, t: float,
               half_mass: float, limit: float, contact: str) -> str:
    base_position, quat = frame_pose(chain)
    shell = "shell_g2" if W > 0.06 else "shell_g3"
    across = min(W, L - 2 * SHELL_CLEARANCE_M)
    if chain.mount == "cradle":
        # A cradle under the first half leaves its plate A free to dock (a loop).
        holder = f'size="{L / 4 - t} {P / 2} 0.004" pos="{L / 4} 0 {-H / 2 - 0.004}"'
    else:   # the first plate bolted (or latched) against the frame
        holder = f'size="{L / 4} {P / 2} {P / 2}" pos="{-L / 4 - t} 0 0"'
    frame = (f'<body name="{chain.name}_frame" pos="{_fmt(base_position)}" '
             f'quat="{_fmt(quat)}"><geom type="box" {holder} material="frame" {contact}/>')
    opened = 1
    body: list[str] = [frame]
    latched = chain.mount == "latched"
    if latched:
        # Held by its first plate's latch (a weld, physics/connectors.py): the
        # chain is a free body beside its frame, not a child of it.
        body.append("</body>")
        opened = 0
    node_count = 0
    for i, link in enumerate(chain.links):
        alpha = math.radians(link.alpha_deg)
        q_alpha = np.array([math.cos(alpha / 2), math.sin(alpha / 2), 0.0, 0.0])
        along = 0.0 if i == 0 else (L if chain.links[i - 1].kind == "node" else L / 2)
        if i == 0 and latched:
            q, pos = _fmt(quat), _fmt(base_position)
        elif i == 0:  # bolted to its fixed frame: no slop
            q, pos = _fmt(q_alpha), "0 0 0"
        else:       # the interface plates' mechanical slop (physics/variation.py)
            slop = slops[i]
            q = _fmt(quat_mul(q_alpha, quat_from_rpy(*slop.rpy_rad)))
            pos = _fmt((along + slop.offset_m[0], slop.offset_m[1], slop.offset_m[2]))
        if link.kind == "node":
            node_count += 1
            body.append(
                f'<body name="{chain.name}_node{node_count}" pos="{pos}" quat="{q}">'
                f'<inertial pos="{L / 2} 0 0" mass="{half_mass}" diaginertia="1e-4 1e-4 1e-4"/>'
                f'<geom type="box" size="{L / 2} {L / 2} {L / 2}" pos="{L / 2} 0 0" '
                f'material="node" {contact}/>'
            )
            opened += 1
            continue
        m = link.module_id
        # Half A: plate A at x = 0, facing back along -x.
        free = f'<freejoint name="{chain.name}_mount"/>' if i == 0 and latched else ""
        body.append(
            f'<body name="m{m}_a" pos="{pos}" quat="{q}">{free}'
            f'<inertial pos="{L / 4} 0 0" mass="{half_mass}" '
            f'diaginertia="{_box_inertia(half_mass, L / 2, W, H)}"/>'
            f'<geom type="box" size="{L / 4 - t / 2} {across / 2} {H / 2}" pos="{L / 4 + t / 2} 0 0" '
            f'material="{shell}" {contact}/>'
            f'<geom name="m{m}_plate_a_geom" type="box" size="{t / 2} {P / 2} {P / 2}" '
            f'pos="{t / 2} 0 0" material="plate" {contact}/>'
            f'<site name="m{m}_plate_a" pos="0 0 0" quat="0 0 0 1" size="0.004"/>'
            # Half B, hinged about z at the centre of the segment.
            f'<body name="m{m}_b" pos="{L / 2} 0 0">'
            f'<joint name="m{m}_hinge" type="hinge" axis="0 0 1" range="{-limit:.6f} {limit:.6f}"/>'
            f'<inertial pos="{L / 4} 0 0" mass="{half_mass}" '
            f'diaginertia="{_box_inertia(half_mass, L / 2, W, H)}"/>'
            f'<geom type="box" size="{L / 4 - t / 2} {across / 2} {H / 2}" pos="{L / 4 - t / 2} 0 0" '
            f'material="{shell}" {contact}/>'
            f'<geom name="m{m}_plate_b_geom" type="box" size="{t / 2} {P / 2} {P / 2}" '
            f'pos="{L / 2 - t / 2} 0 0" material="plate" {contact}/>'
            f'<site name="m{m}_plate_b" pos="{L / 2} 0 0" size="0.004"/>'
        )
        opened += 2
    body.append("</body>" * opened)
    return "".join(body)


def _box_inertia(mass: float, x: float, y: float, z: float) -> str:
    return _fmt((mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12,
                 mass * (x * x + y * y) / 12))


def build_model(scenario: Scenario) -> BuiltModel:
    """Compile the scenario into a MuJoCo model and index its modules."""
    xml = build_xml(scenario)
    model = mujoco.MjModel.from_xml_string(xml)
    index = ModelIndex()
    for m in scenario.module_ids:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"m{m}_hinge")
        index.joint_qpos[m] = int(model.jnt_qposadr[jid])
        index.joint_dof[m] = int(model.jnt_dofadr[jid])
        index.actuator[m] = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"m{m}_servo")
        for face, name in ((0, "a"), (1, "b")):
            index.plate_sites[(m, face)] = mujoco.mj_name2id(
                model, mujoco.mjtObj.mjOBJ_SITE, f"m{m}_plate_{name}")
    return BuiltModel(model, index, xml)
