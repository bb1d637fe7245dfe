"""The strict judge: every check passes on a good dock and each one fails on its own.

The supervisor is fed synthetic messages (phase reports, the mission, truth
with the docking faces at chosen offsets from their mated pose): no physics,
no processes, milliseconds a test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from bus.proto import polybot_pb2 as pb
from deploy.supervisor import Supervisor
from physics.parts.geometry import quat_from_matrix, transform
from physics.parts.mating import mated_pose
from physics.model import frame_pose
from physics.scenario import load_scenario
from tests.conftest import SCENARIOS

GROW = load_scenario(SCENARIOS / "g2_grow_arm.toml")   # dock (6,1) on (7,1), release (7,0)
TARGET = transform((0.25, 0.22, 0.05), (0.0, 0.0, -math.pi / 2))
PHASES = [pb.LONG_RANGE, pb.MEDIUM_RANGE, pb.SHORT_RANGE, pb.LATCH, pb.RELEASE]


class FakeNode:
    """Enough of bus.node.Node for the supervisor: it subscribes and publishes nothing real."""

    stamp_ns = 0

    def subscribe(self, *args: Any, **kwargs: Any) -> None:
        pass

    def publish(self, *args: Any, **kwargs: Any) -> None:
        pass

    def token(self, key: str) -> None:
        pass

    def guard_own(self, *keyexprs: str) -> None:
        pass


def _plate(module: int, face: int, t: np.ndarray) -> pb.PlatePose:
    q = quat_from_matrix(t[:3, :3])
    return pb.PlatePose(module_id=module, face=face, px=t[0, 3], py=t[1, 3], pz=t[2, 3],
                        qw=q[0], qx=q[1], qy=q[2], qz=q[3])


@dataclass
class Moment:
    """The docking faces and connections at one truth stamp."""

    gap_mm: float = 0.0
    lateral_mm: float = 0.0
    yaw_deg: float = 0.0
    held: bool = True
    pins: int = pb.PINS_SEATED
    mounted: bool = False                 # plate (7, 0) still on its frame
    released_mm: float = 30.0             # plate (7, 0) from its frame

    def truth(self, stamp_s: float) -> pb.Truth:
        # The moving face's own x points into the target: a gap is a step back along it.
        off = transform((-self.gap_mm * 1e-3, self.lateral_mm * 1e-3, 0.0),
                        (0.0, 0.0, math.radians(self.yaw_deg)))
        moving = mated_pose(TARGET, 0) @ off
        frame = frame_pose(GROW.chains[1])[0]
        plate_a = transform(frame + np.array([self.released_mm * 1e-3, 0.0, 0.0]), (0, 0, 0))
        msg = pb.Truth(header=pb.Header(stamp_ns=int(stamp_s * 1e9)),
                       plates=[_plate(6, 1, moving), _plate(7, 1, TARGET), _plate(7, 0, plate_a)])
        if self.held or self.pins != pb.PINS_APART:
            msg.connections.add(module_a=6, face_a=1, module_b=7, face_b=1, held=self.held,
                                pins=self.pins)
        if self.mounted:
            msg.connections.add(module_a=7, face_a=0, module_b=0, face_b=0, held=True,
                                pins=pb.PINS_SEATED)
        return msg


@dataclass
class Run:
    """A whole dock task as the supervisor hears it; each phase ends at one Moment."""

    ends: dict[int, Moment] = field(default_factory=lambda: {
        pb.LONG_RANGE: Moment(gap_mm=35.0, lateral_mm=1.0, held=False, pins=pb.PINS_APART),
        pb.MEDIUM_RANGE: Moment(gap_mm=27.0, lateral_mm=1.0, held=False, pins=pb.PINS_APART),
        pb.SHORT_RANGE: Moment(gap_mm=0.2, lateral_mm=0.3, held=False, pins=pb.PINS_SEATED),
        pb.LATCH: Moment(gap_mm=0.0, lateral_mm=0.1),
        pb.RELEASE: Moment(gap_mm=0.0, lateral_mm=0.1)})
    final: Moment = field(default_factory=lambda: Moment(gap_mm=0.0, lateral_mm=0.1))
    failed_phase: int | None = None
    mission: int = pb.MISSION_SUCCEEDED
    skip: tuple[int, ...] = ()
    reports_dock: bool = True          # the coordinator says it joined the faces (G2 topology)

    def judge(self) -> dict[str, Any]:
        sup = Supervisor(FakeNode(), GROW)  # type: ignore[arg-type]
        t = 0.0
        for phase in PHASES:
            if phase in self.skip:
                continue
            sup._on_phase(pb.PhaseReport(header=pb.Header(stamp_ns=int(t * 1e9)), phase=phase,
                                         event=pb.PHASE_STARTED, epoch=1), "")
            t += 1.0
            ok = phase != self.failed_phase
            report = pb.PhaseReport(header=pb.Header(stamp_ns=int(t * 1e9)), phase=phase,
                                    event=pb.PHASE_ENDED, epoch=1, ok=ok)
            if not ok:
                report.reason, report.value, report.limit = pb.REASON_IR_LOST, 5.2, 5.0
            sup._on_phase(report, "")
            sup._on_truth(self.ends[phase].truth(t), "")
            if not ok:
                break
            if phase == pb.LATCH and self.reports_dock:
                sup.changes.append(pb.TopologyChange(module_a=6, face_a=1, module_b=7, face_b=1,
                                                     joined=True))
            if phase == pb.RELEASE:
                sup.changes.append(pb.TopologyChange(module_a=7, face_a=0, joined=False))
        sup.mission = pb.MissionStatus(epoch=1, state=self.mission, phase=self.failed_phase or 0)
        if self.failed_phase:
            sup.mission.reason, sup.mission.value, sup.mission.limit = pb.REASON_IR_LOST, 5.2, 5.0
        sup._on_truth(self.final.truth(t + 1.0), "")
        ev = sup.evaluate()
        return {"success": ev.success, "failure": ev.failure,
                "checks": {c.name: c for c in ev.checks}}


def test_a_good_dock_passes_every_check() -> None:
    out = Run().judge()
    assert out["success"], out["failure"]
    assert set(out["checks"]) == {"mission", "phases", "long_range", "medium_range",
                                  "short_range", "latch", "docked", "release", "mounts",
                                  "topology"}
    assert all(c.ok for c in out["checks"].values())


def _fails(run: Run, check: str, *words: str) -> None:
    out = run.judge()
    assert not out["success"], f"{check} should have failed the run"
    c = out["checks"][check]
    assert not c.ok, (check, c.detail)
    for w in words:
        assert w in c.detail, (w, c.detail)


def test_the_coordinators_failure_fails_the_run_and_says_where_and_why() -> None:
    run = Run(failed_phase=pb.MEDIUM_RANGE, mission=pb.MISSION_FAILED)
    _fails(run, "mission", "medium range", "fresh IR readings stopped", "5.2 s")
    _fails(run, "phases", "medium range")


def test_a_phase_never_run_fails() -> None:
    _fails(Run(skip=(pb.SHORT_RANGE,)), "phases", "never ran short_range")


def test_long_range_outside_the_acquisition_region_fails() -> None:
    run = Run()
    run.ends[pb.LONG_RANGE] = Moment(gap_mm=35.0, lateral_mm=31.0, held=False, pins=pb.PINS_APART)
    _fails(run, "long_range", "lateral 31.0 mm > 30")
    run.ends[pb.LONG_RANGE] = Moment(gap_mm=55.0, lateral_mm=1.0, held=False, pins=pb.PINS_APART)
    _fails(run, "long_range", "gap 55.0 mm outside 20-50")


def test_medium_range_outside_the_capture_region_fails() -> None:
    run = Run()
    run.ends[pb.MEDIUM_RANGE] = Moment(gap_mm=27.0, lateral_mm=3.5, held=False,
                                       pins=pb.PINS_APART)
    _fails(run, "medium_range", "lateral 3.5 mm > 3")
    run.ends[pb.MEDIUM_RANGE] = Moment(gap_mm=27.0, yaw_deg=9.0, held=False, pins=pb.PINS_APART)
    _fails(run, "medium_range", "yaw 9.0 deg > 8")


def test_short_range_with_the_pins_outside_the_chamfers_fails() -> None:
    run = Run()
    run.ends[pb.SHORT_RANGE] = Moment(gap_mm=12.0, lateral_mm=0.5, held=False, pins=pb.PINS_APART)
    _fails(run, "short_range", "gap 12.0 mm")


def test_held_far_from_the_seated_pose_is_not_docked() -> None:
    """The lenient judge's hole: held=True with 25 mm / 30° from seated counted as docked."""
    run = Run()
    run.ends[pb.SHORT_RANGE] = Moment(gap_mm=2.0, lateral_mm=25.0, yaw_deg=30.0)
    run.ends[pb.LATCH] = Moment(gap_mm=2.0, lateral_mm=25.0, yaw_deg=30.0, pins=pb.PINS_STRAINED)
    run.final = Moment(gap_mm=2.0, lateral_mm=25.0, yaw_deg=30.0, pins=pb.PINS_STRAINED)
    _fails(run, "short_range")
    _fails(run, "latch", "pins strained", "25.00 mm")


@pytest.mark.parametrize("moment,words", [
    (Moment(held=False, pins=pb.PINS_SEATED), "not latched"),
    (Moment(pins=pb.PINS_SLIDING), "pins sliding"),
    (Moment(lateral_mm=0.8, pins=pb.PINS_SEATED), "lateral 0.8 mm > 0.5"),
    (Moment(yaw_deg=1.5, pins=pb.PINS_SEATED), "yaw 1.5 deg > 1"),
    (Moment(gap_mm=0.9, pins=pb.PINS_SEATED), "gap 0.9 mm outside"),
])
def test_not_latched_or_off_the_seated_pose_at_the_latch_phases_end_fails(moment: Moment,
                                                                          words: str) -> None:
    run = Run()
    run.ends[pb.LATCH] = moment
    _fails(run, "latch", words)


def test_a_dock_that_comes_apart_before_the_end_fails() -> None:
    """Latched at the latch phase's end, but pulled off the seated pose by the end."""
    run = Run()
    run.final = Moment(gap_mm=1.5, lateral_mm=0.2, pins=pb.PINS_STRAINED)
    _fails(run, "docked", "at the end of the run", "pins strained", "gap 1.5 mm")
    assert run.judge()["checks"]["latch"].ok


def test_a_release_that_stays_close_or_connected_fails() -> None:
    run = Run()
    run.final = Moment(released_mm=5.0)
    _fails(run, "release", "5.0 mm", "needs 10")
    run.final = Moment(released_mm=30.0, mounted=True)
    _fails(run, "release", "still connected")
    _fails(run, "mounts", "still on its frame")


def test_a_topology_unlike_the_truth_fails() -> None:
    # The coordinator never said it joined the faces: G2's reported topology lacks the dock.
    _fails(Run(reports_dock=False), "topology", "differs from the truth")


def test_a_run_stopped_by_max_duration_says_the_phase_and_the_wait() -> None:
    sup = Supervisor(FakeNode(), GROW)  # type: ignore[arg-type]
    sup.mission = pb.MissionStatus(epoch=1, state=pb.MISSION_RUNNING, phase=pb.SHORT_RANGE,
                                   reason=pb.REASON_JOINTS_STALLED, value=12.5, limit=0.25)
    sup.status = pb.SimStatus(detail="max_duration_s reached")
    c = sup.mission_check()
    assert not c.ok
    assert c.detail == ("max_duration_s (90 s) reached in short range, waiting for the joints to "
                        "reach their targets (worst joint 12.50° off, tolerance 0.25°)")


def test_a_run_stopped_just_after_a_phase_began_names_it_and_the_wait_before_it() -> None:
    """The latch phase began under a second before the limit, after the last MissionStatus
    (one a second) came from short range (held-out trial 55 of g3_dock_3d said "in short
    range" though its failed phase was the latch)."""
    sup = Supervisor(FakeNode(), GROW)  # type: ignore[arg-type]
    sup.mission = pb.MissionStatus(epoch=1, state=pb.MISSION_RUNNING, phase=pb.SHORT_RANGE,
                                   reason=pb.REASON_JOINTS_STALLED, value=12.5, limit=0.25)
    sup.status = pb.SimStatus(detail="max_duration_s reached")
    for phase, event, t in ((pb.SHORT_RANGE, pb.PHASE_STARTED, 20.0),
                            (pb.SHORT_RANGE, pb.PHASE_ENDED, 89.6),
                            (pb.LATCH, pb.PHASE_STARTED, 89.6)):
        sup._on_phase(pb.PhaseReport(header=pb.Header(stamp_ns=int(t * 1e9)), epoch=1,
                                     phase=phase, event=event, ok=True), "")
    c = sup.mission_check()
    assert c.detail == ("max_duration_s (90 s) reached in latch, which had just begun; short "
                        "range was waiting for the joints to reach their targets (worst joint "
                        "12.50° off, tolerance 0.25°)")
