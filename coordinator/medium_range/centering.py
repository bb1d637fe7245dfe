"""The centering method: balance the readings' invariant equations, then close the gap (III-B)."""


from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coordinator.medium_range.equations import ANGLE_SENSING, equation_matrix
from coordinator.medium_range.model import (DEG, G2_WORKING_GAP, MM, SCALE, centering_jacobian,
                                            docked_readings, fit_gap, min_centering_gap,
                                            saturated)
from physics.parts.datasheet import datasheet

@dataclass(frozen=True)
class CenteringStep:
    """Result of :func:`centering_step`.

    ``delta`` is the Gauss-Newton change of the offset ``(x, y, z, alpha, beta, gamma)``
    (m, rad) toward centred; move by ``step_scale * delta``, read again, repeat.
    """

    delta: np.ndarray
    step_scale: float
    energies: np.ndarray
    """Per equation (:attr:`names`), ``E = (U - V)^2 / 2`` (counts^2); 0 where unused."""
    names: tuple[str, ...]
    imbalance: np.ndarray
    """``U - V`` per equation (counts)."""
    used: np.ndarray
    """Equations in use: those with at least one unsaturated term."""
    J: np.ndarray
    """``sum (U - V)(dU/dp - dV/dp)`` over the equations used, p = (y, z, alpha, beta,
    gamma) in mm and degrees (5,)."""
    H: np.ndarray
    """``sum (dU/dp - dV/dp)(dU/dp - dV/dp)^T`` (5, 5), same units."""
    singular_values: np.ndarray
    """Of the stacked equation gradients (counts per mm / degree)."""
    energy_x: float
    """``E = 1/2 sum (r - r_docked)^2`` over the live readings (counts^2)."""
    dE_dx: float
    """counts^2 per mm."""
    d2E_dx2: float
    """Gauss-Newton ``sum (dr/dx)^2``, counts^2 per mm^2."""
    gap: float
    """Gap (m) at which the derivatives were taken."""
    centred: bool
    """The remaining lateral/angular step is inside the gate, so the x step is (partly)
    included."""


def centering_step(generation: str, readings: Sequence[float] | np.ndarray,
                   gap: float | None = None, *, ambient: np.ndarray | float = 0.0,
                   damping: float = 0.3, relative_damping: float = 0.05, gain: float = 0.5,
                   max_translation: float = 0.002, max_rotation: float = math.radians(3.0),
                   centred_translation: float = 0.0003, centred_rotation: float = math.radians(0.3),
                   centred_roll: float = math.radians(1.5),
                   min_gap: float | None = None, min_signal: float = 0.5) -> CenteringStep:
    """One centering step (paper III-B; G3 as modified in IV-B).

    ``readings`` in :func:`centering_labels` order (G2: 16; G3: 32 = both slots, also
    accepted as ``(2, 16)``). ``gap`` is the caller's gap estimate (m) for the derivatives:
    G3 fits it from the readings when None (:func:`fit_gap`); G2 uses
    :data:`G2_WORKING_GAP` (its readings cannot tell), so pass the running estimate.

    y, z, alpha, beta, gamma: ``H dp + J = 0`` summed over the equations in use,
    solved through the SVD of the stacked gradients with Levenberg damping
    ``lambda = damping^2 + (relative_damping * s_max)^2`` (``damping`` in counts per mm or
    degree, ``s_max`` the largest singular value): a direction the readings see far more
    weakly than the best one gets no large step. Real plates never balance exactly (part
    variation), and without it such a direction would be driven by that misbalance alone.
    Saturated readings keep their clipped value in ``U - V`` but get zero derivatives (a
    clipped reading does not respond to small moves); equations with every term saturated
    are left out.

    G3 below ~10 mm (no opposite-pair equation live, all saturated): y, z and the angles are
    held and only the gap closes; the cross pairs left see the plates at grazing incidence,
    where mounting tilt outweighs the plate's own.

    x: ``dx = -(dE/dx)/(d2E/dx2)`` with ``E = 1/2 sum (r - r_docked)^2`` over the live
    readings, ``r_docked`` the nominal readings of docked plates (gap 0). For G2 those are
    all zero (the recesses blind the parts), which is the paper's ``E = 1/2 sum X_ij^2``;
    for G3 the opposite pairs brighten as the gap closes, so the energy is measured from
    the docked readings ("modified to model the new ... geometries"). The x step is taken
    once centred (the paper: "once the plates have been centered"): in full when the
    remaining lateral/angular step is nil, not at all beyond ``centred_translation`` /
    ``centred_rotation`` / ``centred_roll``, in proportion between. Where the energy would
    open the gap (G2 past its curves' peak, ~36 mm) the step holds the rest and closes in by
    ``max_translation``. The gap estimate never goes below ``min_gap`` (G2 default
    :data:`G2_MIN_GAP`, above the blind distance: short range closes the rest; G3 0).

    ``step_scale`` is ``gain`` reduced so one move stays within ``max_translation`` and
    ``max_rotation``: the method gives a direction for small incremental moves.
    """
    names, cmat = equation_matrix(generation)
    r = np.asarray(readings, dtype=float).reshape(-1)
    if r.shape != (cmat.shape[1],):
        raise ValueError(f"{generation} centering takes {cmat.shape[1]} readings "
                         f"(centering_labels), got {r.size}")
    sat = saturated(r, ambient)
    if gap is None:
        gap = (fit_gap(generation, r, ambient=ambient, centering=True)
               if datasheet(generation).ir.gap_from_readings else G2_WORKING_GAP)
    if min_gap is None:
        min_gap = min_centering_gap(generation)
    gap = float(gap)

    # Derivatives of the nominal model at the aligned pose at the estimated gap.
    jac = centering_jacobian(generation, gap)             # counts per mm / per degree

    # y, z, alpha, beta, gamma from the balance equations.
    # A saturated reading is clipped: it keeps its full-scale value in U - V (it is bright)
    # but does not respond to small moves, so its row of derivatives is zero; so does a
    # reading at zero (unlit, or a pair out of each other's view). An equation with no live
    # term says nothing and is left out.
    live = ~sat & (r > min_signal)
    used = np.any((np.abs(cmat) > 0) & live[None, :], axis=1)
    imbalance = cmat @ r
    grads = cmat @ np.where(live[:, None], jac[:, 1:], 0.0)   # d(U - V)/dp, (10, 5)
    # G3 below ~10 mm: every opposite pair saturates and only the cross pairs are left. They
    # see the plates at grazing incidence, where a part's mounting tilt outweighs the
    # plate's (4 degrees changes cos 75 degrees by a quarter): steering by them walks the
    # faces millimetres off. So once no opposite-pair equation is live, y, z and the angles
    # are held where the opposite pairs left them and only the gap closes.
    hold = bool(ANGLE_SENSING.get(generation)) and not any(
        used[names.index(n)] for n in ANGLE_SENSING.get(generation, ()))
    res_u, g_u = imbalance[used], grads[used]
    J = g_u.T @ res_u
    H = g_u.T @ g_u
    dp = np.zeros(5)
    s = np.zeros(0)
    if used.any():
        u, s, vt = np.linalg.svd(g_u, full_matrices=False)
        if not hold:
            # Damped Gauss-Newton: the same solution as H dp + J = 0 without damping,
            # computed from the gradients so the condition number is not squared.
            lam = damping ** 2 + (relative_damping * s[0]) ** 2
            dp = -vt.T @ (s * (u.T @ res_u) / (s * s + lam))
    energies = np.where(used, 0.5 * imbalance ** 2, 0.0)

    # x from the summed-intensity energy, over the live readings.
    docked = docked_readings(generation)
    diff = (r - docked)[live]
    dr_dx = jac[live, 0]                                  # counts per mm
    energy_x = 0.5 * float(diff @ diff)
    dE = float(diff @ dr_dx)
    d2E = float(dr_dx @ dr_dx)
    past_peak = not (dE > 0.0 and d2E > 1e-12)
    dx_mm = -dE / d2E if not past_peak else 0.0

    lateral = float(np.abs(dp[:2]).max()) * MM
    angular = max(abs(dp[2]), abs(dp[4])) * DEG           # alpha, gamma: tilt
    roll = abs(dp[3]) * DEG
    # "Once the plates have been centered": the gap closes at full rate when the remaining
    # correction is nil and not at all beyond centred_translation / centred_rotation, in
    # between in proportion (a hard gate would stall on reading noise).
    off_centre = max(lateral / centred_translation, angular / centred_rotation,
                     roll / centred_roll)
    centred = off_centre < 1.0
    dx = dx_mm * MM * max(0.0, 1.0 - off_centre)
    if past_peak:
        # The energy would open the gap: the plates are past the peak of the curves (G2's
        # lensed parts peak near 36 mm). There it has no basin toward docking, and the
        # balance derivatives are near their change of sign, so on real plates they may
        # point the wrong way. Hold the rest and close in by one step on the gap estimate.
        dp[:] = 0.0
        dx = -max_translation
    dx = max(dx, min_gap - gap)       # never below min_gap; back off if already there
    delta = np.concatenate([[dx], dp * SCALE[1:]])

    # Suggested fraction of delta for one move: small incremental steps (paper III-B).
    t = float(np.linalg.norm(delta[:3]))
    a = float(np.linalg.norm(delta[3:]))
    scale = gain
    if t * scale > max_translation:
        scale = max_translation / t
    if a * scale > max_rotation:
        scale = max_rotation / a
    return CenteringStep(delta, float(scale), energies, names, imbalance, used, J, H, s,
                         energy_x, dE, d2E, gap, bool(centred))
