"""The computed offset method: the 6-D offset solved from one reading set (paper III-B, IV-B)."""


from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from coordinator.medium_range.model import (FD_STEPS, SCALE, exchange_model, noise_weights,
                                            saturated)
from physics.parts.datasheet import datasheet
from physics.parts.ir_model import reading_labels
from physics.parts.ir_parts import ADC_MAX, NoiseSpec
from physics.parts.mating import aligned_offset

@dataclass(frozen=True)
class OffsetEstimate:
    """Result of :func:`estimate_offset`.

    ``singular_values`` are those of the noise-weighted Jacobian with the offset in mm and
    degrees, i.e. in standard deviations of reading noise per mm / per degree; ``condition``
    is their ratio (inf when the readings do not determine all six components) and
    ``std_error`` the 1-sigma error (m, rad) the reading noise alone would leave.
    """

    offset: np.ndarray
    converged: bool
    iterations: int
    residual: float
    """RMS of (reading - model) over the readings used, counts."""
    condition: float
    singular_values: np.ndarray
    std_error: np.ndarray
    used: np.ndarray
    """Mask of the readings used (not saturated, above ``min_signal``)."""
    log_gains: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Fitted log gain of each part (:func:`part_incidence` order) when ``gain_prior`` was
    given; empty otherwise."""

    @property
    def gap(self) -> float:
        """The estimated gap (x component), m."""
        return float(self.offset[0])


STAGES = ((True, False, False, False, False, False),
          (True, True, True, False, False, False),
          (True, True, True, True, True, True))
"""Offset components freed in each stage of :func:`estimate_offset`'s continuation (part
gains, when fitted, join the last stage)."""

RESTART_TILTS = ((0.0, 0.0),) + tuple((a * math.radians(12.0), g * math.radians(12.0))
                                      for a, g in ((1, 0), (-1, 0), (0, 1), (0, -1)))
"""(alpha, gamma) added to the initial guess for the parallel starts of the fit."""

_LADDER = 4.0 ** np.arange(10)
"""Damping multipliers tried together in one Levenberg iteration."""


def _levenberg(linearize, costs, P: np.ndarray, free: np.ndarray, scale: np.ndarray,
               max_iterations: int, tolerance: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Levenberg-damped Gauss-Newton over the ``free`` parameters, for several starts at once.

    ``P`` is ``(K, n_par)`` in SI units; ``scale`` converts solver units (mm, degrees, log
    gain) to them. ``linearize(P) -> (residuals (K, m), Jacobians (K, m, n_par))``, weighted,
    Jacobians per solver unit; ``costs(Q)`` the weighted squared misfit of each row of ``Q``.
    Both are single vectorised model calls, so K starts cost little more than one. Each
    iteration solves the damped step through an SVD for a ladder of damping values at once
    and keeps, per start, the least-damped step that lowers the cost.

    Returns ``(P, converged (K,), iterations)``; a start has converged when its step falls
    below ``tolerance`` (solver units) or no step lowers its cost (a minimum).
    """
    P = P.copy()
    K, n_par = P.shape
    res, js = linearize(P)
    cost = np.einsum("km,km->k", res, res)
    lam = np.full(K, np.nan)
    done = np.zeros(K, dtype=bool)
    it = 0
    for it in range(1, max_iterations + 1):
        act = np.nonzero(~done)[0]
        if act.size == 0:
            break
        u, s, vt = np.linalg.svd(js[act][:, :, free], full_matrices=False)
        flat = s[:, 0] == 0.0                      # readings blind to the free parameters
        first = np.isnan(lam[act])
        lam[act[first]] = 1e-3 * s[first, 0] ** 2
        g = np.einsum("kmi,km->ki", u, res[act])
        lams = lam[act, None] * _LADDER            # (A, L)
        coef = s[:, None, :] * g[:, None, :] / (s[:, None, :] ** 2 + lams[:, :, None] + 1e-300)
        steps = np.zeros((len(act), len(_LADDER), n_par))
        steps[:, :, free] = np.einsum("kli,kij->klj", coef, vt)
        trial = costs((P[act, None, :] + steps * scale).reshape(-1, n_par))
        ok = trial.reshape(len(act), len(_LADDER)) <= cost[act, None]
        moved = []
        for a, k in enumerate(act):
            better = np.nonzero(ok[a])[0]
            if flat[a] or better.size == 0:
                done[k] = True                    # no step lowers the cost: at a minimum
                continue
            j = int(better[0])
            P[k] += steps[a, j] * scale
            lam[k] = max(lams[a, j] / 3.0, 1e-12 * s[a, 0] ** 2)
            if float(np.max(np.abs(steps[a, j]))) < tolerance:
                done[k] = True
            moved.append(k)
        if moved:
            idx = np.array(moved)
            res_m, js_m = linearize(P[idx])
            res[idx], js[idx] = res_m, js_m
            cost[idx] = np.einsum("km,km->k", res_m, res_m)
    return P, done, it


def part_incidence(generation: str, emitting_plate: int = 1) -> tuple[tuple[str, ...], np.ndarray]:
    """``(part names, M)`` with ``M[i, k] = 1`` when reading i (one exchange's 16) involves
    part k (an emitter or detector): the structure of per-part gain errors.

    G3: the emitting plate's four emitters and the other plate's four detectors. G2: both
    plates' emitters (8) and receivers (4).
    """
    lay = datasheet(generation).ir.optics.layout
    if datasheet(generation).ir.paired_slots:
        parts = ([f"{x}@{j}" for j in "12" for x in lay.emitter_names]
                 + [f"{i}@{j}" for j in "12" for i in lay.detector_names])
        idx = {n: k for k, n in enumerate(parts)}
        mat = np.zeros((16, len(parts)))
        for n, lab in enumerate(reading_labels(generation)):     # X i j: receiver i of plate j
            x, i, j = lab[0], lab[1], lab[2]
            mat[n, idx[f"{x}@{3 - int(j)}"]] = 1.0
            mat[n, idx[f"{i}@{j}"]] = 1.0
        return tuple(parts), mat
    e_plate, d_plate = emitting_plate, 3 - emitting_plate
    parts = ([f"{e}@{e_plate}" for e in lay.emitter_names]
             + [f"{d}@{d_plate}" for d in lay.detector_names])
    mat = np.zeros((16, len(parts)))
    for n in range(16):
        mat[n, n // 4] = 1.0
        mat[n, 4 + n % 4] = 1.0
    return tuple(parts), mat


def estimate_offset(generation: str, readings: Sequence[float] | np.ndarray,
                    initial_offset: Sequence[float] | np.ndarray | None = None, *,
                    emitting_plate: int = 1, ambient: np.ndarray | float = 0.0,
                    min_signal: float = 0.5, max_iterations: int = 60,
                    tolerance: float = 1e-4, model_sigma: float = 0.0,
                    gain_prior: float | None = None,
                    noise: NoiseSpec | None = None) -> OffsetEstimate:
    """Computed offset method: solve the 6-D offset from one reading set (paper III-B, IV-B).

    ``readings`` are the 16 ambient-subtracted readings in the order of
    :func:`physics.parts.ir_model.reading_labels` (G3: one plate's slot, emitter ``emitting_plate``;
    G2: both plates). ``initial_offset`` defaults to the aligned pose at 30 mm (where long
    range leaves the plates). Saturated readings (see :func:`saturated`) and readings at or
    below ``min_signal`` counts are ignored: the first are clipped, the second carry no
    information (an unlit pair, or noise). Residuals are weighted by the nominal noise of
    each measured reading (``noise``, default the generation's) plus ``model_sigma``
    relative model uncertainty.

    Levenberg-damped Gauss-Newton with an SVD at each step, in mm/degree units, stopping
    when a step is below ``tolerance`` (mm or degrees). The fit runs in stages (the gap
    alone, then the position, then all six) from the initial guess and from guesses tilted
    12 degrees about y or z, all at once; the best fit is kept. (From a guess far off, a
    large lateral offset can pass for a tilt: a local minimum.)

    ``gain_prior`` (not in the paper; off by default): also fit each part's gain, as a log
    gain with a zero-mean Gaussian prior of that relative sigma (a datasheet's intensity /
    sensitivity tolerance, e.g. 0.15). The plate's actual gains stay unknown to the
    coordinator; they are estimated from the same 16 readings, which on G3 roughly halves
    the error part-to-part gain spread leaves in the angles.

    ``converged`` is False if the best start ran out of iterations, there were fewer usable
    readings than unknowns, the readings did not determine all six components, or the answer
    contradicts the saturated readings.
    """
    gen = datasheet(generation).ir.optics
    noise = noise or gen.noise
    r = np.asarray(readings, dtype=float).reshape(-1)
    if r.shape != (16,):
        raise ValueError(f"estimate_offset takes the 16 readings of one exchange, got {r.shape}")
    initial = np.array(aligned_offset(0.030) if initial_offset is None else initial_offset,
                       dtype=float)
    used = (~saturated(r, ambient)) & (r > min_signal)
    n_used = int(used.sum())
    # Weights from the measured readings, fixed through the iteration: weights that followed
    # the model would reward inflating the prediction (its sigma grows with it).
    w = noise_weights(r, noise, model_sigma)[used]
    if gain_prior is None:
        inc = np.zeros((16, 0))
    else:
        inc = part_incidence(generation, emitting_plate)[1]
    n_gain = inc.shape[1]
    inc_u = inc[used]
    scale = np.concatenate([SCALE, np.ones(n_gain)])
    prior_w = 1.0 / gain_prior if gain_prior else 0.0

    def model(offsets: np.ndarray) -> np.ndarray:
        return exchange_model(generation, offsets, emitting_plate)

    def predict(Q: np.ndarray) -> np.ndarray:
        f = model(Q[:, :6])
        return f * np.exp(Q[:, 6:] @ inc.T) if n_gain else f

    def linearize(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        K = len(P)
        pts = np.repeat(P[:, :6], 13, axis=0).reshape(K, 13, 6)
        for k in range(6):
            pts[:, 1 + 2 * k, k] += FD_STEPS[k]
            pts[:, 2 + 2 * k, k] -= FD_STEPS[k]
        vals = model(pts.reshape(-1, 6)).reshape(K, 13, -1)[:, :, used]
        gain = np.exp(P[:, 6:] @ inc_u.T) if n_gain else np.ones((K, n_used))
        f = vals[:, 0] * gain
        jac = (vals[:, 1::2] - vals[:, 2::2]) / (2 * FD_STEPS[None, :, None])  # (K, 6, n)
        jac = np.swapaxes(jac, 1, 2) * (gain * w)[:, :, None] * SCALE          # per mm / deg
        res = (r[used] - f) * w
        if not n_gain:
            return res, jac
        # d f / d log g = f for the parts in the reading; the prior adds g / sigma rows.
        jg = (f * w)[:, :, None] * inc_u[None]
        top = np.concatenate([jac, jg], axis=2)
        bottom = np.concatenate([np.zeros((K, n_gain, 6)),
                                 np.broadcast_to(prior_w * np.eye(n_gain), (K, n_gain, n_gain))],
                                axis=2)
        return (np.concatenate([res, -prior_w * P[:, 6:]], axis=1),
                np.concatenate([top, bottom], axis=1))

    def costs(Q: np.ndarray) -> np.ndarray:
        res = (r[used] - predict(Q)[:, used]) * w
        out = np.einsum("ij,ij->i", res, res)
        return out + (prior_w ** 2) * np.einsum("ij,ij->i", Q[:, 6:], Q[:, 6:])

    p = np.concatenate([initial, np.zeros(n_gain)])
    converged, iterations = False, 0
    if n_used >= 6:
        stages = [np.concatenate([np.asarray(st), np.zeros(n_gain, dtype=bool)]) for st in STAGES]
        if n_gain:
            stages.append(np.ones(6 + n_gain, dtype=bool))
        P, _, n = _levenberg(linearize, costs, p[None], stages[0], scale, max_iterations,
                             tolerance)
        iterations += n
        starts = np.repeat(P, len(RESTART_TILTS), axis=0)
        starts[:, 3] += [t[0] for t in RESTART_TILTS]
        starts[:, 5] += [t[1] for t in RESTART_TILTS]
        done = np.zeros(len(starts), dtype=bool)
        for free in stages[1:]:
            starts, done, n = _levenberg(linearize, costs, starts, free, scale, max_iterations,
                                         tolerance)
            iterations += n
        best = int(np.argmin(costs(starts)))
        p, converged = starts[best], bool(done[best])

    f = predict(p[None])[0]
    if n_used:
        _, js = linearize(p[None])
        js = js[0]
        s = np.linalg.svd(js[:n_used, :6], compute_uv=False)
        jtj = js.T @ js
    else:
        s = np.zeros(0)
    full_rank = len(s) >= 6 and s[-1] > 1e-12 * max(s[0], 1e-300)
    condition = float(s[0] / s[-1]) if full_rank else math.inf
    if full_rank:
        # With gains fitted, the offset's marginal error includes what they could absorb.
        var = np.diag(np.linalg.inv(jtj))[:6]
        std = np.where(var > 0, np.sqrt(np.abs(var)), math.inf) * SCALE
    else:
        std = np.full(6, math.inf)
    rms = float(np.sqrt(np.mean((r - f)[used] ** 2))) if n_used else math.inf
    # Saturated readings are left out of the fit, but an answer that puts them well below
    # full scale contradicts them (on G3, cross pairs alone have a second, far solution).
    sat = saturated(r, ambient)
    level = ADC_MAX - np.broadcast_to(np.asarray(ambient, dtype=float), r.shape)
    consistent = bool(np.all(f[sat] >= 0.9 * level[sat]))
    return OffsetEstimate(p[:6].copy(), bool(converged and full_rank and consistent), iterations,
                          rms, condition, s, std, used, p[6:].copy())
