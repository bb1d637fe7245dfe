"""The light between two plates, from their parts (nominal or a real plate's own).

The coordinator's model-based methods use :func:`facing_readings` on the
nominal plates (the datasheet); the world (:mod:`physics.light`) calls
:func:`intensity_matrix` with each physical plate's parts, drawn by
:func:`physics.optics.sample_plate`, and its ray casts.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from physics.parts.datasheet import datasheet
from physics.parts.geometry import Pose, as_transform
from physics.parts.ir_parts import IntensityModel, PlateLayout
from physics.parts.mating import offset_transform

Occluded = Callable[[np.ndarray, np.ndarray], bool]
"""``occluded(p_from, p_to)``: True when something blocks the world segment between them."""


@dataclass(frozen=True, eq=False)
class PlateOptics:
    """One physical plate: its layout and intensity model with this plate's own part errors.

    Positions/directions are the *actual* ones in the plate frame; gains
    multiply the model's gain (1 nominal).
    """

    layout: PlateLayout
    model: IntensityModel
    emitter_positions: np.ndarray
    emitter_directions: np.ndarray
    emitter_gains: np.ndarray
    detector_positions: np.ndarray
    detector_directions: np.ndarray
    detector_gains: np.ndarray

    @classmethod
    def nominal(cls, generation: str) -> PlateOptics:
        """A perfect plate of the generation (no variation)."""
        g = datasheet(generation).ir.optics
        lay = g.layout
        return cls(lay, g.model, lay.emitter_positions, lay.emitter_directions,
                   np.ones(lay.n_emitters), lay.detector_positions, lay.detector_directions,
                   np.ones(lay.n_detectors))

    @cached_property
    def _floats(self) -> tuple:
        """The part arrays as nested tuples of floats (for :func:`place`)."""
        return tuple(tuple(map(tuple, a.tolist())) for a in (
            self.emitter_positions, self.emitter_directions,
            self.detector_positions, self.detector_directions)) + (
            tuple(self.emitter_gains.tolist()), tuple(self.detector_gains.tolist()))


@lru_cache(maxsize=None)
def nominal_plate(generation: str) -> PlateOptics:
    """Cached :meth:`PlateOptics.nominal` (do not mutate its arrays)."""
    return PlateOptics.nominal(generation)


# --------------------------------------------------------------------------- intensity

def _pair_intensity(model: IntensityModel,
                    e_pos: np.ndarray, e_dir: np.ndarray, e_nrm: np.ndarray, e_gain: np.ndarray,
                    d_pos: np.ndarray, d_dir: np.ndarray, d_nrm: np.ndarray, d_gain: np.ndarray
                    ) -> np.ndarray:
    """Intensity ``(..., n_e, n_d)`` from world parts ``(..., n, 3)`` and normals ``(..., 3)``."""
    v = d_pos[..., None, :, :] - e_pos[..., :, None, :]
    r2 = np.einsum("...k,...k->...", v, v)
    u = v / np.sqrt(np.maximum(r2, 1e-24))[..., None]
    ce_axis = np.einsum("...ek,...edk->...ed", e_dir, u)
    ce_norm = np.einsum("...k,...edk->...ed", e_nrm, u)
    cd_axis = -np.einsum("...dk,...edk->...ed", d_dir, u)
    cd_norm = -np.einsum("...k,...edk->...ed", d_nrm, u)
    resp = model.emitter_response(ce_axis, ce_norm) * model.detector_response(cd_axis, cd_norm)
    gains = e_gain[..., :, None] * d_gain[..., None, :]
    out = model.gain * gains * resp / (r2 + model.near_radius ** 2)
    # Light counts only if the detector is in front of the emitter's plate and vice versa.
    return np.where((ce_norm > 0) & (cd_norm > 0), out, 0.0)


def _to_world(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,nj->...ni", T[..., :3, :3], pts) + T[..., None, :3, 3]


def _dirs_to_world(T: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,nj->...ni", T[..., :3, :3], dirs)


def intensity_matrix(emitting: PlateOptics, emitting_pose: Pose,
                     receiving: PlateOptics, receiving_pose: Pose,
                     occluded: Occluded | None = None) -> np.ndarray:
    """Noise-free intensity (counts, no ambient, not quantised) at each detector of
    ``receiving`` from each emitter of ``emitting`` lit alone: shape ``(n_emitters, n_detectors)``.

    Poses are world transforms of the plate frames (4x4 or (position, rotation));
    batched poses ``(..., 4, 4)`` give ``(..., n_e, n_d)``. Includes both plates'
    part errors. ``occluded(p_from, p_to)`` (world emitter and detector
    positions) is asked only for pairs with light, and zeroes a pair when True.
    Both plates must share one intensity model (one generation).
    """
    if emitting.model != receiving.model:
        raise ValueError("emitting and receiving plates use different intensity models")
    Te, Td = as_transform(emitting_pose), as_transform(receiving_pose)
    e_pos = _to_world(Te, emitting.emitter_positions)
    d_pos = _to_world(Td, receiving.detector_positions)
    out = _pair_intensity(emitting.model,
                          e_pos, _dirs_to_world(Te, emitting.emitter_directions), Te[..., :3, 0],
                          emitting.emitter_gains,
                          d_pos, _dirs_to_world(Td, receiving.detector_directions), Td[..., :3, 0],
                          receiving.detector_gains)
    if occluded is not None:
        for idx in zip(*np.nonzero(out)):
            *batch, e, d = idx
            b = tuple(batch)
            if occluded(e_pos[b + (e,)], d_pos[b + (d,)]):
                out[idx] = 0.0
    return out


# --------------------------------------------------------------------------- one pose, plain floats

Vec = tuple[float, float, float]


def _dot3(a: Sequence[float], b: Sequence[float]) -> float:
    """``a . b`` summed as numpy's einsum sums three contiguous terms, ``(a0 b0 + a2 b2) + a1 b1``:
    so the float path below rounds exactly as :func:`intensity_matrix` does."""
    return (a[0] * b[0] + a[2] * b[2]) + a[1] * b[1]


def _dot3_strided(a: Sequence[float], b: Sequence[float]) -> float:
    """``a . b`` as einsum sums it when ``a`` is strided (a column of a transform): in order."""
    return (a[0] * b[0] + a[1] * b[1]) + a[2] * b[2]


@dataclass(frozen=True)
class PlacedPlate:
    """One plate's parts at one world pose, as plain floats (see :func:`place`)."""

    plate: PlateOptics
    emitters: tuple[Vec, ...]
    emitter_directions: tuple[Vec, ...]
    detectors: tuple[Vec, ...]
    detector_directions: tuple[Vec, ...]
    normal: Vec


def place(plate: PlateOptics, position: Sequence[float], rotation: Sequence[float]) -> PlacedPlate:
    """``plate``'s parts in the world for a pose: ``position`` (3) and a row-major
    rotation (9 floats, like MuJoCo's ``site_xmat``), rounded as :func:`intensity_matrix`."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation
    t0, t1, t2 = position
    e_pos, e_dir, d_pos, d_dir, _, _ = plate._floats

    # _dot3 of each row with each point, written out (a call each cost more than its sum)
    def points(pts: tuple[Vec, ...]) -> tuple[Vec, ...]:
        return tuple(((r00 * p0 + r02 * p2) + r01 * p1 + t0,
                      (r10 * p0 + r12 * p2) + r11 * p1 + t1,
                      (r20 * p0 + r22 * p2) + r21 * p1 + t2) for p0, p1, p2 in pts)

    def dirs(pts: tuple[Vec, ...]) -> tuple[Vec, ...]:
        return tuple(((r00 * p0 + r02 * p2) + r01 * p1,
                      (r10 * p0 + r12 * p2) + r11 * p1,
                      (r20 * p0 + r22 * p2) + r21 * p1) for p0, p1, p2 in pts)

    return PlacedPlate(plate, points(e_pos), dirs(e_dir), points(d_pos), dirs(d_dir),
                       (r00, r10, r20))


def placed_intensity(emitting: PlacedPlate, receiving: PlacedPlate,
                     occluded: Occluded | None = None) -> np.ndarray:
    """:func:`intensity_matrix` for one pose pair, bit for bit, without its per-call numpy.

    Pairs that the models' float test finds dark (a plate behind the other, a
    part facing away or shaded by its recess) are zero without numpy; the part
    curves (numpy, one call for all lit pairs) see only the rest.
    """
    src, dst = emitting.plate, receiving.plate
    if src.model != dst.model:
        raise ValueError("emitting and receiving plates use different intensity models")
    model = src.model
    e_gain, d_gain = src._floats[4], dst._floats[5]
    en0, en1, en2 = emitting.normal
    dn0, dn1, dn2 = receiving.normal
    live: list[tuple[int, int]] = []
    r2s, gains, ce_a, ce_n, cd_a, cd_n = [], [], [], [], [], []
    # The dot products are _dot3 (directions) and _dot3_strided (normals), written out.
    for e, (p, a) in enumerate(zip(emitting.emitters, emitting.emitter_directions)):
        p0, p1, p2 = p
        for d, (q, b) in enumerate(zip(receiving.detectors, receiving.detector_directions)):
            v0, v1, v2 = q[0] - p0, q[1] - p1, q[2] - p2
            r2 = (v0 * v0 + v2 * v2) + v1 * v1
            s = math.sqrt(max(r2, 1e-24))
            u0, u1, u2 = v0 / s, v1 / s, v2 / s
            cen = (en0 * u0 + en1 * u1) + en2 * u2
            cdn = -((dn0 * u0 + dn1 * u1) + dn2 * u2)
            if not (cen > 0 and cdn > 0):
                continue
            cea = (a[0] * u0 + a[2] * u2) + a[1] * u1
            cda = -((b[0] * u0 + b[2] * u2) + b[1] * u1)
            if model.dark(cea, cen) or model.dark(cda, cdn):
                continue
            live.append((e, d))
            r2s.append(r2)
            gains.append(e_gain[e] * d_gain[d])
            ce_a.append(cea)
            ce_n.append(cen)
            cd_a.append(cda)
            cd_n.append(cdn)
    out = np.zeros((len(emitting.emitters), len(receiving.detectors)))
    if not live:
        return out
    resp = model.pair_response(np.array(ce_a), np.array(ce_n), np.array(cd_a), np.array(cd_n))
    vals = model.gain * np.array(gains) * resp / (np.array(r2s) + model.near_radius ** 2)
    for (e, d), val in zip(live, vals.tolist()):
        if val != 0.0 and not (occluded is not None
                               and occluded(np.array(emitting.emitters[e]),
                                            np.array(receiving.detectors[d]))):
            out[e, d] = val
    return out


# --------------------------------------------------------------------------- facing plates (optics offset)

def reading_labels(generation: str) -> tuple[str, ...]:
    """Names of the 16 readings of :func:`facing_readings`, in order.

    G2: the paper's ``X_ij`` (III-B): emitter X (A-D) on the *other* plate,
    receiver i (1, 2) and plate j (1, 2) of that receiver; order
    ``j, i, X`` (index ``8 (j-1) + 4 (i-1) + X``): A11, B11, C11, D11, A21, ...
    G3: ``E<edge>>D<edge>``, plate 1's emitter then plate 2's detector, emitter-major.
    """
    lay = datasheet(generation).ir.optics.layout
    if datasheet(generation).ir.paired_slots:
        return tuple(f"{x}{i}{j}" for j in "12" for i in lay.detector_names
                     for x in lay.emitter_names)
    return tuple(f"{e}>{d}" for e in lay.emitter_names for d in lay.detector_names)


def facing_readings(generation: str, offset: Sequence[float] | np.ndarray,
                    plate1: PlateOptics | None = None, plate2: PlateOptics | None = None,
                    emitting_plate: int = 1) -> np.ndarray:
    """The 16 noise-free readings (counts, float, not quantised) for plate 2 at ``offset``
    from plate 1 (the paper's 6-D offset; see :func:`reading_labels` for the order).

    G2: each plate's four emitters lit in turn, read by the other plate's two
    receivers (2 plates x 2 receivers x 4 emitters). G3: the four emitters of
    ``emitting_plate`` (1 or 2) lit in turn, read by the other plate's four
    detectors. Plates default to the nominal model (no variation), which is
    what model-based estimators use. ``offset`` may be a batch ``(N, 6)``,
    giving ``(N, 16)``; fully vectorised.
    """
    p1 = plate1 or nominal_plate(generation)
    p2 = plate2 or nominal_plate(generation)
    T = offset_transform(offset)
    eye = np.broadcast_to(np.eye(4), T.shape)
    lead = T.shape[:-2]
    if datasheet(generation).ir.paired_slots:
        into_2 = intensity_matrix(p1, eye, p2, T)   # (..., 4 emitters of 1, 2 receivers of 2)
        into_1 = intensity_matrix(p2, T, p1, eye)   # (..., 4 emitters of 2, 2 receivers of 1)
        both = np.stack([into_1, into_2], axis=-3)  # (..., j, X, i)
        return np.swapaxes(both, -1, -2).reshape(lead + (16,))
    if emitting_plate == 1:
        m = intensity_matrix(p1, eye, p2, T)
    elif emitting_plate == 2:
        m = intensity_matrix(p2, T, p1, eye)
    else:
        raise ValueError(f"emitting_plate is 1 or 2, got {emitting_plate}")
    return m.reshape(lead + (16,))
