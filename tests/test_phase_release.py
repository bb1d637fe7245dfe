"""Release's decisions on the fake bus: refuse a split, open, move away, close again."""

from __future__ import annotations

import numpy as np
import pytest

from bus.catalogue import JOINT_COMMAND, LATCH_COMMAND, TOPOLOGY
from bus.proto import polybot_pb2 as pb
from coordinator.docking.phase import Done, Failed
from coordinator.docking.release import Release
from coordinator.kinematics import DHChain
from physics.parts.geometry import transform
from tests.docking_fakes import Rig, rigs, run_phase  # noqa: F401 (rigs: a fixture)

RELEASED = Done(pb.METHOD_RELEASE, "latch opened and the plate moved away")


def docked(rigs, scenario: str, release: tuple[int, int], **options: object) -> Rig:
    """A rig whose faces are docked (at contact, joined in the robot's topology)."""
    task = {"release": release, **options.pop("task", {})}
    rig = rigs(scenario, task=task, **options)
    rig.modules.place(0.0)
    for _ in range(rig.config.state_every_ticks):
        rig.tick()
    rig.resume()
    rig.ctx.change_topology(rig.ctx.moving_face, rig.ctx.target_face, joined=True)
    return rig


def latch_actions(rig: Rig) -> list[tuple[int, int, int]]:
    return [(c.target_module, c.face, c.action) for c in rig.bus.sent(LATCH_COMMAND)]


def test_an_undock_that_would_split_the_robot_is_refused(rigs) -> None:
    rig = docked(rigs, "g3_dock_7_1", (7, 1))
    assert run_phase(rig, Release()) == Failed(pb.REASON_RELEASE_SPLITS)
    assert latch_actions(rig) == [] and rig.bus.sent(JOINT_COMMAND) == []


def test_undocking_opens_both_latches_backs_away_and_closes_them(rigs) -> None:
    rig = docked(rigs, "g3_dock_7_1", (7, 1), task={"allow_split": True}, latch_open_s=1.5)
    t_m = rig.ctx.poses()[0]
    result = run_phase(rig, Release())

    assert result == RELEASED
    open_, close = pb.LATCH_ACTION_OPEN, pb.LATCH_ACTION_CLOSE
    assert latch_actions(rig) == [(7, 1, open_), (8, 1, open_), (7, 1, close), (8, 1, close)]
    moves = rig.bus.sent(JOINT_COMMAND)
    latches = rig.bus.sent(LATCH_COMMAND)
    assert moves[0].header.stamp_ns >= latches[0].header.stamp_ns + 1.5e9   # opened first
    assert latches[-1].header.stamp_ns >= moves[-1].header.stamp_ns        # closed after
    (goal,) = rig.bus.ik_goals()
    np.testing.assert_allclose(goal, t_m @ transform((-rig.ctx.profile.back_off_m, 0.0, 0.0)),
                               atol=1e-9)
    assert rig.modules.offset()[0] == pytest.approx(rig.ctx.profile.back_off_m, abs=5e-4)
    undone = rig.bus.sent(TOPOLOGY)[-1]
    assert (undone.module_a, undone.module_b, undone.joined) == (7, 8, False)


def test_a_latch_that_will_not_open_fails_stuck_and_nothing_moves(rigs) -> None:
    rig = docked(rigs, "g3_dock_7_1", (7, 1), task={"allow_split": True}, opens=False,
                 profile={"sma_wait_s": 2.0})
    result = run_phase(rig, Release())
    assert isinstance(result, Failed) and result.reason == pb.REASON_LATCH_STUCK
    assert result.value > 2.0 and result.limit == 2.0
    assert rig.bus.sent(JOINT_COMMAND) == []


def test_releasing_a_mount_lifts_the_grown_arms_new_tip_off_its_frame(rigs) -> None:
    rig = docked(rigs, "g2_grow_arm", (7, 0))
    mover, target = rig.ctx.model.mover, rig.ctx.model.chains[rig.ctx.target]
    grown = rig.ctx.model.grown(rig.ctx.orientation)
    tip = grown.fk(DHChain.join_angles(rig.ctx.theta(mover), rig.ctx.theta(target)))
    result = run_phase(rig, Release())

    assert result == RELEASED
    open_, close = pb.LATCH_ACTION_OPEN, pb.LATCH_ACTION_CLOSE
    assert latch_actions(rig) == [(7, 0, open_), (7, 0, close)]
    # Both chains' joints move, as one arm: its new tip (plate A of 7) backs off its frame.
    sent = {c.target_module: c.angle_rad for c in rig.bus.sent(JOINT_COMMAND)}
    assert set(sent) == set(mover.module_ids) | set(target.module_ids)
    theta = DHChain.join_angles([sent[m] for m in mover.module_ids],
                                [sent[m] for m in target.module_ids])
    np.testing.assert_allclose(grown.fk(theta)[:3, 3],
                               (tip @ transform((-rig.ctx.profile.back_off_m, 0, 0)))[:3, 3],
                               atol=1e-3)
    undone = rig.bus.sent(TOPOLOGY)[-1]
    assert (undone.module_a, undone.face_a, undone.joined) == (7, 0, False)
