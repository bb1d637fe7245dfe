"""What the medium-range methods compare readings with: the nominal model, saturation, the gap.

Shared by both methods (:mod:`~coordinator.medium_range.computed_offset`,
:mod:`~coordinator.medium_range.centering`): units, the nominal readings of
one exchange or of both plates' slots (:func:`centering_model`), their
finite-difference derivatives, which readings are saturated, the noise
weights, and the gap whose aligned readings match best (:func:`fit_gap`).
"""


from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from physics.parts.datasheet import datasheet
from physics.parts.ir_model import facing_readings
from physics.parts.ir_parts import ADC_MAX, NoiseSpec
from physics.parts.mating import aligned_offset

MM = 1e-3
DEG = math.pi / 180.0

PARAMS = ("x", "y", "z", "alpha", "beta", "gamma")
"""Names of the six offset components, in order."""

CENTERING_PARAMS = PARAMS[1:]
"""The five dimensions the centering equations solve for (x has its own energy)."""

SCALE = np.array([MM, MM, MM, DEG, DEG, DEG])
"""Offset units used for conditioning and steps: 1 mm and 1 degree. A solver working in
metres and radians would see a false 50:1 imbalance between translations and angles."""

G3_BAND = (0.010, 0.050)
"""m. Gap band in which the G3 computed offset is well conditioned (paper IV-B: "well
conditioned in the 10-50mm range"; below 10 mm the receivers saturate)."""

G2_WORKING_GAP = 0.030
"""m. Gap assumed for G2 derivatives when the caller gives none: where long range leaves the
plates (paper IV-D1: "approximately 30mm apart"), between the 20 mm blind distance and the
peak of the lensed parts' curve (about 36 mm). The G2 readings cannot tell the gap themselves
(the aligned intensity rises and falls again), so callers should pass their own estimate."""

BLIND_MARGIN_M = 0.005
"""m. Centering does not close the gap below the blind distance plus this: 5 mm above G2's
20 mm (paper III-D) the readings still carry 200+ counts; short range closes the rest."""


def min_centering_gap(generation: str) -> float:
    """Where centering stops closing the gap: just above the blind distance, or 0 (G3)."""
    blind = datasheet(generation).ir.blind_gap_m
    return 0.0 if blind is None else blind + BLIND_MARGIN_M


G2_MIN_GAP = min_centering_gap("G2")
"""m. G2's (25 mm)."""


def centering_model(generation: str, offset: Sequence[float] | np.ndarray) -> np.ndarray:
    """Nominal readings in :func:`centering_labels` order for ``offset`` (``(6,)`` or ``(N, 6)``).

    G2 (paired slots): :func:`physics.parts.ir_model.facing_readings`. G3: both emission
    slots concatenated.
    """
    if datasheet(generation).ir.paired_slots:
        return facing_readings(generation, offset)
    return np.concatenate([facing_readings(generation, offset, emitting_plate=1),
                           facing_readings(generation, offset, emitting_plate=2)], axis=-1)


def centering_jacobian(generation: str, gap: float) -> np.ndarray:
    """Derivatives of the nominal :func:`centering_model` readings at the aligned pose at
    ``gap`` (m): ``(n_readings, 6)``, counts per mm (x, y, z) and per degree (angles).

    What :func:`centering_step` takes ``dU/dp`` from; ``equation_matrix(gen)[1] @ J`` gives
    each equation's ``dU/dp - dV/dp``. Cached (read-only): do not mutate it.
    """
    return _centering_jacobian(generation, float(gap).hex())


@lru_cache(maxsize=1024)
def _centering_jacobian(generation: str, gap_hex: str) -> np.ndarray:
    # A pure function of (generation, gap), asked again at every step at the same fitted
    # gap; keyed by the gap's bits, as 0.0 == -0.0 would mix two signs of zero.
    _, jac = fd_jacobian(lambda q: centering_model(generation, q),
                         aligned_offset(float.fromhex(gap_hex)), FD_STEPS)
    out = jac * SCALE
    out.setflags(write=False)
    return out


@lru_cache(maxsize=None)
def docked_readings(generation: str) -> np.ndarray:
    """The nominal :func:`centering_model` readings of docked plates (gap 0; read-only)."""
    out = centering_model(generation, aligned_offset(0.0))
    out.setflags(write=False)
    return out


def exchange_model(generation: str, offsets: np.ndarray, emitting_plate: int) -> np.ndarray:
    """Nominal readings of one exchange (16) for ``offsets``, ``emitting_plate`` lit (G3)."""
    return facing_readings(generation, offsets, emitting_plate=emitting_plate)


def fd_jacobian(fn, p: np.ndarray, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(f(p), df/dp)`` by central differences, all 13 evaluations in one vectorised call."""
    n = len(p)
    pts = np.tile(p, (2 * n + 1, 1))
    for k in range(n):
        pts[1 + 2 * k, k] += steps[k]
        pts[2 + 2 * k, k] -= steps[k]
    vals = fn(pts)
    jac = np.stack([(vals[1 + 2 * k] - vals[2 + 2 * k]) / (2 * steps[k]) for k in range(n)],
                   axis=-1)
    return vals[0], jac


FD_STEPS = np.array([1e-5, 1e-5, 1e-5, 1e-4, 1e-4, 1e-4])
"""Finite-difference steps (m, rad): 0.01 mm and 0.006 deg, small against the curves' scales
and far above round-off of ~1000-count readings."""


def saturated(readings: np.ndarray, ambient: np.ndarray | float = 0.0,
              level: float = ADC_MAX) -> np.ndarray:
    """Which ambient-subtracted readings come from a lit sample at full scale.

    The firmware reports ``adc(lit) - adc(dark)``; a clipped lit sample shows as
    ``level - ambient``. Pass the ambient (dark) readings if known; with 0 only readings at
    ``level`` count as saturated.
    """
    r = np.asarray(readings, dtype=float)
    return r + np.asarray(ambient, dtype=float) >= level - 0.5


def noise_weights(readings: np.ndarray, noise: NoiseSpec, model_sigma: float) -> np.ndarray:
    """1/sigma per reading: read noise, shot-like noise and a relative model uncertainty."""
    level = np.maximum(readings, 0.0)
    var = noise.read_sigma ** 2 + ((noise.relative_sigma ** 2 + model_sigma ** 2) * level ** 2)
    return 1.0 / np.sqrt(var)


# --------------------------------------------------------------------------- gap from readings

GAP_GRID_STEP = 0.00025
"""m. Resolution of :func:`fit_gap`'s search."""


@lru_cache(maxsize=None)
def _aligned_table(generation: str, centering: bool, emitting_plate: int,
                   max_gap: float) -> tuple[np.ndarray, np.ndarray]:
    grid = np.arange(0.0, max_gap + 1e-9, GAP_GRID_STEP)
    offs = np.zeros((len(grid), 6))
    offs[:, 0] = grid
    offs[:, 3] = math.pi
    table = (centering_model(generation, offs) if centering
             else exchange_model(generation, offs, emitting_plate))
    grid.setflags(write=False)
    table.setflags(write=False)
    return grid, table


def fit_gap(generation: str, readings: Sequence[float] | np.ndarray, *,
            ambient: np.ndarray | float = 0.0, centering: bool = False,
            emitting_plate: int = 1, max_gap: float = 0.080,
            model_sigma: float = 0.2) -> float:
    """Gap (m) whose aligned nominal readings best match ``readings`` (a 1-D search).

    Saturated readings are kept as censored data: the model must reach saturation there too,
    which places the gap below ~10 mm on G3 even when every unsaturated reading is a weak
    cross pair. Residuals are weighted by the nominal noise plus ``model_sigma`` relative
    uncertainty (lateral and angular offsets and part variation change the readings too).
    Meant for G3, whose curves fall monotonically with distance; on G2 the aligned intensity
    rises and falls again and the fit is ambiguous. ``centering`` selects the
    :func:`centering_labels` layout (both slots) instead of one exchange's 16.
    """
    r = np.asarray(readings, dtype=float).reshape(-1)
    grid, table = _aligned_table(generation, centering, emitting_plate, float(max_gap))
    sat = saturated(r, ambient)
    level = ADC_MAX - np.broadcast_to(np.asarray(ambient, dtype=float), r.shape)
    w = noise_weights(np.where(sat, level, r), datasheet(generation).ir.optics.noise, model_sigma)
    err = r - table                  # (grid, readings); saturated columns censored below
    if sat.any():
        err[:, sat] = np.maximum(level[sat] - table[:, sat], 0.0)
    err *= w
    return float(grid[int(np.argmin(np.sum(err ** 2, axis=1)))])
