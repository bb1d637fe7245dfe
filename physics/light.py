"""The IR light between plates: what each requested detector sample reads.

Modules tell the physics server, each tick, which emitters they will light
when and when they will sample which detector, both on their own clocks.
The light field converts those times to sim time with each module's true
clock (:mod:`physics.variation`), adds up every emitter lit at a sample's
instant, whoever lit it (so overlapping slots corrupt readings, as on the
robot), adds ambient light and detector noise and quantises to the 10-bit
ADC. Intensities come from :mod:`physics.optics` with each physical plate's
own part errors; MuJoCo ray casts decide occlusion by other geometry.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections.abc import Iterable
from dataclasses import replace

import mujoco
import numpy as np

from physics.model import ModelIndex
from physics.optics import AmbientLight, VariationSpec, sample_plate
from physics.parts.datasheet import datasheet
from physics.parts.geometry import within
from physics.parts.ir_model import PlacedPlate, place, placed_intensity
from physics.parts.ir_parts import adc
from physics.scenario import Scenario
from physics.variation import ModuleHardware

RANGE_M = 0.25          # plates farther apart than this see nothing of each other
_PLATE, _AMBIENT, _NOISE = 0x0917, 0xA4B1, 0x0150


# A pulse in sim time: (on_s, off_s, module, face, emitter); a tuple, made by the thousand.
_Pulse = tuple[float, float, int, int, int]


class LightField:
    def __init__(self, scenario: Scenario, model: mujoco.MjModel, data: mujoco.MjData,
                 index: ModelIndex, hardware: dict[int, ModuleHardware]) -> None:
        self.model, self.data, self.index, self.hardware = model, data, index, hardware
        gen = scenario.generation.name
        base = VariationSpec()
        k = scenario.errors.ir_variation
        spec = replace(base, position_sigma=base.position_sigma * k,
                       tilt_sigma=base.tilt_sigma * k, gain_sigma=base.gain_sigma * k)
        self.noise = datasheet(gen).ir.optics.noise
        self.plates = {
            (m, f): sample_plate(gen, np.random.default_rng([scenario.seed, m, f, _PLATE]), spec)
            for m in scenario.module_ids for f in (0, 1)}
        self.ambient = {
            key: AmbientLight(np.random.default_rng([scenario.seed, *key, _AMBIENT]))
            for key in self.plates}
        self.rng = np.random.default_rng([scenario.seed, _NOISE])
        self.pulses: list[_Pulse] = []
        self._matrices: dict[tuple[tuple[int, int], tuple[int, int]], np.ndarray] = {}
        self._ray_geom = np.array([-1], dtype=np.int32)   # mj_ray's hit geom (unused)
        self._placed_now: dict[tuple[int, int], PlacedPlate] = {}
        self._plate_body = {key: int(model.site_bodyid[sid]) for key, sid in index.plate_sites.items()}

    def _clock(self, module: int) -> tuple[float, float]:
        """The module's true clock: sim time is ``(local_s - offset_s) / rate``."""
        hw = self.hardware[module]
        return hw.clock_offset_s, 1.0 + hw.clock_drift_ppm * 1e-6

    def _placed(self, key: tuple[int, int]) -> PlacedPlate:
        """The plate's parts in the world this tick (the poses hold for the whole tick)."""
        placed = self._placed_now.get(key)
        if placed is None:
            sid = self.index.plate_sites[key]
            placed = place(self.plates[key], self.data.site_xpos[sid].tolist(),
                           self.data.site_xmat[sid].tolist())
            self._placed_now[key] = placed
        return placed

    def _occluded(self, emitter_body: int):
        def occluded(p_from: np.ndarray, p_to: np.ndarray) -> bool:
            vec = p_to - p_from
            dist = math.sqrt(float(vec.dot(vec)))   # np.linalg.norm's own formula
            if dist < 1e-6:
                return False
            hit = mujoco.mj_ray(self.model, self.data, p_from, vec / dist, None, 1,
                                emitter_body, self._ray_geom)
            return 0 <= hit < dist - 0.003   # 3 mm: the receiving plate itself
        return occluded

    def matrix(self, emitting: tuple[int, int], receiving: tuple[int, int]) -> np.ndarray:
        """Intensities (emitters x detectors) from one plate to another, this tick."""
        key = (emitting, receiving)
        m = self._matrices.get(key)
        if m is None:
            sites = self.index.plate_sites
            if emitting[0] == receiving[0] or not within(
                    self.data.site_xpos[sites[emitting]].tolist(),
                    self.data.site_xpos[sites[receiving]].tolist(), RANGE_M):
                m = np.zeros((4, self.plates[receiving].detector_positions.shape[0]))
            else:
                m = placed_intensity(self._placed(emitting), self._placed(receiving),
                                     self._occluded(self._plate_body[emitting]))
            self._matrices[key] = m
        return m

    def begin_tick(self, start_s: float) -> None:
        """Forget the last tick's plate poses and pulses that ended before ``start_s``."""
        self._matrices.clear()
        self._placed_now.clear()
        self.pulses = [p for p in self.pulses if p[1] > start_s]

    def add_pulses(self, module: int, pulses: Iterable[tuple[int, int, int, int]]) -> None:
        """A module's emitter pulses of the coming tick: (face, emitter, on, off in local ns)."""
        offset_s, rate = self._clock(module)
        add = self.pulses.append
        for face, emitter, on, off in pulses:
            if face > 1 or emitter > 3 or off <= on:
                continue
            add(((on * 1e-9 - offset_s) / rate, (off * 1e-9 - offset_s) / rate,
                 module, face, emitter))

    def sample(self, module: int, requests: list[tuple[int, int, int, int]]
               ) -> tuple[list[int], list[int]]:
        """Read every requested detector of ``module`` at its instant.

        ``requests`` are (id, face, detector, at in local ns); the answer is the
        request ids and their counts, entry by entry.

        The light of each pulse is added sample by sample on floats, in pulse
        order: the same additions, so the same bits, as numpy's masked ``+=``
        over the batch, without a handful of array calls per pulse.
        """
        ids: list[int] = []
        out: list[int] = []
        offset_s, rate = self._clock(module)
        for face in (0, 1):
            receiving = (module, face)
            n_det = self.plates[receiving].detector_positions.shape[0]
            batch = [r for r in requests if r[1] == face and r[2] < n_det]
            if not batch:
                continue
            times = [(r[3] * 1e-9 - offset_s) / rate for r in batch]
            level = np.asarray(self.ambient[receiving].level(np.array(times)),
                               dtype=float).reshape(-1)
            first, last = min(times), max(times)
            in_order = all(a <= b for a, b in zip(times, times[1:]))
            lit_level: list[float] | None = None
            for on_s, off_s, emitting, face_e, emitter in self.pulses:
                # Dark at every sample, or lit on this module's own plates: it adds nothing.
                if off_s <= first or on_s > last or emitting == module:
                    continue
                # The samples inside [on_s, off_s): a slice of times in order, else a scan.
                lit = (range(bisect_left(times, on_s), bisect_left(times, off_s)) if in_order
                       else [i for i, t in enumerate(times) if on_s <= t < off_s])
                if not lit:
                    continue
                row = self.matrix((emitting, face_e), receiving)[emitter].tolist()
                if lit_level is None:
                    lit_level = level.tolist()
                for i in lit:
                    lit_level[i] += row[batch[i][2]]
            if lit_level is not None:
                level = np.array(lit_level)
            sd = np.hypot(self.noise.read_sigma, self.noise.relative_sigma * level)
            counts = adc(level + self.rng.normal(0.0, 1.0, level.shape) * sd)
            ids.extend([r[0] for r in batch])
            out.extend(counts.tolist())
        return ids, out
