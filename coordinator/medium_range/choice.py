"""Which medium-range method to run next (paper IV-B: computed offset in its band)."""


from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coordinator.medium_range.computed_offset import OffsetEstimate
from coordinator.medium_range.model import G3_BAND, fit_gap, saturated
from physics.parts.datasheet import datasheet

@dataclass(frozen=True)
class MethodChoice:
    """Result of :func:`choose_method`: ``method`` is ``"computed_offset"`` or ``"centering"``."""

    method: str
    reason: str
    gap: float | None
    """The gap (m) the decision was based on, if one was available."""


def choose_method(generation: str, readings: Sequence[float] | np.ndarray,
                  last_estimate: OffsetEstimate | None = None, *,
                  ambient: np.ndarray | float = 0.0, band: tuple[float, float] = G3_BAND,
                  max_std_error: tuple[float, float] = (0.001, math.radians(2.5)),
                  emitting_plate: int = 1) -> MethodChoice:
    """Pick the medium-range method for the next step (paper IV-B).

    Computed offset only where it is well conditioned: G3, no saturated reading, the gap
    (from ``last_estimate`` if it converged, else :func:`fit_gap` on ``readings``) inside
    ``band``, and, when a last estimate is given, its predicted noise error within
    ``max_std_error`` (translation m, rotation rad: the largest component of its
    :attr:`OffsetEstimate.std_error`; on G3 that bound is passed near 55 mm). Otherwise
    centering; always on G2, whose computed offset fails on real plates (paper III-D).
    ``readings`` are one exchange's 16 (or G3's 32 centering readings; saturation is
    checked on all).
    """
    r = np.asarray(readings, dtype=float).reshape(-1)
    if not datasheet(generation).ir.offset_estimable:
        return MethodChoice("centering", f"{generation}: computed offset is too model-sensitive",
                            None)
    if np.any(saturated(r, ambient)):
        return MethodChoice("centering", "saturated readings", None)
    if last_estimate is not None and last_estimate.converged:
        gap = last_estimate.gap
        trans = float(np.max(last_estimate.std_error[:3]))
        rot = float(np.max(last_estimate.std_error[3:]))
        if trans > max_std_error[0] or rot > max_std_error[1]:
            return MethodChoice("centering", "last estimate poorly conditioned", gap)
    else:
        gap = fit_gap(generation, r, ambient=ambient, centering=r.size == 32,
                      emitting_plate=emitting_plate)
    if not band[0] <= gap <= band[1]:
        return MethodChoice("centering", "gap outside the well-conditioned band", gap)
    return MethodChoice("computed_offset", "inside the well-conditioned band", gap)
