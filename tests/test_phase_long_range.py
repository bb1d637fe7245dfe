"""Long range's decisions on the fake bus: the IK goal, the joints' arrival, the failures, the spiral."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bus.catalogue import JOINT_COMMAND, SLOT_ASSIGN
from bus.proto import polybot_pb2 as pb
from coordinator.docking import long_range
from coordinator.docking.long_range import LongRange
from coordinator.docking.phase import Done, Failed
from physics.parts.geometry import invert, transform
from physics.parts.mating import mated_pose, nearest_orientation
from tests.docking_fakes import Rig, rigs, run_phase, shifted  # noqa: F401 (rigs: a fixture)


GUARDED = {"guard_min_joints": 1}
"""Six joints made to go by the standoff and the guarded close (faster fakes than 24)."""


def planned_goal(rig: Rig, lateral: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Where long range should aim, from the robot's own (declared) model."""
    t_m, t_t = rig.ctx.poses()
    k = nearest_orientation(t_m, t_t)
    return mated_pose(t_t @ transform((0.0, *lateral)), k, rig.ctx.gap)


def commanded_face(rig: Rig) -> np.ndarray:
    """The moving face where the last joint commands put it (the robot's model)."""
    angles = dict(rig.ctx.angles)
    for cmd in rig.bus.sent(JOINT_COMMAND):
        angles[cmd.target_module] = cmd.angle_rad
    return rig.ctx.model.poses(angles)[0]


def test_moves_to_the_ik_goal_and_is_done_when_the_joints_arrive(rigs) -> None:
    rig = rigs("g3_dock_7_1")                       # G3: one move, no standoff
    goal = planned_goal(rig)
    result = run_phase(rig, LongRange())

    assert result == Done(pb.METHOD_INVERSE_KINEMATICS, "each face sees the other")
    # The faces got their emitter slots before anything moved.
    slots = rig.bus.sent(SLOT_ASSIGN)
    assert {(s.target_module, s.face, s.slot) for s in slots} == {
        (rig.ctx.moving, 1, 0), (rig.ctx.target, rig.ctx.target_face[1], 1)}
    first_move = rig.bus.sent(JOINT_COMMAND)[0].header.stamp_ns
    assert all(s.header.stamp_ns <= first_move for s in slots)
    # One IK goal, the mated pose at the approach gap; the joints were sent there.
    (asked,) = rig.bus.ik_goals()
    np.testing.assert_allclose(asked, goal, atol=1e-6)
    np.testing.assert_allclose(commanded_face(rig)[:3, 3], goal[:3, 3], atol=2e-4)
    assert rig.modules.offset()[0] == pytest.approx(rig.ctx.profile.approach_gap_m, abs=5e-4)


@pytest.mark.parametrize("off_m", [0.030, -0.030])
def test_g2_closes_in_by_the_ir_where_the_model_is_wrong_along_the_normal(rigs, off_m) -> None:
    normal = rigs("g2_grow_arm").ctx.poses()[1][:3, 0]
    rig = rigs("g2_grow_arm", world=shifted("single", off_m * normal), profile=GUARDED)
    result = run_phase(rig, LongRange())

    assert isinstance(result, Done) and "far pairs' share crossed" in result.why
    # The truth ends at the approach gap; the model believes it 30 mm off.
    assert rig.modules.offset()[0] == pytest.approx(rig.ctx.gap, abs=3e-3)
    assert abs(rig.ctx.model_offset()[0] - rig.ctx.gap) == pytest.approx(0.030, abs=3e-3)


def test_a_joint_that_stops_short_fails_the_phase_with_its_figure(rigs) -> None:
    # Six joints for the 6-D goal: the others cannot make up for a stuck one.
    rig = rigs("g3_two_nodes_3d", stuck={2}, profile={"settle_s": 0.5})
    start = rig.modules.angles[2]
    result = run_phase(rig, LongRange())

    assert isinstance(result, Failed) and result.reason == pb.REASON_JOINTS_STALLED
    aimed = [c.angle_rad for c in rig.bus.sent(JOINT_COMMAND) if c.target_module == 2][-1]
    assert result.value == pytest.approx(math.degrees(abs(aimed - start)), abs=0.05)
    assert result.value > 2.0                       # beyond a loaded joint's sag
    assert result.limit == pytest.approx(math.degrees(rig.ctx.profile.move_tolerance_rad))


def test_a_target_out_of_reach_fails_before_anything_moves(rigs) -> None:
    rig = rigs("g2_grow_arm", declared=shifted("single", (0.3, 0.3, 0.0)))
    goal = planned_goal(rig)
    chain = rig.ctx.model.mover
    result = run_phase(rig, LongRange())

    assert result == Failed(pb.REASON_OUT_OF_REACH,
                            float(np.linalg.norm(goal[:3, 3] - chain.first_hinge)) * 1e3,
                            chain.reach * 1e3)
    assert result.value > result.limit
    assert rig.bus.sent(JOINT_COMMAND) == [] and rig.bus.sent(SLOT_ASSIGN) == []


def lateral_of(rig: Rig, goal: np.ndarray) -> np.ndarray:
    """(y, z) of an IK goal off the plain one, in the target face's frame."""
    _, t_t = rig.ctx.poses()
    return (invert(t_t) @ goal)[1:3, 3] - (invert(t_t) @ planned_goal(rig))[1:3, 3]


def test_after_the_branch_clear_of_the_robot_it_moves_to_the_goal_it_checked(
        rigs, monkeypatch) -> None:
    rig = rigs("g3_dock_3d")
    rig.warm_up()
    chosen = nearest_orientation(*rig.ctx.poses())
    checked = planned_goal(rig)
    real_check = long_range.feasibility.check

    def with_a_detour(chain, goal, *args, **kwargs):
        # A detour that turns the face about its normal: from there another mating
        # orientation is the nearest, which the goal and the IR slots must not follow.
        verdict = real_check(chain, goal, *args, **kwargs)
        detour = np.array(rig.ctx.theta(chain))
        detour[0] += 1.2
        return dataclasses.replace(verdict, alternative=detour)

    monkeypatch.setattr(long_range.feasibility, "check", with_a_detour)
    result = run_phase(rig, LongRange())

    assert isinstance(result, Done)
    assert rig.ctx.orientation == chosen
    np.testing.assert_allclose(rig.bus.ik_goals()[0], checked, atol=1e-6)


def test_g2_goes_by_way_of_the_standoff_and_never_closer_than_the_gap(rigs) -> None:
    rig = rigs("g2_long_range_24")
    p = rig.ctx.profile
    goal_gap = rig.ctx.gap
    closest, ticks = np.inf, 0
    phase = LongRange()
    rig.ctx.begin(phase.phase, phase.method(rig.ctx))
    result = phase.step(rig.ctx, rig.tick())
    while not isinstance(result, (Done, Failed)) and ticks < 6000:
        offset = rig.modules.offset()
        if math.hypot(offset[1], offset[2]) < 0.1:       # in front of the target plate
            closest = min(closest, float(offset[0]))
        result = phase.step(rig.ctx, rig.tick())
        ticks += 1

    assert isinstance(result, Done) and "far pairs' share crossed" in result.why
    _, t_t = rig.ctx.poses()
    gaps = [float((invert(t_t) @ g)[0, 3]) for g in rig.bus.ik_goals()]
    # Via poses on the line from the start to the standoff, then in by the IR.
    assert len(gaps) > 10
    assert max(gaps[-8:]) == pytest.approx(goal_gap + p.standoff_m, abs=2e-3)
    assert closest == pytest.approx(goal_gap, abs=3e-3)
    assert rig.modules.offset()[0] == pytest.approx(goal_gap, abs=3e-3)


def test_a_guarded_close_that_never_finds_the_gap_fails_with_its_own_reason(
        rigs, monkeypatch) -> None:
    from coordinator.docking import guarded
    monkeypatch.setattr(guarded, "far_share", lambda generation, r: 0.0)   # never "far"
    rig = rigs("g2_grow_arm", profile=GUARDED)
    p = rig.ctx.profile
    result = run_phase(rig, LongRange())

    assert result == Failed(pb.REASON_GAP_NOT_FOUND, p.guard_steps, p.guard_steps)
    # Each step out was one move along the normal, and none closer than the standoff.
    assert rig.ctx.model_offset()[0] == pytest.approx(
        rig.ctx.gap + p.standoff_m + p.guard_steps * p.guard_step_m, abs=2e-3)


def test_the_spiral_searches_ring_by_ring_when_the_ir_sees_nothing(rigs) -> None:
    rig = rigs("g2_grow_arm", sees=lambda offset: False)
    result = run_phase(rig, LongRange())

    assert isinstance(result, Failed) and result.reason == pb.REASON_IR_NOT_SEEN
    assert (result.value, result.limit) == (0.0, rig.ctx.profile.ir_seen_counts)
    p = rig.ctx.profile
    rings = [r * p.spiral_step_m for r in range(1, p.spiral_rings + 1)]
    # Planar: in the plane only, each ring on both sides.
    expected = [(0.0, 0.0)] + [(s * r, 0.0) for r in rings for s in (1, -1)]
    asked = [lateral_of(rig, g) for g in rig.bus.ik_goals()]
    np.testing.assert_allclose(asked, expected, atol=2e-4)


def test_the_spiral_finds_a_target_off_its_declared_pose(rigs) -> None:
    step = 0.008
    y_axis = rigs("g2_grow_arm").ctx.poses()[1][:3, 1]
    rig = rigs("g2_grow_arm", world=shifted("single", 2 * step * y_axis),
               sees=lambda offset: math.hypot(offset[1], offset[2]) < 0.004)
    result = run_phase(rig, LongRange())

    assert isinstance(result, Done) and result.method == pb.METHOD_SPIRAL_SEARCH
    assert "16, 0 mm" in result.why
    assert len(rig.bus.ik_goals()) == 4            # the plain goal, +-8 mm, then +16 mm
    assert math.hypot(*rig.modules.offset()[1:3]) < 1e-3


def test_g2_spirals_where_its_guarded_close_ended_when_the_ir_no_longer_sees(rigs) -> None:
    y_axis = rigs("g2_grow_arm").ctx.poses()[1][:3, 1]
    rig = rigs("g2_grow_arm", world=shifted("single", 0.016 * y_axis),
               sees=lambda offset: offset[0] > 0.06 or math.hypot(offset[1], offset[2]) < 0.004,
               profile=GUARDED)
    result = run_phase(rig, LongRange())

    assert isinstance(result, Done) and result.method == pb.METHOD_SPIRAL_SEARCH
    assert "16, 0 mm" in result.why
    # Seen from the standoff, closed in by the IR, unseen there: the spiral went round the
    # face at the gap the guarded close left (the fake's IR went dark below 60 mm).
    assert math.hypot(*rig.modules.offset()[1:3]) < 1e-3
    assert 0.020 < rig.modules.offset()[0] < 0.060


def test_the_3d_spiral_goes_round_the_ring(rigs) -> None:
    z_axis = rigs("g3_dock_3d").ctx.poses()[1][:3, 2]
    rig = rigs("g3_dock_3d", world=shifted("wall", 0.008 * z_axis),
               sees=lambda offset: math.hypot(offset[1], offset[2]) < 0.004)
    result = run_phase(rig, LongRange())

    assert isinstance(result, Done) and result.method == pb.METHOD_SPIRAL_SEARCH
    asked = [lateral_of(rig, g) for g in rig.bus.ik_goals()]
    np.testing.assert_allclose(asked, [(0, 0), (0.008, 0), (0, 0.008)], atol=5e-4)


def test_g2_guarded_close_ends_when_the_face_is_at_the_gap_not_when_the_joints_are(
        rigs) -> None:
    """A long chain's joints come within their tolerance while its tip is still short of
    the goal: the close waits for the model's face (made so here by a wide joint tolerance)."""
    wide = math.radians(6.0)
    rig = rigs("g2_grow_arm", profile={**GUARDED, "move_tolerance_rad": wide,
                                       "guard_arrived_m": 0.001})
    p = rig.ctx.profile
    result = run_phase(rig, LongRange())

    assert isinstance(result, Done) and "far pairs' share crossed" in result.why
    # Where the last move aimed (the model's gap there, centred), reached to within
    # guard_arrived_m.
    _, t_t = rig.ctx.poses()
    aimed = float((invert(t_t) @ rig.bus.ik_goals()[-1])[0, 3]) - float(
        (invert(t_t) @ planned_goal(rig))[0, 3]) + rig.ctx.gap
    offset = rig.ctx.model_offset()
    assert math.hypot(offset[0] - aimed, offset[1], offset[2]) <= p.guard_arrived_m + 1e-4


def test_a_move_that_stalls_on_the_target_modules_side_backs_out_and_goes_straight(
        rigs) -> None:
    # Tuning trial 25's start: the one joint-space move passes 4 mm behind the target
    # plate's plane, 50 mm beside it, where the real one caught the target module's side.
    width = rigs("g3_two_nodes_3d").ctx.sheet.width
    rig = rigs("g3_two_nodes_3d", trial=25, profile={"settle_s": 0.5},
               blocks=lambda o: o[0] < 0.0 and math.hypot(o[1], o[2]) < 1.5 * width)
    start = dict(rig.modules.angles)
    result = run_phase(rig, LongRange())

    assert result == Done(pb.METHOD_INVERSE_KINEMATICS, "each face sees the other")
    first, *vias = rig.bus.ik_goals()
    np.testing.assert_allclose(first, planned_goal(rig), atol=1e-6)
    # Back to the start's angles, then via poses on the straight line to the same goal.
    mover = set(rig.ctx.model.mover.module_ids)
    sent = [c for c in rig.bus.sent(JOINT_COMMAND) if c.target_module in mover]
    moved = next(i for i, c in enumerate(sent) if abs(c.angle_rad - start[c.target_module]) > 0.01)
    back = {c.target_module for c in sent[moved:]
            if c.angle_rad == pytest.approx(start[c.target_module], abs=1e-6)}
    assert back == mover
    assert len(vias) > 1
    np.testing.assert_allclose(vias[-1], first, atol=1e-6)
    assert rig.modules.offset()[0] == pytest.approx(rig.ctx.gap, abs=5e-4)


def test_a_joint_stalled_again_on_the_straight_line_fails_the_phase(rigs) -> None:
    rig = rigs("g3_two_nodes_3d", trial=25, profile={"settle_s": 0.5},
               # a body beside the goal, in the way of the straight line too
               blocks=lambda o: o[0] < 0.035 and math.hypot(o[1], o[2]) > 0.010)
    result = run_phase(rig, LongRange())

    assert isinstance(result, Failed) and result.reason == pb.REASON_JOINTS_STALLED


def test_a_planar_arm_with_a_stuck_joint_gets_there_on_the_straight_line(rigs) -> None:
    # Seven joints for a planar goal: after the one move stalls, each via pose's IK starts
    # from the sensed angles, stuck joint included, and the others make up for it.
    rig = rigs("g2_grow_arm", stuck={3}, profile={"settle_s": 0.5})
    start = rig.modules.angles[3]
    result = run_phase(rig, LongRange())

    assert isinstance(result, Done)
    assert rig.modules.angles[3] == start
    assert rig.modules.offset()[0] == pytest.approx(rig.ctx.gap, abs=2e-3)
    assert math.hypot(*rig.modules.offset()[1:3]) < 2e-3
