"""The MuJoCo model's geometry and the physics server's lockstep barrier."""

from __future__ import annotations

import math
import threading
import time
import uuid

import mujoco
import numpy as np
import pytest

from bus.catalogue import DRIVE, SENSES, SIM_STATUS, liveliness_key
from bus.errors import RunError
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from bus.transport import open_transport
from physics.model import build_model
from physics.scenario import parse_scenario
from physics.server import PhysicsServer
from tests.conftest import local_nodes, PERFECT


def scenario(links: list[str], alphas: list[int] | None = None, planar: bool = False,
             errors: dict | None = None, seed: int = 0, **time):
    n_seg = links.count("segment")
    raw = {"robot": "t", "generation": "G2", "planar": planar, "seed": seed,
           "errors": PERFECT if errors is None else errors,
           "time": {"max_duration_s": 1.0, **time},
           "chain": [{"name": "c", "links": links, "alpha_deg": alphas or [0] * (len(links) - 1),
                      "joint_deg": [0.0] * n_seg}]}
    return parse_scenario(raw)


def hinge_positions(sc) -> list[np.ndarray]:
    built = build_model(sc)
    data = mujoco.MjData(built.model)
    mujoco.mj_forward(built.model, data)
    out = []
    for m in sc.module_ids:
        jid = mujoco.mj_name2id(built.model, mujoco.mjtObj.mjOBJ_JOINT, f"m{m}_hinge")
        out.append((data.xanchor[jid].copy(), data.xaxis[jid].copy()))
    return out


def test_consecutive_hinges_are_one_module_length_apart() -> None:
    sc = scenario(["segment"] * 4)
    L = sc.generation.length
    joints = hinge_positions(sc)
    for (a, _), (b, _) in zip(joints, joints[1:]):
        assert np.linalg.norm(b - a) == pytest.approx(L, abs=1e-9)


def test_nodes_between_segments_add_one_length_each() -> None:
    """DH a = (n + 1) L with n passive nodes between two segments (paper III-A)."""
    sc = scenario(["segment", "node", "node", "segment"])
    (a, _), (b, _) = hinge_positions(sc)
    assert np.linalg.norm(b - a) == pytest.approx(3 * sc.generation.length, abs=1e-9)


def test_alpha_twists_the_next_hinge_axis() -> None:
    sc = scenario(["segment", "segment", "segment"], alphas=[90, 90])  # 90 + 90: the third axis is anti-parallel to the first
    (_, z1), (_, z2), (_, z3) = hinge_positions(sc)
    assert abs(np.dot(z1, z2)) == pytest.approx(0.0, abs=1e-9)
    assert abs(np.dot(z1, z3)) == pytest.approx(1.0, abs=1e-9)


def test_plate_sites_face_outwards_at_the_chain_ends() -> None:
    sc = scenario(["segment"] * 3)
    built = build_model(sc)
    data = mujoco.MjData(built.model)
    mujoco.mj_forward(built.model, data)
    L = sc.generation.length
    a = built.index.plate_sites[(1, 0)]
    b = built.index.plate_sites[(3, 1)]
    assert data.site_xpos[a] == pytest.approx([0, 0, 0], abs=1e-9)
    assert data.site_xpos[b] == pytest.approx([3 * L, 0, 0], abs=1e-9)
    assert data.site_xmat[a].reshape(3, 3)[:, 0] == pytest.approx([-1, 0, 0], abs=1e-9)
    assert data.site_xmat[b].reshape(3, 3)[:, 0] == pytest.approx([1, 0, 0], abs=1e-9)


def test_interface_slop_is_seeded_small_and_keeps_a_planar_robot_planar() -> None:
    straight = [np.linalg.norm(a) for a, _ in hinge_positions(scenario(["segment"] * 6))]
    first = hinge_positions(scenario(["segment"] * 6, errors={}, seed=1))
    again = hinge_positions(scenario(["segment"] * 6, errors={}, seed=1))
    other = hinge_positions(scenario(["segment"] * 6, errors={}, seed=2))
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(first, again))
    assert not all(np.array_equal(a[0], b[0]) for a, b in zip(first, other))
    tip_error = np.linalg.norm(first[-1][0] - np.array([straight[-1], 0, 0]))
    assert 1e-5 < tip_error < 0.01, "slop moves the tip, by millimetres"
    planar = hinge_positions(scenario(["segment"] * 6, planar=True, errors={}, seed=1))
    for anchor, axis in planar:
        assert anchor[2] == pytest.approx(0.0, abs=1e-12)
        assert abs(axis[2]) == pytest.approx(1.0, abs=1e-12)


class FakeModule:
    """Answers every tick that has its wires with a fixed setpoint, like a firmware that holds
    a pose."""

    def __init__(self, node: Node, module_id: int, setpoint: float) -> None:
        self.node, self.module_id, self.setpoint = node, module_id, setpoint
        self.ticks: list[int] = []
        node.subscribe(SENSES, self.on_senses)
        self.token = node.token(liveliness_key("t", "module", module_id))

    def on_senses(self, msg: pb.SenseFrame, key: str) -> None:
        if self.module_id not in [s.module for s in msg.senses]:
            return
        self.ticks.append(msg.tick)
        self.node.stamp_ns = msg.header.stamp_ns
        self.node.publish(DRIVE, pb.Drive(tick=msg.tick, setpoint_rad=self.setpoint,
                                          torque_limit_nm=5.0), module=self.module_id)


def own_part(frame: pb.SenseFrame, module: int) -> pb.Sense:
    """One module's wires in a tick's frame."""
    (part,) = [s for s in frame.senses if s.module == module]
    return part


def test_lockstep_runs_every_tick_with_every_module_and_applies_drives() -> None:
    sc = scenario(["segment", "segment"], planar=True)
    with local_nodes(3) as nodes:
        mods = [FakeModule(nodes[1], 1, 0.3), FakeModule(nodes[2], 2, -0.2)]
        server = PhysicsServer(nodes[0], sc, "lockstep")
        server.run()
        assert server.tick == sc.time.max_duration_s * 1000 / sc.time.control_period_ms
        for m in mods:
            assert m.ticks == list(range(server.tick))
        q = server.data.qpos
        assert q[server.index.joint_qpos[1]] == pytest.approx(0.3, abs=0.01)
        assert q[server.index.joint_qpos[2]] == pytest.approx(-0.2, abs=0.01)


def test_a_module_that_goes_away_leaves_the_barrier_and_its_motor_holds() -> None:
    sc = scenario(["segment", "segment"], planar=True)
    with local_nodes(3) as nodes:
        mods = [FakeModule(nodes[1], 1, 0.3), FakeModule(nodes[2], 2, -0.2)]
        server = PhysicsServer(nodes[0], sc, "lockstep")
        server.on_tick = lambda tick: nodes[2].close() if tick == 10 else None
        server.run()
        assert mods[1].ticks == list(range(10))
        assert len(mods[0].ticks) == server.tick
        assert server.data.qpos[server.index.joint_qpos[2]] == pytest.approx(-0.2, abs=0.01)


def test_a_silent_module_times_the_barrier_out_with_a_clear_error() -> None:
    sc = scenario(["segment"], planar=True)
    with local_nodes(2) as nodes:
        nodes[1].token(liveliness_key("t", "module", 1))  # alive, but never answers
        server = PhysicsServer(nodes[0], sc, "lockstep", barrier_timeout_s=0.3)
        with pytest.raises(RunError, match=r"modules \[1\] did not answer tick 0"):
            server.run()


def test_missing_modules_time_out_at_start() -> None:
    sc = scenario(["segment", "segment"], planar=True)
    node = Node(open_transport("local", channel=uuid.uuid4().hex), "t", 0)
    try:
        server = PhysicsServer(node, sc, "lockstep", start_timeout_s=0.3)
        with pytest.raises(RunError, match=r"waiting for modules \[1, 2\]"):
            server.run()
    finally:
        node.close()


def test_realtime_mode_keeps_to_the_wall_clock() -> None:
    sc = scenario(["segment"], planar=True, max_duration_s=0.5)
    statuses: list[pb.SimStatus] = []
    with local_nodes(3) as nodes:
        FakeModule(nodes[1], 1, 0.1)
        nodes[2].subscribe(SIM_STATUS, lambda m, k: statuses.append(m))
        server = PhysicsServer(nodes[0], sc, "realtime")
        t0 = time.monotonic()
        server.run()
        wall = time.monotonic() - t0
        assert wall == pytest.approx(0.5, abs=0.15)
        assert statuses[-1].state == pb.SIM_FINISHED
        assert statuses[-1].real_time_factor == pytest.approx(1.0, abs=0.3)


def test_stop_request_ends_the_run_at_its_stamp() -> None:
    sc = scenario(["segment"], planar=True)
    with local_nodes(3) as nodes:
        FakeModule(nodes[1], 1, 0.0)
        server = PhysicsServer(nodes[0], sc, "lockstep")

        def stop_once(tick: int) -> None:
            if tick == 3:
                from bus.catalogue import SIM_CONTROL

                nodes[2].publish(SIM_CONTROL, pb.SimControl(command=pb.SIM_STOP,
                                                            stop_at_ns=200_000_000, reason="test"))

        server.on_tick = stop_once
        server.run()
        assert server.sim_time_s == pytest.approx(0.2)
        assert not server.stop_late


def test_abort_from_another_thread_stops_promptly() -> None:
    sc = scenario(["segment"], planar=True, max_duration_s=60)
    with local_nodes(2) as nodes:
        FakeModule(nodes[1], 1, 0.0)
        server = PhysicsServer(nodes[0], sc, "realtime")
        threading.Timer(0.2, server.abort.set).start()
        t0 = time.monotonic()
        server.run()
        assert time.monotonic() - t0 < 1.0
        assert server.stop_reason == "interrupted"


def test_encoder_counts_follow_the_joint() -> None:
    sc = scenario(["segment"], planar=True)
    senses: list[pb.Sense] = []
    with local_nodes(2) as nodes:
        mod = FakeModule(nodes[1], 1, 0.5)
        nodes[1].subscribe(SENSES, lambda m, k: senses.append(own_part(m, 1)))
        server = PhysicsServer(nodes[0], sc, "lockstep")
        server.run()
        cpr = sc.generation.encoder_counts_per_rev
        assert senses[-1].encoder_counts == pytest.approx(0.5 * cpr / (2 * math.pi), abs=20)
        assert senses[0].encoder_counts == 0 and mod.ticks[0] == 0


@pytest.mark.parametrize("planar", [True, False])
def test_a_24_segment_g2_chain_holds_itself_only_when_planar(planar: bool) -> None:
    """Paper III-D: "the torque limits in the G2 modules would not support a chain
    that long in the non-planar case". Non-planar here: hinge axes horizontal."""
    raw = {"robot": "t", "generation": "G2", "planar": planar, "errors": PERFECT,
           "time": {"max_duration_s": 3.0},
           "chain": [{"name": "c", "links": ["segment"] * 24,
                      "base_rpy_deg": [0, 0, 0] if planar else [90, 0, 0]}]}
    sc = parse_scenario(raw)
    with local_nodes(25) as nodes:
        for m in range(1, 25):
            FakeModule(nodes[m], m, 0.0)
        server = PhysicsServer(nodes[0], sc, "lockstep")
        tip = server.index.plate_sites[(24, 1)]
        start = server.data.site_xpos[tip].copy()
        server.run()
        moved = np.linalg.norm(server.data.site_xpos[tip] - start)
        torques = [abs(server.data.actuator_force[server.index.actuator[m]]) for m in range(1, 25)]
        if planar:
            assert moved < 0.002, f"the planar chain moved its tip {moved * 1000:.1f} mm"
        else:
            assert moved > 0.3, f"the tip only sagged {moved * 1000:.0f} mm"
            assert max(torques) == pytest.approx(sc.generation.torque_limit, rel=1e-6)


def test_backlash_and_encoder_bias_make_the_encoder_disagree_with_the_joint() -> None:
    errors = {"encoder_bias_deg": 0.5, "backlash_deg": 1.0, "slop_deg": 0, "slop_mm": 0}
    sc = scenario(["segment"], planar=True, errors=errors, seed=3)
    senses: list[pb.Sense] = []
    with local_nodes(2) as nodes:
        FakeModule(nodes[1], 1, 0.3)
        nodes[1].subscribe(SENSES, lambda m, k: senses.append(own_part(m, 1)))
        server = PhysicsServer(nodes[0], sc, "lockstep")
        server.run()
        hw = server.hardware[1]
        cpr = sc.generation.encoder_counts_per_rev
        sensed = senses[-1].encoder_counts * 2 * math.pi / cpr
        true = server.data.qpos[server.index.joint_qpos[1]]
        assert sensed == pytest.approx(0.3, abs=2 * math.pi / cpr)   # the servo closes on it
        # approached from below: the output trails the motor by half the play
        assert true == pytest.approx(0.3 - hw.encoder_bias_rad - hw.backlash_rad / 2, abs=2e-3)
