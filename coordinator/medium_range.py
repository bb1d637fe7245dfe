"""Medium-range docking: the computed offset and centering methods (paper III-B, IV-B).

Pure numpy, no bus. The coordinator calls these with the ambient-subtracted
readings it received and turns the answer into a small inverse-kinematics
move (``T_g = T . T_o``, paper III-B). The only model used is the *nominal*
IR model of :mod:`physics.optics` (layout and part curves: the datasheet a
real coordinator would also have). Nothing here sees a plate's mounting
errors, the ambient light or any other simulation state; callers pass the
readings and, where needed, their own running estimate of the gap.

Offsets are the paper's 6-D offset ``<x, y, z, alpha, beta, gamma>`` of
plate 2 in plate 1's frame with the convention of :mod:`physics.optics`
(``T = Trans(x, y, z) Ry(alpha) Rx(beta) Rz(gamma)``, aligned facing
``<x, 0, 0, pi, 0, 0>``). SI units throughout (m, rad); singular values and
sensitivities are reported per mm and per degree, the units a docking
tolerance is stated in.

Computed offset (:func:`estimate_offset`)
    Gauss-Newton on ``readings - model(offset)`` with an SVD at each step
    (the paper's Newton/SVD solver, III-A), Levenberg damping, a staged fit
    (gap, position, all six) from the initial guess and four tilted guesses
    at once, and a finite-difference Jacobian from one vectorised model call.
    Saturated readings and readings at zero carry no information and are
    left out. The singular values of the noise-weighted Jacobian at the
    answer, and the noise-limited ``std_error`` they give, say how well the
    readings pin the offset down: on G3 that is the 10-50 mm band (paper
    IV-B); closer in the opposite pairs saturate, further out the signal
    sinks toward the noise. On G2 the same solver works on perfect plates but
    not on real ones (paper III-D), which is why centering exists. Optionally
    (``gain_prior``, not in the paper) each part's gain is fitted too.

Centering (:func:`centering_step`)
    Pairs of equations ``U = V`` (sums of readings) that stay balanced as
    the plates move in one dimension and tip out of balance in the others.
    Per equation ``E = (U - V)^2 / 2``, ``J = (U - V) (dU/dp - dV/dp)``,
    ``H ~ (dU/dp - dV/dp)(dU/dp - dV/dp)^T``; summed over the equations in
    use, ``H dp + J = 0`` (solved through an SVD, damped) gives the direction
    for ``p = (y, z, alpha, beta, gamma)``. ``dx = -(dE/dx) / (d2E/dx2)``
    comes from a summed-intensity energy once the plates are centred. The
    derivatives are those of the nominal model at the aligned pose
    ``<gap, 0, 0, pi, 0, 0>`` at the caller's gap estimate (G3: fitted from
    the readings when not given): the balance point is the aligned pose, and
    near it the derivatives barely depend on the small offsets being
    corrected. The answer is a direction with a suggested fraction for one
    small move; the caller moves, reads again and repeats.

G2 equations: the paper's five pairs, verbatim (:data:`G2_EQUATIONS`).
G3 equations (:data:`G3_EQUATIONS`): derived here for the four edge-centre
emitter-detector pairs, on both plates' emission slots; see that constant.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from physics.parts.datasheet import datasheet
from physics.parts.ir_model import facing_readings, reading_labels
from physics.parts.ir_parts import ADC_MAX, G2_BLIND_GAP, NoiseSpec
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

G2_MIN_GAP = G2_BLIND_GAP + 0.005
"""m. G2 centering does not close the gap below this: 5 mm above the 20 mm blind distance
(paper III-D) the readings still carry 200+ counts; short range closes the rest."""


# --------------------------------------------------------------------------- equations

G2_EQUATIONS: dict[str, str] = {
    # Paper III-B, verbatim: "hold true as Y changes" etc. X_ij = emitter X of one plate
    # read by receiver i of plate j (physics.optics.reading_labels("G2")).
    "y1": "B12 + D22 + B11 + D21 = A12 + C22 + A11 + C21",
    "y2": "B22 + D12 + B21 + D11 = A22 + C12 + A21 + C11",
    "z1": "A12 + B12 + D21 + C21 = C22 + D22 + B11 + A11",
    "z2": "A22 + B22 + D11 + C11 = C12 + D12 + B21 + A21",
    "alpha1": "B12 + A11 + D22 + C21 = A12 + B11 + C22 + D21",
    "alpha2": "D12 + C11 + B22 + A21 = C12 + D11 + A22 + B21",
    "beta1": "A12 + B11 + B12 + A11 = C22 + D21 + D22 + C21",
    "beta2": "A22 + B21 + B22 + A21 = C12 + D11 + D12 + C11",
    "gamma1": "B12 + C22 + B11 + C21 = A12 + D22 + A11 + D21",
    "gamma2": "A22 + D12 + A21 + D11 = B22 + C12 + B21 + C11",
}
"""The paper's five pairs of G2 centering equations; the key's dimension is the one each pair
is invariant to (``tests/test_optics.py`` checks that under this offset convention)."""

G3_EQUATIONS: dict[str, str] = {
    "y1": "1E+y>2D+z + 1E+z>2D+y + 1E+z>2D-y + 1E-y>2D+z + 2E+y>1D+z + 2E+z>1D+y"
          " + 2E+z>1D-y + 2E-y>1D+z = 1E+y>2D-z + 1E-y>2D-z + 1E-z>2D+y + 1E-z>2D-y"
          " + 2E+y>1D-z + 2E-y>1D-z + 2E-z>1D+y + 2E-z>1D-y",
    "y2": "1E+z>2D+z + 1E-y>2D+y + 2E+z>1D+z + 2E-y>1D+y"
          " = 1E+y>2D-y + 1E-z>2D-z + 2E+y>1D-y + 2E-z>1D-z",
    "z1": "1E+y>2D+z + 1E+y>2D-z + 1E+z>2D-y + 1E-z>2D-y + 2E+z>1D+y + 2E-y>1D+z"
          " + 2E-y>1D-z + 2E-z>1D+y = 1E+z>2D+y + 1E-y>2D+z + 1E-y>2D-z + 1E-z>2D+y"
          " + 2E+y>1D+z + 2E+y>1D-z + 2E+z>1D-y + 2E-z>1D-y",
    "z2": "1E+y>2D-y + 1E+z>2D+z + 2E-y>1D+y + 2E-z>1D-z"
          " = 1E-y>2D+y + 1E-z>2D-z + 2E+y>1D-y + 2E+z>1D+z",
    "alpha1": "1E+y>2D+y + 1E+z>2D-z + 2E+y>1D+y + 2E+z>1D-z"
              " = 1E-y>2D-y + 1E-z>2D+z + 2E-y>1D-y + 2E-z>1D+z",
    "alpha2": "1E+y>2D-z + 1E+z>2D-y + 1E-y>2D+z + 1E-z>2D+y"
              " = 2E+y>1D+z + 2E+z>1D+y + 2E-y>1D-z + 2E-z>1D-y",
    "beta1": "1E+y>2D+y + 1E+z>2D-z + 2E+y>1D+y + 2E-z>1D+z"
             " = 1E-y>2D-y + 1E-z>2D+z + 2E+z>1D-z + 2E-y>1D-y",
    "beta2": "1E+y>2D+y + 1E-z>2D+z + 2E+y>1D+y + 2E+z>1D-z"
             " = 1E+z>2D-z + 1E-y>2D-y + 2E-y>1D-y + 2E-z>1D+z",
    "gamma1": "1E+z>2D-z + 1E-y>2D-y + 2E+y>1D+y + 2E-z>1D+z"
              " = 1E+y>2D+y + 1E-z>2D+z + 2E+z>1D-z + 2E-y>1D-y",
    "gamma2": "2E+y>1D-z + 2E+z>1D-y + 2E-y>1D+z + 2E-z>1D+y"
              " = 1E+y>2D+z + 1E+z>2D+y + 1E-y>2D-z + 1E-z>2D-y",
}
"""G3 centering equations, derived for the edge-centre emitter-detector pairs (paper IV-B:
"modified to model the new emitter and detector geometries").

Notation: ``aE<k>>bD<m>`` is detector m of plate b while emitter k of plate a is lit
(:func:`centering_labels`); centering uses both plates' emission slots, 32 readings. Of the
16 pairs per slot, 4 are *opposite* (the detector straight across the gap from the emitter,
same edge), 8 *adjacent* (parts on neighbouring edges) and 4 *across* (on opposite edges).

Why both slots: the G3 layout is chiral (along each edge the emitter comes before the
detector, counter-clockwise), so the only symmetries that keep a tilt about y or z are
mirrors, and a mirror swaps emitter and detector sites. The nominal parts are reciprocal
(the same cosine response for emitter and detector), so a mirror maps a reading of one slot
onto a reading of the *other* slot; within one plate's 16 readings no combination stays
balanced under alpha or gamma.

Each equation is a sum of single-pair identities ``r_i = r_j``, each pair mapped onto each
other by a symmetry of the two facing plates that survives that dimension's motion:
half-turn about the midline parallel to z (survives y), parallel to y (survives z), inversion
through the midpoint (all translations), mirror in the plane y = 0 (alpha) or z = 0 (gamma),
half-turn about the common normal (beta). With ``delta`` the lateral vector from a pair's
plate-1 part to its plate-2 part and ``m`` its midpoint, at the aligned pose, in plate 1's
frame:

* ``y1``/``y2`` (adjacent / across pairs): U have ``delta_z < 0``, V ``> 0``;
  plate 2 moving +z brightens U. Hold as y, beta and gamma change; sense z (and alpha).
* ``z1``/``z2``: the same with ``delta_y``. Hold as z, alpha, beta change; sense y (and gamma).
* ``alpha1``: opposite pairs, U at ``m_y > 0``. Holds as
  y, z, alpha, beta change; senses gamma (that edge nearer).
* ``gamma1``: opposite pairs, U at ``m_z > 0``. Holds as y, z, beta, gamma change; senses alpha.
* ``beta1``/``beta2``: opposite pairs, U at ``m_y + m_z > 0`` / ``m_y - m_z > 0``. Hold as y,
  z, beta change; sense alpha + gamma and gamma - alpha.
* ``alpha2``/``gamma2``: adjacent pairs whose plate-2 part lies counter-clockwise (about plate
  1's normal) of the plate-1 part balance clockwise ones, plate-1 slot's ccw against plate-2
  slot's cw and vice versa. Hold as y, z, alpha, gamma change; sense roll beta.

``tests/test_medium_range.py`` checks each pair's own invariance on the nominal model and that
together they determine all five dimensions. Compared with G2's, each equation senses nearly
one dimension (the paper's "more linear").
"""

EQUATIONS = {"G2": G2_EQUATIONS, "G3": G3_EQUATIONS}

ANGLE_SENSING = {"G3": ("alpha1", "gamma1", "beta1", "beta2")}
"""Equations of opposite pairs, the ones that see the angles well. With none of them live
(all saturated, G3 below ~10 mm) :func:`centering_step` holds the angles."""


def centering_labels(generation: str) -> tuple[str, ...]:
    """Names of the readings :func:`centering_step` takes, in order.

    G2: the 16 ``X_ij`` of :func:`physics.optics.reading_labels`. G3: 32 readings, plate 1's
    emission slot then plate 2's, ``aE<k>>bD<m>`` (each slot in the order of
    :func:`physics.optics.reading_labels`).
    """
    if generation == "G2":
        return reading_labels("G2")
    if generation == "G3":
        return tuple(f"{a}{lab.split('>')[0]}>{3 - a}{lab.split('>')[1]}"
                     for a in (1, 2) for lab in reading_labels("G3"))
    datasheet(generation)   # raises the standard "unknown generation" error
    raise ValueError(f"no centering equations for {generation!r}")


def _parse(equation: str) -> tuple[list[str], list[str]]:
    """Terms of ``"a + b = c + d"``; terms are separated by " + " (G3 names contain "+")."""
    left, right = equation.split("=")
    return ([t.strip() for t in left.split(" + ")], [t.strip() for t in right.split(" + ")])


@lru_cache(maxsize=None)
def equation_matrix(generation: str) -> tuple[tuple[str, ...], np.ndarray]:
    """``(names, C)``: ``C @ readings`` is ``U - V`` of each centering equation.

    ``C`` is ``(10, n_readings)`` with entries +1 (a term of U), -1 (of V), 0.
    """
    labels = {name: i for i, name in enumerate(centering_labels(generation))}
    eqs = EQUATIONS[generation]
    mat = np.zeros((len(eqs), len(labels)))
    for row, text in enumerate(eqs.values()):
        left, right = _parse(text)
        for t in left:
            mat[row, labels[t]] += 1.0
        for t in right:
            mat[row, labels[t]] -= 1.0
    mat.setflags(write=False)
    return tuple(eqs), mat


def centering_model(generation: str, offset: Sequence[float] | np.ndarray) -> np.ndarray:
    """Nominal readings in :func:`centering_labels` order for ``offset`` (``(6,)`` or ``(N, 6)``).

    G2: :func:`physics.optics.facing_readings`. G3: both emission slots concatenated.
    """
    if generation == "G3":
        return np.concatenate([facing_readings("G3", offset, emitting_plate=1),
                               facing_readings("G3", offset, emitting_plate=2)], axis=-1)
    return facing_readings(generation, offset)


def centering_jacobian(generation: str, gap: float) -> np.ndarray:
    """Derivatives of the nominal :func:`centering_model` readings at the aligned pose at
    ``gap`` (m): ``(n_readings, 6)``, counts per mm (x, y, z) and per degree (angles).

    What :func:`centering_step` takes ``dU/dp`` from; ``equation_matrix(gen)[1] @ J`` gives
    each equation's ``dU/dp - dV/dp``.
    """
    _, jac = _jacobian(lambda q: centering_model(generation, q), aligned_offset(gap),
                       _FD_STEPS)
    return jac * SCALE


# --------------------------------------------------------------------------- shared helpers

def _model(generation: str, offsets: np.ndarray, emitting_plate: int) -> np.ndarray:
    if generation == "G2":
        return facing_readings("G2", offsets)
    return facing_readings(generation, offsets, emitting_plate=emitting_plate)


def _jacobian(fn, p: np.ndarray, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


_FD_STEPS = np.array([1e-5, 1e-5, 1e-5, 1e-4, 1e-4, 1e-4])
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


def _weights(readings: np.ndarray, noise: NoiseSpec, model_sigma: float) -> np.ndarray:
    """1/sigma per reading: read noise, shot-like noise and a relative model uncertainty."""
    level = np.maximum(readings, 0.0)
    var = noise.read_sigma ** 2 + ((noise.relative_sigma ** 2 + model_sigma ** 2) * level ** 2)
    return 1.0 / np.sqrt(var)


# --------------------------------------------------------------------------- computed offset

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
    if generation == "G2":
        parts = ([f"{x}@{j}" for j in "12" for x in lay.emitter_names]
                 + [f"{i}@{j}" for j in "12" for i in lay.detector_names])
        idx = {n: k for k, n in enumerate(parts)}
        mat = np.zeros((16, len(parts)))
        for n, lab in enumerate(reading_labels("G2")):     # X i j: receiver i of plate j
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
    :func:`physics.optics.reading_labels` (G3: one plate's slot, emitter ``emitting_plate``;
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
    w = _weights(r, noise, model_sigma)[used]
    if gain_prior is None:
        inc = np.zeros((16, 0))
    else:
        inc = part_incidence(generation, emitting_plate)[1]
    n_gain = inc.shape[1]
    inc_u = inc[used]
    scale = np.concatenate([SCALE, np.ones(n_gain)])
    prior_w = 1.0 / gain_prior if gain_prior else 0.0

    def model(offsets: np.ndarray) -> np.ndarray:
        return _model(generation, offsets, emitting_plate)

    def predict(Q: np.ndarray) -> np.ndarray:
        f = model(Q[:, :6])
        return f * np.exp(Q[:, 6:] @ inc.T) if n_gain else f

    def linearize(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        K = len(P)
        pts = np.repeat(P[:, :6], 13, axis=0).reshape(K, 13, 6)
        for k in range(6):
            pts[:, 1 + 2 * k, k] += _FD_STEPS[k]
            pts[:, 2 + 2 * k, k] -= _FD_STEPS[k]
        vals = model(pts.reshape(-1, 6)).reshape(K, 13, -1)[:, :, used]
        gain = np.exp(P[:, 6:] @ inc_u.T) if n_gain else np.ones((K, n_used))
        f = vals[:, 0] * gain
        jac = (vals[:, 1::2] - vals[:, 2::2]) / (2 * _FD_STEPS[None, :, None])  # (K, 6, n)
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
             else _model(generation, offs, emitting_plate))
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
    w = _weights(np.where(sat, level, r), datasheet(generation).ir.optics.noise, model_sigma)
    err = np.where(sat, np.maximum(level - table, 0.0), r - table) * w
    return float(grid[int(np.argmin(np.sum(err ** 2, axis=1)))])


# --------------------------------------------------------------------------- centering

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
               if generation == "G3" else G2_WORKING_GAP)
    if min_gap is None:
        min_gap = G2_MIN_GAP if generation == "G2" else 0.0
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
    docked = centering_model(generation, aligned_offset(0.0))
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


# --------------------------------------------------------------------------- method choice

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
    if generation == "G2":
        return MethodChoice("centering", "G2: computed offset is too model-sensitive", None)
    datasheet(generation)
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
