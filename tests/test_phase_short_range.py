"""Short range's decisions on the fake bus: G2 opens and presses blind, G3 presses and wiggles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bus.catalogue import JOINT_COMMAND, LATCH_COMMAND, LATCH_REPORT
from bus.proto import polybot_pb2 as pb
from coordinator.docking.phase import Done, Failed
from coordinator.docking.press import press, push_along, seek_tilt
from coordinator.docking.settle import (give_way_to_bores, give_way_until_settled, keeping_turn,
                                        retry_from)
from coordinator.docking.short_range import ShortRange
from physics.parts.geometry import invert, rotation_angle, transform
from tests.docking_fakes import Rig, at_medium_end, rigs, run_phase  # noqa: F401 (rigs: a fixture)


def relative(rig: Rig, base: np.ndarray) -> list[np.ndarray]:
    """Every IK goal in the frame of ``base``."""
    return [invert(base) @ g for g in rig.bus.ik_goals()]


def lateral_shift(offset: np.ndarray) -> bool:
    """Pins home only once pressed and moved sideways (a pin caught on its hole's edge)."""
    return bool(offset[0] <= -0.002 and math.hypot(offset[1], offset[2]) >= 0.0004)


def test_g2_opens_its_latches_waits_for_them_and_presses_without_wiggling(rigs) -> None:
    rig = at_medium_end(rigs, "g2_grow_arm", latch_open_s=2.0)
    result = run_phase(rig, ShortRange())

    assert isinstance(result, Done) and result.method == pb.METHOD_INVERSE_KINEMATICS
    opens = [(c.target_module, c.face) for c in rig.bus.sent(LATCH_COMMAND)
             if c.action == pb.LATCH_ACTION_OPEN]
    assert opens == [(6, 1), (7, 1)]
    opened = max(r.header.stamp_ns for r in rig.bus.sent(LATCH_REPORT)
                 if r.state == pb.LATCH_OPEN)
    assert opened >= 2e9
    assert all(c.header.stamp_ns > opened for c in rig.bus.sent(JOINT_COMMAND))
    # Every goal lies on the face normal from where medium range left the face, going in.
    goals = relative(rig, rig.ctx.press_from[0])
    assert len(goals) >= 2
    for g in goals:
        np.testing.assert_allclose(g[1:3, 3], 0.0, atol=1e-9)
        np.testing.assert_allclose(g[:3, :3], np.eye(3), atol=1e-9)
    depths = [g[0, 3] for g in goals]
    assert depths == sorted(depths)
    p = rig.ctx.profile
    assert depths[-1] >= rig.ctx.press_from[1] + p.press_m - 1e-9
    assert rig.bus.sent(LATCH_COMMAND)[-1].action == pb.LATCH_ACTION_OPEN   # never closed here


def test_g2_fails_when_its_latches_do_not_open(rigs) -> None:
    rig = at_medium_end(rigs, "g2_grow_arm", opens=False, profile={"sma_wait_s": 2.0})
    result = run_phase(rig, ShortRange())

    assert isinstance(result, Failed) and result.reason == pb.REASON_LATCH_NOT_OPEN
    assert result.value > 2.0 and result.limit == 2.0
    assert rig.bus.sent(JOINT_COMMAND) == []


def test_g3_presses_then_wiggles_until_its_passive_latch_snaps(rigs) -> None:
    rig = at_medium_end(rigs, "g3_dock_7_1", seated=lateral_shift)
    result = run_phase(rig, ShortRange())

    assert result == Done(pb.METHOD_WIGGLE, "latched on press 1")
    assert rig.bus.sent(LATCH_COMMAND) == []                   # passive: nothing to command
    # The last goal is the first wiggle: sideways about the pressed pose.
    last = invert(rig.ctx.pressed_at) @ rig.bus.ik_goals()[-1]
    np.testing.assert_allclose(last, transform((0.0, rig.ctx.profile.wiggle_m, 0.0)),
                               atol=1e-9)


def wiggles(p, planar: bool) -> list[np.ndarray]:
    """The wiggle the paper asks for: sideways and yaw, in 3-D also up/down and pitch, back."""
    w, a = p.wiggle_m, p.wiggle_rad
    moves = [((0, w, 0), (0, 0, 0)), ((0, -w, 0), (0, 0, 0)), ((0, 0, 0), (0, 0, a)),
             ((0, 0, 0), (0, 0, -a))]
    if not planar:
        moves += [((0, 0, w), (0, 0, 0)), ((0, 0, -w), (0, 0, 0)), ((0, 0, 0), (0, a, 0)),
                  ((0, 0, 0), (0, -a, 0))]
    return [transform(*m) for m in moves] + [np.eye(4)]


def press_steps(rig, gap: float) -> int:
    """The straight steps of a press from ``gap`` before contact (G3 does not search on)."""
    p = rig.ctx.profile
    return math.ceil((gap + p.press_m) / p.forward_step_m)


def test_g3_retries_from_where_medium_range_left_it_then_fails_pins_not_seated(rigs) -> None:
    rig = at_medium_end(rigs, "g3_dock_7_1", seated=lambda offset: False)
    result = run_phase(rig, ShortRange())

    p = rig.ctx.profile
    assert result == Failed(pb.REASON_PINS_NOT_SEATED, p.short_tries, p.short_tries)
    goals = rig.bus.ik_goals()
    # A planar chain: each retry starts over from exactly there (main's behaviour).
    back = [i for i, g in enumerate(goals) if np.allclose(g, rig.ctx.press_from[0], atol=1e-9)]
    assert len(back) == p.short_tries - 1
    expected = wiggles(p, planar=True)
    n_press, n_settled = press_steps(rig, rig.ctx.press_from[1]), press_steps(rig, 0.0)
    for start in [-1] + back:
        end = next((i for i in back if i > start), len(goals))
        try_goals = goals[start + 1:end]
        # A try: the press, the wiggle about the pressed pose, then (having given way
        # to the bores) a straight press on from where the plate settled.
        assert len(try_goals) == n_press + len(expected) + n_settled
        pressed = try_goals[n_press - 1]
        wiggled = [invert(pressed) @ g for g in try_goals[n_press:n_press + len(expected)]]
        np.testing.assert_allclose(wiggled, expected, atol=1e-9)
        on = try_goals[-n_settled:]
        np.testing.assert_allclose(invert(on[0]) @ on[1],
                                   transform((p.forward_step_m, 0.0, 0.0)), atol=1e-9)


def one_unseated_try_in_3d(rigs) -> Rig:
    """A 3-D rig whose pins never seat, run through one try of short range to its failure."""
    rig = at_medium_end(rigs, "g3_dock_3d", seated=lambda offset: False,
                        profile={"short_tries": 1})
    assert run_phase(rig, ShortRange()) == Failed(pb.REASON_PINS_NOT_SEATED, 1, 1)
    return rig


def test_g3_in_3d_presses_straight_gives_way_and_presses_on_before_the_tilt_search(rigs) -> None:
    rig = one_unseated_try_in_3d(rigs)
    p = rig.ctx.profile
    n_press, n_on = press_steps(rig, rig.ctx.press_from[1]), press_steps(rig, 0.0)
    goals = relative(rig, rig.ctx.press_from[0])
    # The straight press: along the normal, untilted, no wiggle ...
    straight = goals[:n_press]
    np.testing.assert_allclose([g[:3, :3] for g in straight], [np.eye(3)] * n_press, atol=1e-9)
    np.testing.assert_allclose([g[1:3, 3] for g in straight], np.zeros((n_press, 2)), atol=1e-9)
    assert straight[-1][0, 3] == pytest.approx(rig.ctx.press_from[1] + p.press_m, abs=1e-9)
    # ... pressed on from where it settled, then the press again from medium range's end,
    # now with the tilt search: its first step is the straight press's first step.
    on = goals[n_press:n_press + n_on]
    np.testing.assert_allclose(invert(on[0]) @ on[1], transform((p.forward_step_m, 0, 0)),
                               atol=1e-9)
    np.testing.assert_allclose(goals[n_press + n_on], straight[0], atol=1e-9)


def test_g3_in_3d_latches_on_the_straight_press_without_a_tilt_search(rigs) -> None:
    rig = at_medium_end(rigs, "g3_dock_3d", seated=lambda offset: offset[0] <= -0.002)
    result = run_phase(rig, ShortRange())

    assert result == Done(pb.METHOD_WIGGLE, "latched on press 1, before the tilt search")
    goals = relative(rig, rig.ctx.press_from[0])
    assert len(goals) <= press_steps(rig, rig.ctx.press_from[1])
    np.testing.assert_allclose([g[:3, :3] for g in goals], [np.eye(3)] * len(goals), atol=1e-9)


def test_g3_in_3d_wiggles_up_down_and_in_pitch_too(rigs) -> None:
    rig = one_unseated_try_in_3d(rigs)
    p = rig.ctx.profile
    expected = wiggles(p, planar=False)
    n_press = press_steps(rig, rig.ctx.press_from[1])
    # The straight press and its press on come first (the test above).
    straight = n_press + press_steps(rig, 0.0)
    # Between the press and the wiggle, the tilt search (seek_tilt): a light press, then
    # each probe and back. The fake plates never touch, so every probe reaches the same
    # depth as its reference and none is kept: the wiggle is about the untilted press.
    n_seek = 1 + 2 * 4
    goals = rig.bus.ik_goals()[straight:]
    seek = [invert(rig.ctx.press_from[0]) @ g for g in goals[n_press:n_press + n_seek]]
    a = p.tilt_step_rad
    probes = [transform((0, 0, 0), rpy) for rpy in ((0, a, 0), (0, -a, 0), (0, 0, a), (0, 0, -a))]
    np.testing.assert_allclose([s[:3, :3] for s in seek[1::2]], [q[:3, :3] for q in probes],
                               atol=1e-9)
    np.testing.assert_allclose([s[:3, :3] for s in seek[0::2]], [np.eye(3)] * 5, atol=1e-9)
    pressed = goals[n_press - 1]
    np.testing.assert_allclose(goals[n_press + n_seek], pressed, atol=1e-9)
    first = n_press + n_seek + 1
    wiggled = [invert(pressed) @ g for g in goals[first:first + len(expected)]]
    np.testing.assert_allclose(wiggled, expected, atol=1e-9)
    assert len(goals) == first + len(expected) + press_steps(rig, 0.0)


def test_g3_in_3d_keeps_the_tilts_that_let_the_face_in_deeper(rigs) -> None:
    """A plate standing on its edge 3 degrees off in pitch: the face goes deeper only as
    the press tilts toward flush; the search keeps those tilts and stops once flush."""
    rig = at_medium_end(rigs, "g3_dock_3d")
    p = rig.ctx.profile
    t_m = rig.ctx.poses()[0]
    flush = math.radians(3.0)

    def depth() -> float:               # the edge blocks the face short of a flush contact
        goals = rig.bus.ik_goals()
        goal = invert(t_m) @ goals[-1] if goals else np.eye(4)
        pitch = math.asin(-goal[2, 0])
        return min(float(goal[0, 3]), 0.001 - 0.0225 * math.sin(abs(pitch - flush)))

    ctx = rig.ctx
    motion = seek_tilt(ctx, t_m, depth)
    tilt = None
    for _ in range(20000):
        rig.tick()
        try:
            next(motion)
        except StopIteration as end:
            tilt = end.value
            break
    assert tilt is not None
    np.testing.assert_allclose(tilt, transform((0, 0, 0), (0, 2 * p.tilt_step_rad, 0)),
                               atol=1e-9)


@pytest.mark.parametrize("scenario", ["g2_grow_arm", "g3_dock_7_1"])
def test_every_press_starts_from_where_medium_range_left_the_face(rigs, scenario: str) -> None:
    rig = at_medium_end(rigs, scenario)
    t_m = rig.ctx.poses()[0]
    run_phase(rig, ShortRange())
    np.testing.assert_allclose(rig.ctx.press_from[0], t_m, atol=1e-12)
    assert rig.ctx.press_from[1] == pytest.approx(max(rig.ctx.profile.medium_end_gap_m, 0.001),
                                                  abs=2e-4)


def run_motion(rig: Rig, motion, drift=None, limit_s: float = 30.0) -> float:
    """Tick ``motion`` to its end (``drift(modules)`` each tick); the seconds it took."""
    start = rig.clock.now
    while rig.clock.now - start < limit_s:
        if drift:
            drift(rig.modules)
        rig.tick()
        try:
            next(motion)
        except StopIteration:
            return rig.clock.now - start
    raise AssertionError("the motion did not end")


def test_g3_gives_way_only_until_the_face_stops_turning(rigs) -> None:
    """A face the bores no longer turn: giving way ends once it has been still for
    ``seat_still_s``, well before the cap (tuning trials 18 and 22 of g3_dock_3d needed
    more than 2 s, 16 was lifted off the face at 6 s)."""
    rig = at_medium_end(rigs, "g3_dock_3d")
    p = rig.ctx.profile
    took = run_motion(rig, give_way_until_settled(rig.ctx))
    assert p.seat_still_s <= took < p.seat_still_s + 0.5 < p.seat_relax_max_s
    assert rig.bus.sent(JOINT_COMMAND)            # it re-held the joints meanwhile


def test_g3_gives_way_while_the_face_turns_but_no_longer_than_the_cap(rigs) -> None:
    rig = at_medium_end(rigs, "g3_dock_3d")
    p = rig.ctx.profile
    took = run_motion(rig, give_way_until_settled(rig.ctx), turning_last_joint(rig))
    assert took == pytest.approx(p.seat_relax_max_s, abs=0.15)


def test_g3_giving_way_ends_once_latched(rigs) -> None:
    rig = at_medium_end(rigs, "g3_dock_3d", seated=lambda offset: True)
    took = run_motion(rig, give_way_until_settled(rig.ctx))
    assert rig.ctx.latched() and took < rig.ctx.profile.seat_still_s


def test_a_retry_keeps_the_settled_turn_at_medium_ranges_end_position() -> None:
    origin = transform((0.10, 0.02, 0.30), (0.0, 0.1, 0.2))
    settled = transform((0.098, 0.021, 0.301), (0.03, 0.12, 0.19))
    goal = keeping_turn(origin, settled)
    np.testing.assert_allclose(goal[:3, 3], origin[:3, 3])
    np.testing.assert_allclose(goal[:3, :3], settled[:3, :3])
    assert rotation_angle(goal[:3, :3].T @ settled[:3, :3]) == pytest.approx(0.0, abs=1e-7)
    other = transform((0, 0, 0), (0.0, 0.1, 0.25))
    assert rotation_angle(origin[:3, :3].T @ other[:3, :3]) > 0.04


def gap_joint(rig: Rig, speed_m_s: float) -> tuple[int, float]:
    """The joint that moves the model's face most along the normal, made not to follow its
    drive (the fake's ``stuck``), and its turn per tick that moves the gap ``speed_m_s``
    (positive: opens it)."""
    ctx = rig.ctx

    def gap_with(m: int, d: float) -> float:
        return float(ctx.model.offset({**ctx.angles, m: ctx.angles[m] + d}, ctx.orientation)[0])

    slope = {m: (gap_with(m, 1e-4) - gap_with(m, -1e-4)) / 2e-4 for m in ctx.model.mover.module_ids}
    joint = max(slope, key=lambda m: abs(slope[m]))
    rig.modules.stuck.add(joint)
    return joint, speed_m_s / slope[joint] * rig.clock.period_s


def test_g3_stops_giving_way_once_the_face_backs_off_the_plate(rigs) -> None:
    """A chain that sinks off the plate under its own weight when let go (tuning trials 7 and
    10 of g3_two_nodes_3d): giving way ends once the model's gap has grown ``seat_drift_m``,
    though the face has not stopped turning."""
    rig = at_medium_end(rigs, "g3_dock_3d")
    ctx, p = rig.ctx, rig.ctx.profile

    # Not at the drive's command: the weight does it, at 4 mm/s off the plate.
    joint, rate = gap_joint(rig, 0.004)
    start = float(ctx.model_offset()[0])

    def sinking(modules) -> None:
        modules.angles[joint] += rate

    took = run_motion(rig, give_way_until_settled(ctx), sinking)
    backed = float(ctx.model_offset()[0]) - start
    assert took < p.seat_relax_max_s
    assert p.seat_drift_m < backed < p.seat_drift_m + 0.001


def test_g3_keeps_giving_way_while_the_plate_seats_closer(rigs) -> None:
    """A plate going flush closes the gap: that is seating, not sinking away (a bound on any
    move of the face cut it short on tuning trials 0 and 10 of g3_dock_3d)."""
    rig = at_medium_end(rigs, "g3_dock_3d")
    ctx, p = rig.ctx, rig.ctx.profile

    joint, rate = gap_joint(rig, -0.004)

    def closing(modules) -> None:
        modules.angles[joint] += rate

    took = run_motion(rig, give_way_until_settled(ctx), closing)
    assert took == pytest.approx(p.seat_relax_max_s, abs=0.15)


def test_g3_a_face_springing_back_out_of_its_press_is_not_sinking_away(rigs) -> None:
    """Let go 2 mm past contact, the face springs back out to 0.4 mm: the gap grew 2.4 mm,
    yet only 0.4 past contact, so it gives way on until still (1 mm past where it began cut
    the give-way short on tuning trials 38, 44 and 54 of g3_dock_3d)."""
    rig = at_medium_end(rigs, "g3_dock_3d")
    ctx, p = rig.ctx, rig.ctx.profile
    rig.modules.place(-0.002)
    for _ in range(rig.config.state_every_ticks):
        rig.tick()

    joint, rate = gap_joint(rig, 0.004)
    start, ticks = rig.clock.now, round(0.6 / rig.clock.period_s)

    def springing(modules) -> None:         # 4 mm/s out for 0.6 s, then still
        if rig.clock.now - start < ticks * rig.clock.period_s - 1e-9:
            modules.angles[joint] += rate

    took = run_motion(rig, give_way_until_settled(ctx), springing)
    assert 0.0 < float(ctx.model_offset()[0]) < p.seat_drift_m
    assert took >= 0.6 + p.seat_still_s - 0.15


def turning_last_joint(rig: Rig):
    """A drift that turns the chain's last joint (not at the drive's command: the bores) at
    twice the rate the settling test calls still."""
    p = rig.ctx.profile
    last = rig.ctx.model.mover.module_ids[-1]
    rate = 2 * p.seat_still_rad / p.seat_still_s * rig.clock.period_s
    rig.modules.stuck.add(last)

    def turning(modules) -> None:
        modules.angles[last] += rate

    return turning


@pytest.mark.parametrize("scenario, planar", [("g3_dock_7_1", True), ("g3_dock_3d", False)])
def test_g3_gives_way_a_fixed_while_when_planar_until_settled_in_3d(rigs, scenario,
                                                                    planar) -> None:
    """A planar chain keeps main's fixed give-way (the settling lost tuning trial 14 of
    g3_dock_7_1 to the time limit); a 3-D one gives way while the face turns, to the cap."""
    rig = at_medium_end(rigs, scenario)
    p = rig.ctx.profile
    assert rig.ctx.planar is planar
    took = run_motion(rig, give_way_to_bores(rig.ctx), turning_last_joint(rig))
    assert took == pytest.approx(p.seat_relax_s if planar else p.seat_relax_max_s, abs=0.15)


@pytest.mark.parametrize("scenario, planar", [("g3_dock_7_1", True), ("g3_dock_3d", False)])
def test_g3_retries_from_medium_ranges_end_turned_as_settled_only_in_3d(rigs, scenario,
                                                                         planar) -> None:
    rig = at_medium_end(rigs, scenario)
    origin = transform((0.10, 0.02, 0.30), (0.0, 0.1, 0.2))
    settled = transform((0.098, 0.021, 0.301), (0.03, 0.12, 0.19))
    rig.ctx.press_from = origin, 0.001
    goal = retry_from(rig.ctx, settled)
    np.testing.assert_allclose(goal, origin if planar else keeping_turn(origin, settled),
                               atol=1e-12)


def test_g3_stops_the_press_once_its_passive_latch_snaps(rigs) -> None:
    """Latched at the second of three press steps: the third is never commanded (tuning
    trial 48 of g3_dock_3d latched at 112 s and pressed on to 119.5 s, its limit 120 s)."""
    rig = at_medium_end(rigs, "g3_dock_7_1", seated=lambda offset: offset[0] <= -0.002)
    p = rig.ctx.profile
    result = run_phase(rig, ShortRange())

    assert result == Done(pb.METHOD_WIGGLE, "latched on press 1")
    gap = rig.ctx.press_from[1]
    steps = press_steps(rig, gap)
    assert steps == 3 and (gap + p.press_m) * 2 / steps > 0.002      # latched at step 2
    goals = rig.bus.ik_goals()
    assert len(goals) == 2
    np.testing.assert_allclose(invert(rig.ctx.press_from[0]) @ goals[-1],
                               transform(((gap + p.press_m) * 2 / steps, 0.0, 0.0)), atol=1e-9)


def blocked_motion(jacobian: np.ndarray, normal: np.ndarray, turn: np.ndarray) -> np.ndarray:
    """The face's motion (linear, angular) when joints with equal position loops are sent
    ``turn`` from where they rest and the face is blocked along ``normal``: the nearest
    joint-space point the contact allows (linearised)."""
    row = normal @ jacobian[:3]
    rest = turn - row * float(row @ turn) / float(row @ row)
    return jacobian @ rest


def test_a_push_along_jacobian_transpose_presses_a_blocked_face_without_sliding_or_turning(
        rigs) -> None:
    rig = at_medium_end(rigs, "g3_two_nodes_3d")
    ctx = rig.ctx
    chain = ctx.model.mover
    theta = np.array(ctx.theta(chain))
    t_m = ctx.poses()[0]
    normal, depth = t_m[:3, 0], 0.006
    held = ctx.held_targets()
    run_motion(rig, push_along(ctx, held, normal, depth))

    sent = {c.target_module: c.angle_rad for c in rig.bus.sent(JOINT_COMMAND)}
    turn = np.array([sent[m] - held[m] for m in chain.module_ids])
    jac = chain.jacobian(theta)
    # Unblocked, the face goes ``depth`` along the normal (to first order) ...
    assert float(normal @ jac[:3] @ turn) == pytest.approx(depth, rel=1e-6)
    # ... blocked, it neither slides nor turns; an IK goal as deep does both.
    assert np.abs(blocked_motion(jac, normal, turn)).max() < 1e-6
    ik_turn = np.linalg.lstsq(jac, np.concatenate([normal * depth, np.zeros(3)]), rcond=None)[0]
    ik_rest = blocked_motion(jac, normal, ik_turn)
    assert max(np.linalg.norm(ik_rest[:3]), 0.02 * np.linalg.norm(ik_rest[3:])) > 1e-4


def test_a_3d_press_once_blocked_pushes_the_rest_instead_of_aiming_further_in(rigs) -> None:
    rig = at_medium_end(rigs, "g3_dock_3d", seated=lambda offset: False,
                        blocks=lambda offset: offset[0] < -0.0005)
    ctx = rig.ctx
    t_m, gap = ctx.poses()[0], 0.0        # pressed from where it is, as after giving way
    run_motion(rig, press(ctx, t_m, gap, wiggling=False))

    p = ctx.profile
    # The first step is the only IK goal: the face stopped short of it, and the rest of the
    # press went to the joints as one push.
    goals = [invert(t_m) @ g for g in rig.bus.ik_goals()]
    assert len(goals) == 1 < press_steps(rig, gap)
    np.testing.assert_allclose(ctx.pressed_at, t_m @ transform((gap + p.press_m, 0, 0)),
                               atol=1e-12)
    chain = ctx.model.mover
    last = {c.target_module: c for c in rig.bus.sent(JOINT_COMMAND)}
    speeds = [last[m].max_speed_rad_s for m in chain.module_ids]
    assert max(speeds) == pytest.approx(p.small_speed_rad_s) and min(speeds) < max(speeds)
