"""Failure reasons in words: the one place that says what each code means.

The coordinator sends a :data:`FailureReason` with two figures, ``value`` and
``limit`` (``PhaseReport`` when a phase fails; ``MissionStatus`` when the
mission fails, and while it runs, for what the phase is waiting for). The
supervisor, the summary, the terminal and the log readers turn them into
text here, so every side says the same words and no side needs the
coordinator's code to say them.
"""

from __future__ import annotations

from dataclasses import dataclass

from bus.proto import polybot_pb2 as pb


@dataclass(frozen=True)
class ReasonText:
    """How one reason reads: as a failure, as a wait, and its figures' format."""

    failed: str        # "the IR never saw the other face"
    waiting: str       # "the faces' IR to see each other"
    figures: str = ""  # "{value:.0f} counts, needs {limit:.0f}"; empty: no figures


REASONS: dict[int, ReasonText] = {
    pb.REASON_IK_NO_SOLUTION: ReasonText(
        "inverse kinematics found no joint angles for the goal",
        "inverse kinematics to reach the goal",
        "{value:.1f} mm from the goal, tolerance {limit:.1f} mm"),
    pb.REASON_JOINTS_STALLED: ReasonText(
        "the joints stopped short of their targets", "the joints to reach their targets",
        "worst joint {value:.2f}° off, tolerance {limit:.2f}°"),
    pb.REASON_IR_NOT_SEEN: ReasonText(
        "the faces' IR never saw each other", "the faces' IR to see each other",
        "strongest reading {value:.0f} counts, needs {limit:.0f}"),
    pb.REASON_IR_LOST: ReasonText(
        "fresh IR readings stopped coming", "fresh IR readings",
        "none for {value:.1f} s, limit {limit:.1f} s"),
    pb.REASON_NOT_CENTRED: ReasonText(
        "medium range did not converge", "the faces to be centred",
        "{value:.0f} steps, limit {limit:.0f}"),
    pb.REASON_LATCH_NOT_OPEN: ReasonText(
        "the SMA latches never opened", "the SMA latches to open",
        "{value:.1f} s, limit {limit:.1f} s"),
    pb.REASON_NOT_LATCHED: ReasonText(
        "the faces did not latch", "the latches to engage",
        "{value:.0f} tries, limit {limit:.0f}"),
    pb.REASON_LATCH_UNCONFIRMED: ReasonText(
        "the latch reports and the IR disagree about the dock", "the dock to be confirmed"),
    pb.REASON_RELEASE_SPLITS: ReasonText(
        "release refused: it would split the robot in two", "a release that keeps the robot whole"),
    pb.REASON_LATCH_STUCK: ReasonText(
        "the latch did not open to release", "the latch to open",
        "{value:.1f} s, limit {limit:.1f} s"),
    pb.REASON_MODULE_LOST: ReasonText(
        "a module the task needs vanished", "every module the task needs",
        "module {value:.0f}"),
    pb.REASON_ORIENTATION_UNGUIDED: ReasonText(
        "G2's IR cannot guide this mating orientation (only 0° and 180°)",
        "a mating orientation G2's IR can guide", "orientation {value:.0f}°"),
    pb.REASON_OUT_OF_REACH: ReasonText(
        "no joint angles reach the target", "a reachable target",
        "{value:.0f} mm from the base, reach {limit:.0f} mm"),
    pb.REASON_PINS_NOT_SEATED: ReasonText(
        "short range pressed but the pins did not seat", "the pins to seat",
        "{value:.0f} presses, limit {limit:.0f}"),
    pb.REASON_BEYOND_JOINT_LIMITS: ReasonText(
        "only joint angles past the limits reach the target", "a target within the joint limits",
        "a joint would turn {value:.0f}°, limit {limit:.0f}°"),
    pb.REASON_SELF_COLLISION: ReasonText(
        "the way to the target passes through the robot itself",
        "a way to the target clear of the robot",
        "modules would overlap by {value:.0f} mm"),
    pb.REASON_DRIVE_OVERLOAD: ReasonText(
        "a joint would hold more against gravity than its drive can",
        "a pose the drives can hold", "{value:.2f} N m, limit {limit:.2f} N m"),
    pb.REASON_GAP_NOT_FOUND: ReasonText(
        "the guarded close stepped along the normal and the IR never showed the gap",
        "the IR to show the gap on the guarded close", "step {value:.0f}, limit {limit:.0f}"),
}

PHASES: dict[int, str] = {pb.LONG_RANGE: "long_range", pb.MEDIUM_RANGE: "medium_range",
                          pb.SHORT_RANGE: "short_range", pb.LATCH: "latch",
                          pb.RELEASE: "release"}


def reason_name(reason: int) -> str:
    """The enum's name without its prefix, lower case: ``"ir_not_seen"``."""
    try:
        return pb.FailureReason.Name(reason).removeprefix("REASON_").lower()
    except ValueError:
        return f"reason_{reason}"


def _figures(text: ReasonText, value: float, limit: float) -> str:
    return f" ({text.figures.format(value=value, limit=limit)})" if text.figures else ""


def describe(reason: int, value: float = 0.0, limit: float = 0.0) -> str:
    """A failure in words with its figures: ``"no joint angles reach the target (363 mm
    from the base, reach 350 mm)"``."""
    text = REASONS.get(reason)
    if text is None:
        return f"failure code {reason} (unknown to this version of polybot)"
    return text.failed + _figures(text, value, limit)


def describe_wait(reason: int, value: float = 0.0, limit: float = 0.0) -> str:
    """What a running phase waits for, with the figure so far: ``"waiting for the faces'
    IR to see each other (strongest reading 4 counts, needs 20)"``."""
    text = REASONS.get(reason)
    if text is None:
        return "waiting (no reason reported)"
    return "waiting for " + text.waiting + _figures(text, value, limit)
