"""Plates pressed together latch, stay welded through motion, and release.

A three-segment arm straightens until its tip plate presses on the plate of
a one-segment arm facing it; a test driver plays the coordinator (joint and
latch commands on the robot bus). Real firmware drives the joints, latches
and face-to-face IR; the physics server models pins, latches and welds.
"""

from __future__ import annotations

import math
import uuid

import numpy as np
import pytest

from bus.catalogue import FACE_CONTACT, JOINT_COMMAND, LATCH_COMMAND, LATCH_REPORT, TRUTH
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from bus.transport import open_transport
from deploy.flash import module_configs
from modules.face_talk import DETECTOR_OF_ORIENTATION
from modules.runtime import ModuleRuntime
from physics.parts.mating import PlatePose, seated_pose
from physics.parts.ir_model import PlateOptics, intensity_matrix
from physics.scenario import parse_scenario
from physics.server import PhysicsServer
from tests.conftest import PERFECT


def press_scenario(generation: str, duration_s: float):
    L = {"G2": 60.0, "G3": 50.0}[generation]
    # arm tip reaches x = L (1 + 2 cos(theta)) with joints (theta, -2 theta, theta):
    # the other plate sits where theta = 8 degrees, so straightening presses on it.
    plate_x = L * (1 + 2 * math.cos(math.radians(8)))
    return parse_scenario({
        "robot": "press", "generation": generation, "planar": True, "seed": 4,
        "errors": PERFECT, "time": {"max_duration_s": duration_s},
        "chain": [
            {"name": "arm", "links": ["segment"] * 3, "joint_deg": [30, -60, 30]},
            {"name": "single", "links": ["segment"], "base_position_mm": [plate_x + L, 0, 0],
             "base_rpy_deg": [0, 0, 180]},
        ],
    })


class Rig:
    """Physics, four real modules and a driver node on one local channel."""

    def __init__(self, generation: str, duration_s: float) -> None:
        self.sc = press_scenario(generation, duration_s)
        channel = uuid.uuid4().hex
        self.nodes = [Node(open_transport("local", channel=channel), "press", i) for i in range(6)]
        # The test plays the coordinator on the coordinator's (module 1's) own node: another
        # node sending in module 1's name would be refused by module 1 as an impostor.
        self.driver = self.nodes[1]
        self.modules = [ModuleRuntime(self.nodes[c.firmware.module_id], c)
                        for c in module_configs(self.sc)]
        self.server = PhysicsServer(self.nodes[0], self.sc, "lockstep")
        self.truths: list[pb.Truth] = []
        self.contacts: list[pb.FaceContact] = []
        self.latch_reports: list[pb.LatchReport] = []
        self.driver.subscribe(TRUTH, lambda m, k: self.truths.append(m))
        self.driver.subscribe(FACE_CONTACT, lambda m, k: self.contacts.append(m))
        self.driver.subscribe(LATCH_REPORT, lambda m, k: self.latch_reports.append(m))
        self.script: dict[int, list] = {}
        self.samples: list[tuple[float, float, bool]] = []   # (t, plate distance, held)
        self.server.on_tick = self._on_tick

    def at(self, t_s: float, fn) -> None:
        self.script.setdefault(round(t_s * 50), []).append(fn)

    def bend(self, theta_deg: float) -> None:
        """Joints (theta, -2 theta, theta), moved in proportion: the tip slides along x."""
        th = math.radians(theta_deg)
        for module, k in ((1, 1), (2, -2), (3, 1)):
            self.driver.publish(JOINT_COMMAND, pb.JointCommand(
                target_module=module, epoch=1, angle_rad=k * th,
                max_speed_rad_s=abs(k) * math.radians(5)), module=module)

    def latch(self, module: int, face: int, action: int) -> None:
        self.driver.publish(LATCH_COMMAND, pb.LatchCommand(
            target_module=module, epoch=1, face=face, action=action), module=module)

    def _on_tick(self, tick: int) -> None:
        self.driver.stamp_ns = tick * self.server.period_ns
        for fn in self.script.pop(tick, []):
            fn()
        data, idx = self.server.data, self.server.index
        a = data.site_xpos[idx.plate_sites[(3, 1)]]
        b = data.site_xpos[idx.plate_sites[(4, 1)]]
        held = any(c.held for c in self.server.connectors.connections())
        self.samples.append((tick / 50, float(np.linalg.norm(a - b)), held))

    def run(self) -> None:
        try:
            self.server.run()
        finally:
            for n in self.nodes:
                n.close()

    def held_between(self, t0: float, t1: float) -> list[bool]:
        return [h for t, _, h in self.samples if t0 <= t < t1]


def test_g3_presses_latch_passively_hold_through_motion_and_release() -> None:
    rig = Rig("G3", 40.0)
    rig.at(0.1, lambda: rig.bend(0))                      # straighten: press on the other plate
    rig.at(6.0, lambda: rig.bend(3))                      # pull while latched
    rig.at(10.0, lambda: (rig.latch(3, 1, pb.LATCH_ACTION_OPEN),
                          rig.latch(4, 1, pb.LATCH_ACTION_OPEN)))
    rig.at(24.0, lambda: rig.bend(25))                    # move apart with the latches open
    rig.run()
    first_held = next(t for t, _, h in rig.samples if h)
    assert first_held < 5.0, "the G3 latch is passive: pressing alone latches"
    assert all(rig.held_between(first_held, 10.0)), "the weld held through the pull"
    pulled = [d for t, d, _ in rig.samples if 7.0 <= t < 10.0]
    assert max(pulled) < 0.001, f"plates drifted {max(pulled) * 1000:.2f} mm apart while held"
    released = next(t for t, _, h in rig.samples if t > 10.0 and not h)
    assert 15.0 < released < 24.0, f"the SMA took {released - 10:.1f} s to open the latch"
    final = [d for t, d, _ in rig.samples][-1]
    assert final > 0.005, "the arm moved away after the release"
    assert not rig.truths[-1].connections, "ground truth: no connection left"
    states = {(r.header.src, r.state) for r in rig.latch_reports}
    assert (3, pb.LATCH_LATCHED) in states and (3, pb.LATCH_OPEN) in states


def test_g3_face_messages_name_the_peer_face_and_orientation() -> None:
    rig = Rig("G3", 6.0)
    rig.at(0.1, lambda: rig.bend(0))
    rig.run()
    seen = {(c.header.src, c.face): (c.peer_module, c.peer_face, c.orientation)
            for c in rig.contacts}
    assert seen[(3, 1)] == (4, 1, 0)
    assert seen[(4, 1)] == (3, 1, 0)


def test_g2_latch_must_be_opened_before_the_pins_pass() -> None:
    rig = Rig("G2", 40.0)
    rig.at(0.1, lambda: rig.bend(0))                       # press with the latches closed
    rig.at(4.0, lambda: rig.bend(12))                      # back off
    # "At this point the two latches are opened" (paper III-D): each plate's
    # latch must clear the other plate's pins.
    rig.at(5.0, lambda: (rig.latch(3, 1, pb.LATCH_ACTION_OPEN),
                         rig.latch(4, 1, pb.LATCH_ACTION_OPEN)))
    rig.at(16.0, lambda: rig.bend(5))                      # press again (gently), latches open
    rig.at(22.0, lambda: (rig.latch(3, 1, pb.LATCH_ACTION_CLOSE),
                          rig.latch(4, 1, pb.LATCH_ACTION_CLOSE)))
    rig.run()
    assert not any(rig.held_between(0.0, 22.0)), "no latching before the latch closes"
    held = [t for t, _, h in rig.samples if h]
    assert held, "the latch closed over seated pins"
    assert 22.0 < held[0] < 36.0, "it engages when the SMA has cooled"


@pytest.mark.parametrize("k", range(4))
def test_orientation_table_matches_the_g3_layout(k: int) -> None:
    """The firmware's detector -> orientation table agrees with the optics' geometry."""
    plate = PlateOptics.nominal("G3")
    a = PlatePose.of([0, 0, 0], np.eye(3))
    b = seated_pose(a, k, gap_m=0.002)
    light = intensity_matrix(plate, (a.position, a.rotation), plate, (b.position, b.rotation))
    assert int(np.argmax(light[0])) == DETECTOR_OF_ORIENTATION[k]


def test_a_latched_mount_holds_until_its_latch_opens_then_lets_go() -> None:
    """A chain's first plate on a latched mount: held by a weld while its latch is shut."""
    import mujoco

    from physics.connectors import ConnectorBank
    from physics.model import build_model

    sc = parse_scenario({
        "robot": "mount", "generation": "G2", "planar": False, "seed": 1, "errors": PERFECT,
        "chain": [{"name": "hung", "links": ["segment"], "base_position_mm": [0, 0, 500],
                   "mount": "latched"}]})
    built = build_model(sc)
    model, data = built.model, mujoco.MjData(built.model)
    bank = ConnectorBank(sc, model, data, built.index, {})
    mujoco.mj_forward(model, data)
    z0 = float(data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "m1_a")][2])

    def run(seconds: float, current: float) -> None:
        bank.set_currents(1, [pb.LatchDrive(face=0, sma_current_a=current)])
        for tick in range(int(seconds * 50)):
            for _ in range(sc.ticks_per_control):
                mujoco.mj_step(model, data)
            bank.step(tick / 50)

    run(2.0, 0.0)
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "m1_a")
    assert abs(float(data.xpos[body][2]) - z0) < 0.002, "the weld holds it on its frame"
    assert any(c.module_b == 0 and c.held for c in bank.connections())
    run(14.0, 0.25)                                      # heat the SMA: the latch opens
    assert not bank.mounts and not any(c.module_b == 0 for c in bank.connections())
    assert float(data.xpos[body][2]) < z0 - 0.1, "released, it falls"
