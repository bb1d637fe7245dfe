"""The docking script on the fake bus: the phases in order, their reports, the mission's end."""

from __future__ import annotations

from bus.catalogue import JOINT_COMMAND, LATCH_REPORT, MISSION, PHASE
from bus.proto import polybot_pb2 as pb
from tests.docking_fakes import Rig, setup, shifted

ALL = [pb.LONG_RANGE, pb.MEDIUM_RANGE, pb.SHORT_RANGE, pb.LATCH, pb.RELEASE]


def script(scenario: str, **options: object) -> Rig:
    return setup(scenario, script=True, **options)


def reports(rig: Rig) -> list[tuple[int, int, bool, int]]:
    return [(r.phase, r.event, r.ok, r.reason) for r in rig.bus.sent(PHASE)]


def started_and_ended(phases: list[int]) -> list[tuple[int, int, bool, int]]:
    return [e for p in phases for e in ((p, pb.PHASE_STARTED, False, pb.REASON_NONE),
                                        (p, pb.PHASE_ENDED, True, pb.REASON_NONE))]


def test_the_phases_run_in_order_each_started_and_ended_then_the_mission_succeeds() -> None:
    rig = script("g2_grow_arm")
    try:
        assert rig.run() == pb.MISSION_SUCCEEDED
        assert reports(rig) == started_and_ended(ALL)
        started = {r.phase: r.method for r in rig.bus.sent(PHASE) if r.event == pb.PHASE_STARTED}
        assert started == {pb.LONG_RANGE: pb.METHOD_INVERSE_KINEMATICS,
                           pb.MEDIUM_RANGE: pb.METHOD_CENTERING, pb.SHORT_RANGE: pb.METHOD_WIGGLE,
                           pb.LATCH: pb.METHOD_LATCHING, pb.RELEASE: pb.METHOD_RELEASE}
        final = rig.bus.sent(MISSION)[-1]
        assert (final.state, final.reason) == (pb.MISSION_SUCCEEDED, pb.REASON_NONE)
        # A new coordinator first holds every joint where it is.
        first = rig.bus.sent(JOINT_COMMAND)[:7]
        assert sorted(c.target_module for c in first) == list(range(1, 8))
        assert all(abs(c.angle_rad - 0.0) < 1e-6 for c in first)
    finally:
        rig.close()


def test_the_task_runs_only_the_phases_it_names() -> None:
    rig = script("g3_dock_7_1", task={"phases": ("long_range", "medium_range"),
                                      "medium_method": "centering"})
    try:
        assert rig.run() == pb.MISSION_SUCCEEDED
        assert reports(rig) == started_and_ended([pb.LONG_RANGE, pb.MEDIUM_RANGE])
    finally:
        rig.close()


def test_a_passive_latch_that_snaps_in_medium_range_still_has_short_range_reported() -> None:
    # The pins home as soon as the faces touch: the latch snaps before short range.
    rig = script("g3_dock_7_1", task={"phases": ("long_range", "medium_range", "short_range",
                                                "latch"), "medium_method": "centering"},
                 seated=lambda offset: offset[0] < 0.0015)
    try:
        assert rig.run() == pb.MISSION_SUCCEEDED
        assert reports(rig) == started_and_ended([pb.LONG_RANGE, pb.MEDIUM_RANGE,
                                                  pb.SHORT_RANGE, pb.LATCH])
        latched_at = next(i for i, f in enumerate(rig.bus.frames)
                          if f[0] is LATCH_REPORT and f[1].state == pb.LATCH_LATCHED)
        short_started = next(i for i, f in enumerate(rig.bus.frames)
                             if f[0] is PHASE and f[1].phase == pb.SHORT_RANGE)
        assert latched_at < short_started
    finally:
        rig.close()


def test_a_target_out_of_reach_fails_the_mission_with_the_phases_reason_and_figure() -> None:
    rig = script("g2_grow_arm", declared=shifted("single", (0.3, 0.3, 0.0)))
    try:
        assert rig.run() == pb.MISSION_FAILED
        (start, end) = rig.bus.sent(PHASE)
        assert (start.phase, start.event) == (pb.LONG_RANGE, pb.PHASE_STARTED)
        assert (end.phase, end.event, end.ok, end.reason) == (
            pb.LONG_RANGE, pb.PHASE_ENDED, False, pb.REASON_OUT_OF_REACH)
        assert end.value > end.limit > 0
        final = rig.bus.sent(MISSION)[-1]
        assert (final.state, final.phase, final.reason) == (
            pb.MISSION_FAILED, pb.LONG_RANGE, pb.REASON_OUT_OF_REACH)
        assert (final.value, final.limit) == (end.value, end.limit)
        # Nothing moved: every joint command held a joint where it was.
        assert all(abs(c.angle_rad) < 1e-6 for c in rig.bus.sent(JOINT_COMMAND))
    finally:
        rig.close()


def test_a_failing_phase_ends_the_mission_there_and_stops_the_motion() -> None:
    rig = script("g2_grow_arm", opens=False, profile={"sma_wait_s": 2.0})
    try:
        assert rig.run() == pb.MISSION_FAILED
        assert reports(rig) == started_and_ended([pb.LONG_RANGE, pb.MEDIUM_RANGE]) + [
            (pb.SHORT_RANGE, pb.PHASE_STARTED, False, pb.REASON_NONE),
            (pb.SHORT_RANGE, pb.PHASE_ENDED, False, pb.REASON_LATCH_NOT_OPEN)]
        final = rig.bus.sent(MISSION)[-1]
        assert (final.state, final.phase, final.reason, final.limit) == (
            pb.MISSION_FAILED, pb.SHORT_RANGE, pb.REASON_LATCH_NOT_OPEN, 2.0)
        failed_at = rig.bus.sent(PHASE)[-1].header.stamp_ns
        holds = [c for c in rig.bus.sent(JOINT_COMMAND) if c.header.stamp_ns == failed_at]
        assert {c.target_module for c in holds} == set(range(1, 8))
        assert all(abs(c.angle_rad - rig.dock.ctx.angles[c.target_module]) < 1e-6 for c in holds)
        # Nothing more is commanded or reported once the mission has ended.
        before = [len(rig.bus.sent(t)) for t in (JOINT_COMMAND, PHASE, MISSION)]
        for _ in range(50):
            now = rig.clock.advance()
            rig.modules.step(now)
            rig.dock.tick(now, rig.bus.take())
        assert [len(rig.bus.sent(t)) for t in (JOINT_COMMAND, PHASE, MISSION)] == before
    finally:
        rig.close()


def test_a_running_mission_says_what_its_phase_waits_for_every_second() -> None:
    rig = script("g2_grow_arm", sees=lambda offset: False,
                 profile={"spiral_rings": 1})
    try:
        assert rig.run() == pb.MISSION_FAILED
        running = [m for m in rig.bus.sent(MISSION) if m.state == pb.MISSION_RUNNING]
        stamps = [m.header.stamp_ns / 1e9 for m in running]
        assert len(running) >= 3
        assert all(b - a <= rig.dock.ctx.profile.status_period_s + 1e-9
                   for a, b in zip(stamps, stamps[1:]))
        waiting = {m.reason for m in running if m.phase == pb.LONG_RANGE}
        assert pb.REASON_IR_NOT_SEEN in waiting
        final = rig.bus.sent(MISSION)[-1]
        assert (final.reason, final.phase) == (pb.REASON_IR_NOT_SEEN, pb.LONG_RANGE)
    finally:
        rig.close()
