"""Medium-range docking: the computed offset and centering methods (paper III-B, IV-B).

Pure numpy, no bus. The coordinator calls these with the ambient-subtracted
readings it received and turns the answer into a small inverse-kinematics
move (``T_g = T . T_o``, paper III-B). The only model used is the *nominal*
IR model of :mod:`physics.parts` (layout and part curves: the datasheet a
real coordinator would also have). Nothing here sees a plate's mounting
errors, the ambient light or any other simulation state; callers pass the
readings and, where needed, their own running estimate of the gap.

Offsets are the paper's 6-D offset ``<x, y, z, alpha, beta, gamma>`` of
plate 2 in plate 1's frame with the convention of :mod:`physics.parts.mating`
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

One file per part: :mod:`~coordinator.medium_range.model` (the nominal readings,
saturation, the gap), :mod:`~coordinator.medium_range.equations`,
:mod:`~coordinator.medium_range.computed_offset`,
:mod:`~coordinator.medium_range.centering`, :mod:`~coordinator.medium_range.choice`.
The public names are here.
"""

from coordinator.medium_range.centering import CenteringStep, centering_step
from coordinator.medium_range.choice import MethodChoice, choose_method
from coordinator.medium_range.computed_offset import (OffsetEstimate, estimate_offset,
                                                      part_incidence)
from coordinator.medium_range.equations import (ANGLE_SENSING, EQUATIONS, G2_EQUATIONS,
                                                G3_EQUATIONS, centering_labels, equation_matrix)
from coordinator.medium_range.model import (CENTERING_PARAMS, DEG, G2_MIN_GAP, G2_WORKING_GAP,
                                            G3_BAND, MM, PARAMS, SCALE, centering_jacobian,
                                            centering_model, fit_gap, min_centering_gap,
                                            saturated)

__all__ = ["ANGLE_SENSING", "CENTERING_PARAMS", "CenteringStep", "DEG", "EQUATIONS",
           "G2_EQUATIONS", "G2_MIN_GAP", "G2_WORKING_GAP", "G3_BAND", "G3_EQUATIONS", "MM",
           "MethodChoice", "OffsetEstimate", "PARAMS", "SCALE", "centering_jacobian",
           "centering_labels", "centering_model", "centering_step", "choose_method",
           "equation_matrix", "estimate_offset", "fit_gap", "min_centering_gap",
           "part_incidence", "saturated"]
