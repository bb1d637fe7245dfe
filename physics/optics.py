"""The world's IR: each physical plate's own part errors, ambient light, ambient subtraction.

The nominal parts and the light between two plates are the datasheet's
(:mod:`physics.parts.ir_parts`, :mod:`physics.parts.ir_model`); here the
simulated world draws every real plate around them (:func:`sample_plate`),
lights the room (:class:`AmbientLight`) and reads detectors the way the
firmware does (:func:`ambient_subtracted`). Pure numpy: no bus, no process,
no MuJoCo; the physics server plugs in its ray casts (``physics/light.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from physics.parts.datasheet import datasheet
from physics.parts.ir_model import PlateOptics
from physics.parts.ir_parts import NoiseSpec, adc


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


def _seated(nominal: np.ndarray, drawn: np.ndarray) -> np.ndarray:
    """``drawn`` with each part seated below the surface (x < 0) kept from standing proud of it.

    A part in a bore can sit deeper or shallower, not above the plate: a G3 part
    drawn 0.1 mm proud lay level with its bolted neighbour's detector and lit
    nothing. G2's parts sit on the surface's datum (x = 0) with their recess
    shading given by angle, so their axial draw stands.
    """
    out = drawn.copy()
    below = nominal[:, 0] < 0.0
    out[below, 0] = np.minimum(drawn[below, 0], 0.0)
    return out


def sample_plate(generation: str, rng: np.random.Generator,
                 spec: VariationSpec | None = None) -> PlateOptics:
    """Draw one physical plate's mounting errors and gains from ``rng`` (caller seeds it).

    ``spec`` defaults to :class:`VariationSpec`'s figures. Draw order is
    fixed (emitters then detectors: offsets, tilts, gains), so a seed always
    gives the same plate.
    """
    g = datasheet(generation).ir.optics
    spec = spec or VariationSpec()
    lay = g.layout
    parts = []
    for pos, dirs in ((lay.emitter_positions, lay.emitter_directions),
                      (lay.detector_positions, lay.detector_directions)):
        n = len(pos)
        offs = rng.normal(0.0, spec.position_sigma, (n, 3))
        tilted = _tilted(dirs, spec.tilt_sigma, rng)
        gains = np.exp(rng.normal(0.0, spec.gain_sigma, n))
        parts.append((_seated(pos, pos + offs), tilted, gains))
    (ep, ed, eg), (dp, dd, dg) = parts
    return PlateOptics(lay, g.model, ep, ed, eg, dp, dd, dg)


# --------------------------------------------------------------------------- ambient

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
        self._arrays: tuple[np.ndarray, np.ndarray] | None = None   # the two lists, as arrays

    def _extend(self, until: float) -> None:
        while self._horizon <= until:
            t = self._horizon + self._rng.exponential(1.0 / self.step_rate)
            jump = self._rng.normal(0.0, self.step_sigma)
            prev = self._offsets[-1] if self._offsets else 0.0
            lo, hi = -self.base, self.max_level - self.base
            self._times.append(t)
            self._offsets.append(float(np.clip(prev + jump, lo, hi)))
            self._horizon = t
            self._arrays = None

    def step_times(self, until: float) -> np.ndarray:
        """Times (s) of the ambient steps in ``[0, until]``."""
        self._extend(until)
        times = np.asarray(self._times)
        return times[times <= until]

    def drift(self, t: np.ndarray | float) -> np.ndarray:
        """The smooth part of the ambient level at time(s) ``t`` (counts, zero mean)."""
        t = np.asarray(t, dtype=float)
        arg = 2 * math.pi * t[..., None] / self.drift_periods + self._phases
        return (self._amps * np.sin(arg)).sum(axis=-1)   # the method: np.sum's reduction, unwrapped

    def level(self, t: np.ndarray | float) -> np.ndarray | float:
        """Ambient level (counts, >= 0) at simulated time(s) ``t`` (s)."""
        t_arr = np.asarray(t, dtype=float)
        self._extend(float(t_arr.max()) if t_arr.size else 0.0)
        if self._arrays is None:
            self._arrays = (np.asarray(self._times), np.concatenate([[0.0], self._offsets]))
        times, offsets = self._arrays
        offs = offsets[times.searchsorted(t_arr, side="right")]
        out = np.maximum(self.base + self.drift(t_arr) + offs, 0.0)
        return float(out) if np.ndim(t) == 0 else out
