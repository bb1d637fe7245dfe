"""The nominal IR parts of a docking plate: layout, part curves, detector noise, ADC.

What a datasheet says about the plates' emitters and detectors (paper III-B
for G2, IV-B for G3); :mod:`physics.parts.ir_model` computes the light between
two plates from them, and the world (:mod:`physics.optics`) draws each real
plate's own part errors around them.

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from physics.parts.geometry import quarter_rot_x

ADC_MAX = 1023
"""Full scale of the A/D converter. The paper (III-B) names the MPC555's queued A/D but not
its width; 10 bits is assumed (the MPC555's QADC64 converts to 10 bits)."""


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

    def turned(self, quarter_turns: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(emitter, detector) index maps of this plate seen through a frame turned about its normal.

        A part with physical index ``i`` has index ``perm[i]`` in the frame
        ``T @ Rx(quarter_turns * 90 deg)``; None when the layout is not
        symmetric under that turn (G2 at an odd number of quarter turns).
        """
        back = quarter_rot_x(-90 * quarter_turns)[:3, :3]
        e = _match(self.emitter_positions, self.emitter_positions @ back.T)
        d = _match(self.detector_positions, self.detector_positions @ back.T)
        return None if e is None or d is None else (e, d)


def _match(positions: np.ndarray, turned: np.ndarray) -> np.ndarray | None:
    """perm[i] = j where turned[i] equals positions[j]; None if the layout is not symmetric."""
    perm = []
    for p in turned:
        d = np.linalg.norm(positions - p, axis=1)
        j = int(np.argmin(d))
        if d[j] > 1e-9:
            return None
        perm.append(j)
    return np.array(perm)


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

    def dark(self, cos_axis: float, cos_normal: float) -> bool:
        """True when :meth:`_part` is exactly zero for these cosines (a float test, no numpy):
        behind the plate, facing away, or fully shaded by the recess."""
        if not (cos_normal > 0 and cos_axis > 0):
            return True
        c = min(max(cos_normal, 1e-12), 1.0)
        tan_n = math.sqrt(max(1.0 - c * c, 0.0)) / c
        return math.tan(self.recess_cut) - tan_n <= 0.0   # the smoothstep's argument <= 0

    def emitter_response(self, cos_axis: np.ndarray, cos_normal: np.ndarray) -> np.ndarray:
        """Lobe about the emitter's axis times the recess vignetting (see class doc)."""
        return self._part(cos_axis, cos_normal)

    def pair_response(self, e_axis: np.ndarray, e_normal: np.ndarray,
                      d_axis: np.ndarray, d_normal: np.ndarray) -> np.ndarray:
        """``emitter_response(e_axis, e_normal) * detector_response(d_axis, d_normal)`` of 1-D
        arrays, in one pass of the (same) part curve over both."""
        both = self._part(np.concatenate((e_axis, d_axis)), np.concatenate((e_normal, d_normal)))
        n = len(e_axis)
        return both[:n] * both[n:]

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

    def dark(self, cos_axis: float, cos_normal: float) -> bool:
        """True when a part's response is exactly zero for these cosines (a float test):
        behind the plate, or (for a positive order) facing away."""
        return not cos_normal > 0 or (cos_axis <= 0 and min(self.emitter_order,
                                                            self.detector_order) > 0)

    def emitter_response(self, cos_axis: np.ndarray, cos_normal: np.ndarray) -> np.ndarray:
        """``cos(theta)^emitter_order`` about the emitter's axis, zero behind the plate."""
        c = np.clip(cos_axis, 0.0, 1.0)
        return np.where(cos_normal > 0, c ** self.emitter_order, 0.0)

    def detector_response(self, cos_axis: np.ndarray, cos_normal: np.ndarray) -> np.ndarray:
        """``cos(theta)^detector_order`` about the detector's axis, zero behind the plate."""
        c = np.clip(cos_axis, 0.0, 1.0)
        return np.where(cos_normal > 0, c ** self.detector_order, 0.0)

    def pair_response(self, e_axis: np.ndarray, e_normal: np.ndarray,
                      d_axis: np.ndarray, d_normal: np.ndarray) -> np.ndarray:
        """``emitter_response(e_axis, e_normal) * detector_response(d_axis, d_normal)``."""
        return self.emitter_response(e_axis, e_normal) * self.detector_response(d_axis, d_normal)


IntensityModel = LensedRecessedModel | LambertianModel
"""Either part model: ``emitter_response`` / ``detector_response`` (cosines to the part's
axis and to its plate's normal -> relative response), ``gain`` (counts m^2), ``near_radius`` (m)."""


# --------------------------------------------------------------------------- noise

@dataclass(frozen=True)
class NoiseSpec:
    """Detector noise per A/D sample, in counts: ``N(0, read_sigma^2 + (relative_sigma*s)^2)``."""

    read_sigma: float = 1.5
    """counts. Assumed: phototransistor dark/amplifier noise, ~1.5 LSB."""
    relative_sigma: float = 0.01
    """Assumed: shot-like noise proportional to the light level, 1 %."""


@dataclass(frozen=True)
class IrOptics:
    """The nominal optics of one generation's plate: layout, part curves, detector noise."""

    layout: PlateLayout
    model: IntensityModel
    noise: NoiseSpec


# --------------------------------------------------------------------------- ADC

def adc(level: np.ndarray | float) -> np.ndarray:
    """10-bit A/D conversion: round to integer counts, saturating at 0 and :data:`ADC_MAX`."""
    # np.clip's own result, without its Python wrapper (a tenth of the light field's time)
    return np.minimum(np.maximum(np.rint(np.asarray(level, dtype=float)), 0.0),
                      float(ADC_MAX)).astype(np.int64)
