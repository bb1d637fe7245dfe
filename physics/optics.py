"""IR optics of the docking plates: layouts, intensity models, part variation, ambient, ADC.

Pure numpy: no bus, no process, no MuJoCo. The physics server turns plate
poses into detector readings with :func:`intensity_matrix` (plugging its ray
casts in through ``occluded``) and :func:`ambient_subtracted`; the
coordinator's model-based methods use :func:`facing_readings` on the nominal
model.

Conventions
-----------
* Units are SI (metres, radians). Intensities are in detector ADC counts
  (10-bit, :data:`ADC_MAX` = 1023), before quantisation unless a function
  says otherwise.
* Plate frame: origin at the plate's centre on its outer surface, x the
  outward normal (as the plate sites of ``physics/model.py``), y and z in the
  plate. Every emitter and detector nominally points along +x.
* Geometry of one emitter-detector pair follows the paper (III-B): with the
  emitter at ``o`` on a plate of normal ``n_o`` and the detector at ``q`` on a
  plate of normal ``n_q``, the distance is ``|q - o|``, the emitter angle
  ``arccos(n_o . (q - o) / |q - o|)`` and the detector angle
  ``arccos(n_q . (o - q) / |q - o|)``. Here ``n`` is the part's own pointing
  direction for its lens/lobe and the plate normal for the frame's recess;
  they differ only by mounting tilt.
* 6-D offset ``<x, y, z, alpha, beta, gamma>`` of plate 2's frame in plate
  1's frame (paper III-B; aligned facing is ``<x, 0, 0, pi, 0, 0>``):
  ``T = Trans(x, y, z) Ry(alpha) Rx(beta) Rz(gamma)``. The paper names the
  angles but not their axes; alpha must turn about an in-plate axis for
  ``alpha = pi`` to face the plates, and this assignment (alpha about y, then
  beta about the new x -- plate 2's normal, roll -- then gamma about the new
  z) is the one under which each of the paper's five pairs of centering
  equations is invariant in its own dimension (``tests/test_optics.py``
  checks it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from physics.parts.geometry import Pose, as_transform
from physics.parts.mating import aligned_offset, offset_transform  # noqa: F401  (moved; next commit)

ADC_MAX = 1023
"""Full scale of the A/D converter. The paper (III-B) names the MPC555's queued A/D but not
its width; 10 bits is assumed (the MPC555's QADC64 converts to 10 bits)."""

Occluded = Callable[[np.ndarray, np.ndarray], bool]
"""``occluded(p_from, p_to)``: True when something blocks the world segment between them."""

GENERATION_NAMES = ("G2", "G3")


# --------------------------------------------------------------------------- layouts

@dataclass(frozen=True, eq=False)
class PlateLayout:
    """Nominal emitter and detector placement on one plate, in the plate frame (metres).

    Arrays are ``(n, 3)``; directions are unit vectors (nominally +x).
    """

    generation: str
    plate_size: float
    emitter_names: tuple[str, ...]
    emitter_positions: np.ndarray
    emitter_directions: np.ndarray
    detector_names: tuple[str, ...]
    detector_positions: np.ndarray
    detector_directions: np.ndarray
    source: str

    @property
    def n_emitters(self) -> int:
        """Number of emitters on the plate."""
        return len(self.emitter_names)

    @property
    def n_detectors(self) -> int:
        """Number of detectors (receivers) on the plate."""
        return len(self.detector_names)


def _plus_x(n: int) -> np.ndarray:
    d = np.zeros((n, 3))
    d[:, 0] = 1.0
    return d


# G2 (paper III-B, Fig. 4): emitters at the four corners of the ~50 mm plate,
# two receivers on the centre line. The paper gives the form of the
# coordinates, not w, h, d: assumed 13, 17 and 12 mm, which keeps 3 mm parts
# with their recesses 8-12 mm inside the plate edges, clear of the central
# latch; the nearest emitter is then 13.9 mm from a receiver across the plate.
G2_EMITTER_W = 0.013   # m, assumed
G2_EMITTER_H = 0.017   # m, assumed
G2_RECEIVER_D = 0.012  # m, assumed
G2_BLIND_GAP = 0.020
"""m. Paper III-D: "at a distance of about 20mm the sensors became useless" (aligned)."""

# G3 (paper IV-B, Fig. 10): four emitter-detector pairs at the centres of the
# four edges of the 45 mm plate, side by side along the edge. Assumed: the
# pair's centre 3.5 mm in from the edge (19 mm from the plate centre) and the
# two parts 7 mm apart (3.5 mm either side of the edge centre).
G3_PAIR_RADIUS = 0.019      # m, assumed
G3_PAIR_HALF_SPACING = 0.0035  # m, assumed
G3_PART_DEPTH = 0.0005
"""m. Assumed: parts seated 0.5 mm below the plate surface, so two docked plates (gap 0)
still see each other (paper IV: visible "even after docking")."""


def g2_layout(w: float = G2_EMITTER_W, h: float = G2_EMITTER_H,
              d: float = G2_RECEIVER_D, plate_size: float = 0.050) -> PlateLayout:
    """G2 plate (paper III-B): emitters A, B, C, D at (0, -w, h), (0, w, h), (0, -w, -h),
    (0, w, -h); receivers 1, 2 at (0, 0, d), (0, 0, -d). Plate 50 mm (paper III)."""
    emitters = np.array([[0, -w, h], [0, w, h], [0, -w, -h], [0, w, -h]], dtype=float)
    detectors = np.array([[0, 0, d], [0, 0, -d]], dtype=float)
    return PlateLayout("G2", plate_size, ("A", "B", "C", "D"), emitters, _plus_x(4),
                       ("1", "2"), detectors, _plus_x(2),
                       "paper III-B (form of the coordinates); w, h, d assumed")


def g3_layout(radius: float = G3_PAIR_RADIUS, half_spacing: float = G3_PAIR_HALF_SPACING,
              depth: float = G3_PART_DEPTH, plate_size: float = 0.045) -> PlateLayout:
    """G3 plate (paper IV-B, Fig. 10): an emitter-detector pair at the centre of each edge.

    Edge ``k`` (k = 0..3) is centred at ``radius * (0, cos(k pi/2), sin(k pi/2))``,
    i.e. the +y, +z, -y, -z edges. Along the edge's counter-clockwise tangent
    ``t_k`` (about +x) the emitter sits at ``-half_spacing t_k`` and the
    detector at ``+half_spacing t_k``, both ``depth`` below the surface (x = -depth).
    Plate 45 mm (paper IV: "slightly smaller" than G2's). The layout is 90-degree symmetric, and
    when two plates face each other every emitter is directly opposite a
    detector of the other plate, in all four mating orientations.
    """
    k = np.arange(4) * (math.pi / 2)
    centre = np.stack([np.full(4, -depth), radius * np.cos(k), radius * np.sin(k)], axis=1)
    tangent = np.stack([np.zeros(4), -np.sin(k), np.cos(k)], axis=1)
    centre = np.round(centre, 12)
    tangent = np.round(tangent, 12)
    names = ("+y", "+z", "-y", "-z")
    return PlateLayout("G3", plate_size, tuple(f"E{n}" for n in names),
                       centre - half_spacing * tangent, _plus_x(4),
                       tuple(f"D{n}" for n in names), centre + half_spacing * tangent, _plus_x(4),
                       "paper IV-B, Fig. 10 (pairs at the edge centres); spacing assumed")


# --------------------------------------------------------------------------- intensity models

def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


@dataclass(frozen=True)
class LensedRecessedModel:
    """G2 parts: narrow lensed emitters and phototransistors, recessed in the frame.

    Per part: a Gaussian lobe about the part's own axis, times the recess's
    vignetting, a function of the angle to the *plate normal* (the bore is in
    the frame, so the part's tilt does not move it): fully open below
    ``recess_open``, exactly zero beyond ``recess_cut``, a smoothstep in
    ``tan(theta)`` between. Pair intensity
    ``gain * R_e * R_d / (r^2 + near_radius^2)``: inverse-square far away, and
    zero when the plates are closer than ``nearest lateral spacing /
    tan(recess_cut)`` (about 20 mm for the default layout) even when aligned.
    """

    gain: float = 3.0
    """counts m^2. Assumed: the strongest reading of two aligned plates peaks at about 800
    counts near 36 mm (paper III-D: usable over a small range, saturation or nothing beyond)."""
    lobe_sigma: float = math.radians(22.0)
    """rad. Assumed (paper III-D: "narrow focus lenses"): half-power half-angle 26 deg."""
    recess_open: float = math.radians(24.0)
    """rad. Assumed: the bore starts to shade the part beyond 24 deg off the plate normal."""
    recess_cut: float = math.atan(math.hypot(G2_EMITTER_W, G2_EMITTER_H - G2_RECEIVER_D)
                                  / G2_BLIND_GAP)
    """rad (34.9 deg). From paper III-D ("measured intensity diminished to zero, even when
    perfectly aligned ... at a distance of about 20mm"): the nearest emitter-receiver pair
    of aligned plates is cut off at a 20 mm gap."""
    near_radius: float = 0.001
    """m. Assumed: finite size of the parts (keeps the inverse square finite)."""

    def _part(self, cos_axis: np.ndarray, cos_normal: np.ndarray) -> np.ndarray:
        theta = np.arccos(np.clip(cos_axis, -1.0, 1.0))
        lobe = np.exp(-0.5 * (theta / self.lobe_sigma) ** 2)
        c = np.clip(cos_normal, 1e-12, 1.0)
        tan_n = np.sqrt(np.maximum(1.0 - c * c, 0.0)) / c
        t_open, t_cut = math.tan(self.recess_open), math.tan(self.recess_cut)
        vignette = _smoothstep((t_cut - tan_n) / (t_cut - t_open))
        return np.where((cos_normal > 0) & (cos_axis > 0), lobe * vignette, 0.0)

    def emitter_response(self, cos_axis: np.ndarray, cos_normal: np.ndarray) -> np.ndarray:
        """Lobe about the emitter's axis times the recess vignetting (see class doc)."""
        return self._part(cos_axis, cos_normal)

    def detector_response(self, cos_axis: np.ndarray, cos_normal: np.ndarray) -> np.ndarray:
        """Lobe about the receiver's axis times the recess vignetting (see class doc)."""
        return self._part(cos_axis, cos_normal)


@dataclass(frozen=True)
class LambertianModel:
    """G3 parts: unlensed, near-Lambertian emitters and detectors (paper IV-B).

    ``R_e = cos(theta_e)^emitter_order``, ``R_d = cos(theta_d)^detector_order``
    (angles to the parts' own axes), pair intensity
    ``gain * R_e * R_d / (r^2 + near_radius^2)``: distance dominates.
    """

    gain: float = 0.1445
    """counts m^2. Assumed, tuned to paper IV-B / Fig. 11 ("10mm to be around where the IR
    receivers are near saturation"; "well conditioned in the 10-50mm range"): the opposite
    pairs of two aligned plates reach 1023 at a 10.5 mm gap, about 545 at 15 mm, 55 at 50 mm."""
    emitter_order: float = 1.0
    """Assumed: Lambertian ("a more Lambertian emission property", paper IV-B)."""
    detector_order: float = 1.0
    """Assumed: an unlensed photodiode's cosine response."""
    near_radius: float = 0.003
    """m. Assumed: the parts' size and shallow seating; keeps the reading finite after
    docking (paper IV: the IR parts see each other "even after docking")."""

    def emitter_response(self, cos_axis: np.ndarray, cos_normal: np.ndarray) -> np.ndarray:
        """``cos(theta)^emitter_order`` about the emitter's axis, zero behind the plate."""
        c = np.clip(cos_axis, 0.0, 1.0)
        return np.where(cos_normal > 0, c ** self.emitter_order, 0.0)

    def detector_response(self, cos_axis: np.ndarray, cos_normal: np.ndarray) -> np.ndarray:
        """``cos(theta)^detector_order`` about the detector's axis, zero behind the plate."""
        c = np.clip(cos_axis, 0.0, 1.0)
        return np.where(cos_normal > 0, c ** self.detector_order, 0.0)


IntensityModel = LensedRecessedModel | LambertianModel
"""Either part model: ``emitter_response`` / ``detector_response`` (cosines to the part's
axis and to its plate's normal -> relative response), ``gain`` (counts m^2), ``near_radius`` (m)."""


# --------------------------------------------------------------------------- noise, ADC, variation

@dataclass(frozen=True)
class NoiseSpec:
    """Detector noise per A/D sample, in counts: ``N(0, read_sigma^2 + (relative_sigma*s)^2)``."""

    read_sigma: float = 1.5
    """counts. Assumed: phototransistor dark/amplifier noise, ~1.5 LSB."""
    relative_sigma: float = 0.01
    """Assumed: shot-like noise proportional to the light level, 1 %."""


@dataclass(frozen=True)
class VariationSpec:
    """Part-to-part and mounting variation of one physical plate's emitters and detectors.

    Paper III-D: the computed offset failed from "irregularities in the mounting
    of the sensors as well as part-to-part variations"; IV-B: "the position of
    the diodes is much easier to control than the angle they are mounted to".
    The same figures are used for both generations: the optics, not the
    assembly, make G2's estimate fail and G3's work.
    """

    position_sigma: float = 0.0002
    """m per axis. Assumed: placement of through-hole parts, 0.2 mm."""
    tilt_sigma: float = math.radians(4.0)
    """rad per axis (two axes across the pointing direction). Assumed: hand-mounted parts
    plus lens squint, 4 deg."""
    gain_sigma: float = 0.15
    """Log-normal sigma of each part's gain. Assumed: LED radiant intensity and
    phototransistor sensitivity bins, ~15 %."""


@dataclass(frozen=True)
class GenerationOptics:
    """Everything optical about one generation: layout, model and default variation/noise."""

    name: str
    layout: PlateLayout
    model: IntensityModel
    variation: VariationSpec
    noise: NoiseSpec


OPTICS: dict[str, GenerationOptics] = {
    "G2": GenerationOptics("G2", g2_layout(), LensedRecessedModel(), VariationSpec(), NoiseSpec()),
    "G3": GenerationOptics("G3", g3_layout(), LambertianModel(), VariationSpec(), NoiseSpec()),
}
"""Default optics per generation name (``"G2"``, ``"G3"``)."""


def optics_for(generation: str) -> GenerationOptics:
    """The :data:`OPTICS` entry of a generation name; ValueError naming the choices otherwise."""
    try:
        return OPTICS[generation]
    except KeyError:
        raise ValueError(f"unknown generation {generation!r}; use one of: "
                         f"{', '.join(OPTICS)}") from None


def _tilted(directions: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Tilt each unit direction by independent N(0, sigma) angles about two perpendicular axes."""
    out = np.empty_like(directions)
    for i, d in enumerate(directions):
        helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        u = np.cross(d, helper)
        u /= np.linalg.norm(u)
        v = np.cross(d, u)
        a, b = rng.normal(0.0, sigma, 2)
        t = math.hypot(a, b)
        if t == 0.0:
            out[i] = d
            continue
        axis_dir = (a * u + b * v) / t
        out[i] = math.cos(t) * d + math.sin(t) * axis_dir
    return out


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
        g = optics_for(generation)
        lay = g.layout
        return cls(lay, g.model, lay.emitter_positions, lay.emitter_directions,
                   np.ones(lay.n_emitters), lay.detector_positions, lay.detector_directions,
                   np.ones(lay.n_detectors))

    @classmethod
    def sample(cls, generation: str, rng: np.random.Generator,
               spec: VariationSpec | None = None) -> PlateOptics:
        """Draw one physical plate's mounting errors and gains from ``rng`` (caller seeds it).

        ``spec`` defaults to the generation's :class:`VariationSpec`. Draw order is
        fixed (emitters then detectors: offsets, tilts, gains), so a seed always
        gives the same plate.
        """
        g = optics_for(generation)
        spec = spec or g.variation
        lay = g.layout
        parts = []
        for pos, dirs in ((lay.emitter_positions, lay.emitter_directions),
                          (lay.detector_positions, lay.detector_directions)):
            n = len(pos)
            offs = rng.normal(0.0, spec.position_sigma, (n, 3))
            tilted = _tilted(dirs, spec.tilt_sigma, rng)
            gains = np.exp(rng.normal(0.0, spec.gain_sigma, n))
            parts.append((pos + offs, tilted, gains))
        (ep, ed, eg), (dp, dd, dg) = parts
        return cls(lay, g.model, ep, ed, eg, dp, dd, dg)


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


# --------------------------------------------------------------------------- facing plates (6-D offset)

def reading_labels(generation: str) -> tuple[str, ...]:
    """Names of the 16 readings of :func:`facing_readings`, in order.

    G2: the paper's ``X_ij`` (III-B): emitter X (A-D) on the *other* plate,
    receiver i (1, 2) and plate j (1, 2) of that receiver; order
    ``j, i, X`` (index ``8 (j-1) + 4 (i-1) + X``): A11, B11, C11, D11, A21, ...
    G3: ``E<edge>>D<edge>``, plate 1's emitter then plate 2's detector, emitter-major.
    """
    lay = optics_for(generation).layout
    if generation == "G2":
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
    if generation == "G2":
        into_2 = intensity_matrix(p1, eye, p2, T)   # (..., 4 emitters of 1, 2 receivers of 2)
        into_1 = intensity_matrix(p2, T, p1, eye)   # (..., 4 emitters of 2, 2 receivers of 1)
        both = np.stack([into_1, into_2], axis=-3)  # (..., j, X, i)
        return np.swapaxes(both, -1, -2).reshape(lead + (16,))
    if generation == "G3":
        if emitting_plate == 1:
            m = intensity_matrix(p1, eye, p2, T)
        elif emitting_plate == 2:
            m = intensity_matrix(p2, T, p1, eye)
        else:
            raise ValueError(f"emitting_plate is 1 or 2, got {emitting_plate}")
        return m.reshape(lead + (16,))
    raise ValueError(f"unknown generation {generation!r}; use one of: {', '.join(OPTICS)}")


# --------------------------------------------------------------------------- ADC and ambient

def adc(level: np.ndarray | float) -> np.ndarray:
    """10-bit A/D conversion: round to integer counts, saturating at 0 and :data:`ADC_MAX`."""
    return np.clip(np.rint(np.asarray(level, dtype=float)), 0, ADC_MAX).astype(np.int64)


def ambient_subtracted(signal: np.ndarray, ambient_lit: np.ndarray | float,
                       ambient_dark: np.ndarray | float, rng: np.random.Generator,
                       noise: NoiseSpec | None = None) -> np.ndarray:
    """What the firmware reports (paper III-B): ``adc(lit) - adc(dark)``, signed integers.

    ``lit = signal + ambient_lit + noise`` is the sample with the emitter on;
    ``dark = ambient_dark + noise`` the ambient sample taken earlier (pass the
    ambient at that earlier time: a step in between shows up as an error).
    Saturation of the lit sample clips the reading, as on the real A/D.
    """
    noise = noise or NoiseSpec()
    signal = np.asarray(signal, dtype=float)
    lit_mean = signal + ambient_lit
    dark_mean = np.broadcast_to(np.asarray(ambient_dark, dtype=float), signal.shape)

    def sample(mean: np.ndarray) -> np.ndarray:
        sd = np.sqrt(noise.read_sigma ** 2 + (noise.relative_sigma * np.maximum(mean, 0.0)) ** 2)
        return adc(mean + rng.normal(0.0, 1.0, mean.shape) * sd)

    lit = sample(lit_mean)
    dark = sample(dark_mean)
    return lit - dark


class AmbientLight:
    """Ambient IR at a detector (counts) over simulated time: slow drift plus sudden steps.

    ``level(t) = base + drift(t) + steps(t)``, never below 0. Drift: a sum of
    ``len(drift_periods)`` sinusoids with random phases, total amplitude
    ``drift_amplitude``. Steps: a Poisson process of rate ``step_rate`` whose
    jumps are ``N(0, step_sigma)`` (a lamp switched, a person's shadow), the
    running level kept within ``[0, max_level]``. All randomness comes from
    ``seed``; the steps are drawn in time order as later times are asked for,
    so the result does not depend on the order of queries.
    """

    def __init__(self, seed: int | np.random.Generator = 0, base: float = 60.0,
                 drift_amplitude: float = 15.0, drift_periods: Sequence[float] = (37.0, 113.0, 311.0),
                 step_rate: float = 1 / 40.0, step_sigma: float = 60.0,
                 max_level: float = 500.0) -> None:
        """Defaults, all assumed (the paper only says light "conditions" change rapidly,
        IV-B): indoor level 60 counts, drift 15 counts over tens of seconds to minutes,
        a step every 40 s on average of about 60 counts."""
        self._rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.base = float(base)
        self.drift_amplitude = float(drift_amplitude)
        self.drift_periods = np.asarray(drift_periods, dtype=float)
        self.step_rate = float(step_rate)
        self.step_sigma = float(step_sigma)
        self.max_level = float(max_level)
        n = len(self.drift_periods)
        self._phases = self._rng.uniform(0, 2 * math.pi, n)
        w = self._rng.uniform(0.5, 1.0, n)
        self._amps = self.drift_amplitude * w / w.sum()
        self._times: list[float] = []
        self._offsets: list[float] = []   # cumulative step offset after each step time
        self._horizon = 0.0

    def _extend(self, until: float) -> None:
        while self._horizon <= until:
            t = self._horizon + self._rng.exponential(1.0 / self.step_rate)
            jump = self._rng.normal(0.0, self.step_sigma)
            prev = self._offsets[-1] if self._offsets else 0.0
            lo, hi = -self.base, self.max_level - self.base
            self._times.append(t)
            self._offsets.append(float(np.clip(prev + jump, lo, hi)))
            self._horizon = t

    def step_times(self, until: float) -> np.ndarray:
        """Times (s) of the ambient steps in ``[0, until]``."""
        self._extend(until)
        times = np.asarray(self._times)
        return times[times <= until]

    def drift(self, t: np.ndarray | float) -> np.ndarray:
        """The smooth part of the ambient level at time(s) ``t`` (counts, zero mean)."""
        t = np.asarray(t, dtype=float)
        arg = 2 * math.pi * t[..., None] / self.drift_periods + self._phases
        return np.sum(self._amps * np.sin(arg), axis=-1)

    def level(self, t: np.ndarray | float) -> np.ndarray | float:
        """Ambient level (counts, >= 0) at simulated time(s) ``t`` (s)."""
        t_arr = np.asarray(t, dtype=float)
        self._extend(float(np.max(t_arr)) if t_arr.size else 0.0)
        idx = np.searchsorted(np.asarray(self._times), t_arr, side="right")
        offs = np.concatenate([[0.0], self._offsets])[idx]
        out = np.maximum(self.base + self.drift(t_arr) + offs, 0.0)
        return float(out) if np.ndim(t) == 0 else out
