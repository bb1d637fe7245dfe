"""Property tests over random chain layouts: segments and passive nodes, twists of
0/90/180/270 degrees, planar and 3-D, random joint angles and hardware draws.

(a) The robot's kinematic model and the MuJoCo world agree on every face pose,
    within what the drawn errors (encoder bias, backlash, connection slop) can
    move it; with the errors off, exactly, gravity loads included.
(b) Long range to a target the chain can reach ends inside medium range's
    acquisition region (whole runs: slow).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from coordinator.kinematics import DHChain
from coordinator.kinematics import feasibility as fz
from deploy.local_run import run_local
from physics.bounds import long_range_bound
from physics.model import build_model
from physics.parts.geometry import invert, rotation_angle, rpy_from_matrix, transform
from physics.parts.mating import mated_pose
from physics.scenario import Scenario, parse_scenario
from physics.variation import connection_slop, module_hardware

NO_SHRINK = [Phase.explicit, Phase.reuse, Phase.generate]    # a whole run per example
FAIL_FAST = {"out_of_reach", "beyond_joint_limits", "self_collision", "drive_overload"}


@st.composite
def layouts(draw: st.DrawFn, segments: tuple[int, int] = (1, 6), docking: bool = False
            ) -> dict[str, Any]:
    """A scenario of one chain: its elements, twists, base, seed, and the error scale.
    ``docking``: its tip a segment (plate B docks), a 3-D chain standing up."""
    planar = draw(st.booleans())
    links = ["segment"] * draw(st.integers(*segments))
    for _ in range(draw(st.integers(0, 2))):
        links.insert(draw(st.integers(1, len(links) - docking)), "node")
    twists = st.sampled_from([0, 180] if planar else [0, 90, 180, 270])
    alphas = [draw(twists) for _ in links[1:]]
    base_rpy = [0, 0, draw(st.sampled_from([0, 30, -90]))] if planar else \
        [draw(st.sampled_from([0, 90])), -90 if docking else draw(st.sampled_from([0, -90, -45])), 0]
    scale = draw(st.sampled_from([0.0, 1.0, 2.0]))
    return {"robot": "layout", "generation": "G3", "planar": planar,
            "seed": draw(st.integers(0, 2**16)),
            "errors": {"encoder_bias_deg": 0.2 * scale, "backlash_deg": 0.3 * scale,
                       "slop_deg": 0.15 * scale, "slop_mm": 0.1 * scale},
            "chain": [{"name": "arm", "base_rpy_deg": base_rpy, "links": links,
                       "alpha_deg": alphas}]}


def _model(sc: Scenario, index: int = 0) -> DHChain:
    """The chain as the coordinator builds it (coordinator/docking/robot_model.py)."""
    chain = sc.chains[index]
    base = transform(chain.base_position, [math.radians(v) for v in chain.base_rpy_deg])
    return DHChain.from_topology([(l.kind, l.module_id or None, l.alpha_deg)
                                  for l in chain.links], sc.generation.length, base,
                                 math.radians(sc.joint_limit_deg))


def _body_pos(m: mujoco.MjModel, d: mujoco.MjData, name: str) -> np.ndarray:
    return d.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)].copy()


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(raw=layouts(), data=st.data())
def test_the_kinematic_model_and_the_world_agree_on_every_face(raw: dict[str, Any],
                                                               data: st.DataObject) -> None:
    sc = parse_scenario(raw)
    built = build_model(sc)
    m, d = built.model, mujoco.MjData(built.model)
    chain = _model(sc)
    limit = math.radians(sc.joint_limit_deg)
    q = np.array(data.draw(st.lists(st.floats(-limit, limit), min_size=chain.n,
                                    max_size=chain.n)))
    hw = module_hardware(sc)
    # What the encoder says: the joint, plus the motor's place in the gearbox play, plus bias.
    play = np.array(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=chain.n,
                                       max_size=chain.n)))
    sensed = np.array([q[j] + play[j] * hw[mid].backlash_rad / 2 + hw[mid].encoder_bias_rad
                       for j, mid in enumerate(chain.module_ids)])
    for j, mid in enumerate(chain.module_ids):
        d.qpos[built.index.joint_qpos[mid]] = q[j]
    mujoco.mj_forward(m, d)

    # Where each error acts: a joint at its hinge, a connection's slop where it is bolted.
    arm = sc.chains[0]
    sources: list[tuple[int, np.ndarray, float, float]] = []   # (first link moved, at, rad, m)
    node = 0
    for i, link in enumerate(arm.links):
        if link.kind == "node":
            node += 1
            name = f"arm_node{node}"
        else:
            name = f"m{link.module_id}_a"
            j = chain.module_ids.index(link.module_id)
            sources.append((i + 0.5, _body_pos(m, d, f"m{link.module_id}_b"),
                            abs(sensed[j] - q[j]), 0.0))
        if i > 0:
            slop = connection_slop(sc, 0, i)
            sources.append((i, _body_pos(m, d, name), float(np.abs(slop.rpy_rad).sum()),
                            float(np.linalg.norm(slop.offset_m))))
    link_of = {mid: i for i, l in enumerate(arm.links) if l.kind == "segment"
               for mid in [l.module_id]}
    for j, mid in enumerate(chain.module_ids):
        for face, plate in ((("a", j), 0), (("b", j), 1)):
            site = built.index.plate_sites[(mid, plate)]
            world = np.eye(4)
            world[:3, :3] = d.site_xmat[site].reshape(3, 3)
            world[:3, 3] = d.site_xpos[site]
            model = chain.face_pose(sensed, face)
            where = link_of[mid] + (0.75 if plate else 0.25)   # plate B is past the hinge
            acting = [s for s in sources if s[0] <= where]
            bound_m = sum(rad * float(np.linalg.norm(world[:3, 3] - at)) + off
                          for _, at, rad, off in acting) * 1.1 + 1e-6
            bound_rad = sum(rad for _, _, rad, _ in acting) * 1.1 + 1e-6
            assert np.linalg.norm(model[:3, 3] - world[:3, 3]) <= bound_m, (mid, plate)
            assert rotation_angle(model[:3, :3].T @ world[:3, :3]) <= bound_rad, (mid, plate)
    if raw["errors"]["slop_mm"] == 0.0:
        # The gravity loads the feasibility check uses are the world's, exactly.
        loads = fz.gravity_loads(chain, q, sc.generation.mass)
        world = [d.qfrc_bias[built.index.joint_dof[mid]] for mid in chain.module_ids]
        assert np.allclose(-loads, world, atol=1e-9)


def _dock_raw(raw: dict[str, Any], chain: DHChain, theta: np.ndarray,
              target_id: int) -> dict[str, Any]:
    """``raw`` with a one-segment chain whose face waits 30 mm off the tip at ``theta``."""
    face = mated_pose(chain.fk(theta), 0, 0.030)
    single = DHChain.from_topology([("segment", target_id, 0)], chain.length)
    base = face @ invert(single.fk([0.0]))
    out = dict(raw, time={"max_duration_s": 15, "settle_s": 0.3})
    out["chain"] = raw["chain"] + [{
        "name": "wall", "base_position_mm": list(base[:3, 3] * 1000),
        "base_rpy_deg": [math.degrees(v) for v in rpy_from_matrix(base[:3, :3])],
        "links": ["segment"]}]
    out["task"] = {"kind": "dock", "moving": target_id - 1, "target": target_id,
                   "phases": ["long_range"], "max_speed_deg_s": 30}
    return out


@pytest.mark.slow
@settings(max_examples=6, deadline=None, derandomize=True, phases=NO_SHRINK,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(raw=layouts(segments=(3, 6), docking=True), data=st.data())
def test_long_range_to_a_reachable_target_ends_in_the_acquisition_region(
        raw: dict[str, Any], data: st.DataObject, tmp_path: Path) -> None:
    """Reachable: as the robot sees it, before it moves (within reach, the joint limits and
    the drives, clear of itself); otherwise it must fail at once with the reason."""
    raw = dict(raw, errors={})                              # the default hardware errors
    sc = parse_scenario(raw)
    chain = _model(sc)
    # Within 30 degrees: loads just under the drives' torque are not refused and not always
    # held on the way (coordinator/docking/profile.py, overload_fraction).
    theta = np.radians(data.draw(st.lists(st.floats(-30, 30), min_size=chain.n,
                                          max_size=chain.n)))
    if fz.clearance(chain, theta, fz.body_of(sc.generation.length, sc.generation.width,
                                            sc.generation.height, 1, 1, 1))[0] < 0.0:
        theta = theta / 3                                   # a target inside itself: uncurl
    dock = parse_scenario(_dock_raw(raw, chain, theta, max(chain.module_ids) + 1))
    summary = run_local(dock, "lockstep", tmp_path / f"run{data.draw(st.integers(0, 10**9))}",
                        record=False).summary
    phase = summary["phases"][0]
    if phase["ok"]:
        assert long_range_bound("G3").beyond(phase["end_error"]) == []
    else:
        assert phase["reason"] in FAIL_FAST, summary["failure"]
        assert phase["end_s"] == phase["start_s"]           # before anything moved
