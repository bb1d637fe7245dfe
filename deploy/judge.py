"""The judge: did the run do what its task asked, by ground truth alone?

A run succeeds only when every check passes; each check carries its figure
and its bound, so ``summary.json`` shows why, and a failed run names the first
check that failed. The bounds come from ``physics.bounds`` (the paper's
tolerances and the connector's seated play). The coordinator's own verdict is
one check among them: the robot must know it succeeded, and the truth must
agree.

Checks of a dock task, in order:

``mission``       the coordinator reported the mission succeeded;
``phases``        every phase of the task ran and ended at its goal;
``long_range``    ended inside medium range's acquisition region, in the IR band;
``medium_range``  ended inside short range's capture region (3 mm, 8°);
``short_range``   ended with the pins in the chamfers (3 mm, 8°, within pin reach);
``latch``         at its end: latched, pins seated, plates at the seated pose (the play);
``docked``        the same at the end of the settle time (if the task keeps the dock);
``release``       the released plate is beyond pin reach and no longer connected;
``mounts``        every latched mount is on its frame unless the task released it;
``topology``      the topology the robot reported matches the truth.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from bus.proto import polybot_pb2 as pb
from physics import bounds

Face = tuple[int, int]

PINS_NAMES = {v.number: v.name.removeprefix("PINS_").lower()
              for v in pb.PinsState.DESCRIPTOR.values}
PHASE_BOUNDS = {"long_range": None, "medium_range": bounds.MEDIUM_RANGE,
                "short_range": bounds.SHORT_RANGE}


@dataclass(frozen=True)
class Check:
    """One thing the judge looked at: passed or not, with its figures and bounds."""

    name: str
    ok: bool
    detail: str                                   # one line: what, the figure, the bound
    figures: dict[str, Any] = field(default_factory=dict)
    bound: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class DockState:
    """The truth about two faces at one moment: their end error and their connection."""

    error: dict[str, float] | None     # deploy.truth_figures.end_error, None: a face not in truth
    held: bool = False                 # a latch is engaged
    pins: int = pb.PINS_APART          # PinsState


def phase_bound(name: str, generation: str) -> bounds.PoseBound | None:
    """The bound a phase's end error is judged by (None: the phase has none)."""
    if name == "long_range":
        return bounds.long_range_bound(generation)
    return PHASE_BOUNDS.get(name)


def check_phase_end(name: str, error: dict[str, float] | None,
                    bound: bounds.PoseBound) -> Check:
    """A phase's end error within its bound."""
    label = name.replace("_", " ")
    if error is None:
        return Check(name, False, f"{label}: no ground truth after it ended")
    over = bound.beyond(error)
    figures = {k: error[k] for k in ("lateral_mm", "gap_mm", "roll_deg", "pitch_deg", "yaw_deg")}
    what = {"long_range": "outside the medium phase's acquisition region",
            "medium_range": "outside short range's capture region",
            "short_range": "with the pins outside the chamfers"}[name]
    detail = (f"{label} ended {what}: " + ", ".join(over)) if over else \
        f"{label} ended within its bound"
    return Check(name, not over, detail, figures, bound.as_dict())


def check_docked(name: str, state: DockState, when: str) -> Check:
    """Latched, pins seated, and the plates at the seated pose within the connector's play."""
    bound = bounds.SEATED
    if state.error is None:
        return Check(name, False, f"{when}: a docking face is missing from the ground truth")
    figures = {"held": state.held, "pins": PINS_NAMES.get(state.pins, str(state.pins)),
               **{k: state.error[k] for k in ("translation_mm", "lateral_mm", "gap_mm",
                                              "roll_deg", "pitch_deg", "yaw_deg")}}
    over = bound.beyond(state.error)
    problems = []
    if not state.held:
        problems.append("not latched")
    if state.pins != pb.PINS_SEATED:
        problems.append(f"pins {figures['pins']}")
    if over:
        problems.append(f"{state.error['lateral_mm']:.2f} mm / "
                        f"{max(state.error[k] for k in ('roll_deg', 'pitch_deg', 'yaw_deg')):.1f}°"
                        f" from seated ({', '.join(over)})")
    detail = (f"{when}: docked at the seated pose" if not problems else
              f"{when}: not docked: " + "; ".join(problems)
              + f" (docked: latched, pins seated, within {bound.lateral_mm:g} mm and "
                f"{bound.roll_deg:g}° of the seated pose)")
    return Check(name, not problems, detail, figures, {**bound.as_dict(), "held": True,
                                                       "pins": "seated"})


def check_released(plate: Face, separation_mm: float | None, still_connected: bool) -> Check:
    """The released plate apart (beyond pin reach) and no truth connection left."""
    bound = {"separation_mm": bounds.RELEASED_MM, "connected": False}
    if separation_mm is None:
        return Check("release", False, f"release: plate {list(plate)} is missing from the truth",
                     bound=bound)
    problems = []
    if separation_mm < bounds.RELEASED_MM:
        problems.append(f"only {separation_mm:.1f} mm from where it was held, needs "
                        f"{bounds.RELEASED_MM:g} (beyond pin reach)")
    if still_connected:
        problems.append("still connected in the ground truth")
    detail = (f"release: plate {list(plate)} " + ("; ".join(problems) if problems else
              f"{separation_mm:.1f} mm away and free"))
    return Check("release", not problems, detail,
                 {"separation_mm": separation_mm, "connected": still_connected}, bound)


def check_mounts(mounts: dict[Face, bool], released: Face | None) -> Check:
    """Each latched mount's plate still on its frame, except the one the task released."""
    wrong = [(p, on) for p, on in sorted(mounts.items()) if on == (p == released)]
    figures = {f"{p[0]}/{p[1]}": on for p, on in sorted(mounts.items())}
    if not wrong:
        return Check("mounts", True, "every latched mount as the task leaves it", figures)
    plate, on = wrong[0]
    what = "is still on" if on else "left"
    return Check("mounts", False, f"plate {list(plate)} {what} its frame, against the task",
                 figures)


def check_topology(fields: dict[str, Any]) -> Check:
    ok = bool(fields["matches_truth"])
    detail = ("the topology the robot reported matches the truth" if ok else
              f"the topology the robot reported ({fields['source']}) differs from the truth")
    return Check("topology", ok, detail, {"matches_truth": ok, "source": fields["source"]},
                 {"matches_truth": True})


def first_failure(checks: list[Check]) -> str:
    """The first failed check's line, or "" when all passed."""
    return next((c.detail for c in checks if not c.ok), "")
