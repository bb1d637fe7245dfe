"""The centering equations: pairs of reading sums that stay balanced (paper III-B, IV-B)."""


from __future__ import annotations

from functools import lru_cache

import numpy as np

from physics.parts.datasheet import datasheet
from physics.parts.ir_model import reading_labels

G2_EQUATIONS: dict[str, str] = {
    # Paper III-B, verbatim: "hold true as Y changes" etc. X_ij = emitter X of one plate
    # read by receiver i of plate j (physics.parts.ir_model.reading_labels("G2")).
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

    G2 (paired slots): the 16 ``X_ij`` of :func:`physics.parts.ir_model.reading_labels`. G3:
    32 readings, plate 1's emission slot then plate 2's, ``aE<k>>bD<m>`` (each slot in the
    order of :func:`physics.parts.ir_model.reading_labels`).
    """
    if datasheet(generation).ir.paired_slots:
        return reading_labels(generation)
    return tuple(f"{a}{lab.split('>')[0]}>{3 - a}{lab.split('>')[1]}"
                 for a in (1, 2) for lab in reading_labels(generation))


def _parse(equation: str) -> tuple[list[str], list[str]]:
    """Terms of ``"a + b = c + d"``; terms are separated by " + " (G3 names contain "+")."""
    left, right = equation.split("=")
    return ([t.strip() for t in left.split(" + ")], [t.strip() for t in right.split(" + ")])


@lru_cache(maxsize=None)
def equation_matrix(generation: str) -> tuple[tuple[str, ...], np.ndarray]:
    """``(names, C)``: ``C @ readings`` is ``U - V`` of each centering equation.

    ``C`` is ``(10, n_readings)`` with entries +1 (a term of U), -1 (of V), 0.
    """
    if generation not in EQUATIONS:
        datasheet(generation)   # raises the standard "unknown generation" error
        raise ValueError(f"no centering equations for {generation!r}")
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
