"""The bounds every docking phase is judged by: the paper's tolerances and the
connector's seated play, in one place.

The judge (``deploy/judge.py``) and the emulated connector
(``physics/pins.py``) read them from here. Robot code has its own goals and
never imports this (it is the world's and the operator's view).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from physics.parts.datasheet import datasheet


@dataclass(frozen=True)
class PoseBound:
    """Upper bounds on the components of an end error (``deploy.truth_figures.end_error``)."""

    lateral_mm: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    gap_mm: tuple[float, float] | None = None   # (low, high), or None: any gap

    def beyond(self, error: dict[str, float]) -> list[str]:
        """The components past their bounds, as ``"lateral 4.2 mm > 3"``."""
        out = [f"{name.split('_')[0]} {error[name]:.1f} {name.split('_')[1]} > {bound:g}"
               for name, bound in (("lateral_mm", self.lateral_mm), ("roll_deg", self.roll_deg),
                                   ("pitch_deg", self.pitch_deg), ("yaw_deg", self.yaw_deg))
               if error[name] > bound]
        if self.gap_mm is not None and not self.gap_mm[0] <= error["gap_mm"] <= self.gap_mm[1]:
            out.append(f"gap {error['gap_mm']:.1f} mm outside {self.gap_mm[0]:g}-"
                       f"{self.gap_mm[1]:g}")
        return out

    def as_dict(self) -> dict[str, float | list[float]]:
        out: dict[str, float | list[float]] = {
            "lateral_mm": self.lateral_mm, "roll_deg": self.roll_deg,
            "pitch_deg": self.pitch_deg, "yaw_deg": self.yaw_deg}
        if self.gap_mm is not None:
            out["gap_mm"] = list(self.gap_mm)
        return out


# Paper III: "the medium phase is designed to be effective with independent
# starting errors of up to: 30mm of translational error; ~20° rotational error
# in roll; and ~40° of rotational error in each of yaw and pitch. So the long
# range process must terminate with the two modules being within these bounds."
# The gap must also lie where the IR sees the other plate (the datasheet's band).


def long_range_bound(generation: str) -> PoseBound:
    """Where long range must end: inside medium range's acquisition region and the IR band."""
    return PoseBound(30.0, 20.0, 40.0, 40.0, datasheet(generation).ir.band_mm)


# Paper III: "The short range process can tolerate up to 3mm of translational
# error and 8° of rotational error. So the medium range process must achieve at
# least this level before concluding." The capture region of the chamfers.
CAPTURE_LATERAL_MM = 3.0
CAPTURE_ROTATION_DEG = 8.0
MEDIUM_RANGE = PoseBound(CAPTURE_LATERAL_MM, CAPTURE_ROTATION_DEG, CAPTURE_ROTATION_DEG,
                         CAPTURE_ROTATION_DEG)

# How far the pin tips stand proud of the face (assumed from paper IV-D: at
# about 10 mm apart the G3 pins are "just about level with" the holes). Short
# range must end with the pins in the chamfers: inside the capture region and
# closer than this; a released plate must end beyond it.
PIN_LENGTH_MM = 10.0
SHORT_RANGE = PoseBound(CAPTURE_LATERAL_MM, CAPTURE_ROTATION_DEG, CAPTURE_ROTATION_DEG,
                        CAPTURE_ROTATION_DEG, (-math.inf, PIN_LENGTH_MM))

# The seated pose's mechanical play, from the part's geometry (assumed, the
# paper gives no figure): the pins sit PIN_RADIUS_MM from the plate's centre
# in bores with BORE_CLEARANCE_MM of radial clearance, so a seated plate can
# shift by that clearance and tilt by atan(2 c / 2 r) = 0.7°; the simulator's
# soft contacts and weld add about as much again. Docked means inside this:
# seated pins leave no room for more.
PIN_RADIUS_MM = 20.0
BORE_CLEARANCE_MM = 0.25
SEATED_LATERAL_MM = 2 * BORE_CLEARANCE_MM
SEATED_ROTATION_DEG = 1.0
SEATED_GAP_MM = 0.5
SEATED = PoseBound(SEATED_LATERAL_MM, SEATED_ROTATION_DEG, SEATED_ROTATION_DEG,
                   SEATED_ROTATION_DEG, (-SEATED_GAP_MM, SEATED_GAP_MM))

# A released plate is apart when it is beyond pin reach of where it was held.
RELEASED_MM = PIN_LENGTH_MM
