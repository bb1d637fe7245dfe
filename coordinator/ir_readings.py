"""From the IR sample sets on the bus to the reading vectors of :mod:`coordinator.medium_range`.

The medium-range methods work in the optics convention: the offset of plate
2 in plate 1's frame, aligned at ``<gap, 0, 0, pi, 0, 0>``
(:func:`physics.parts.mating.aligned_offset`). Here plate 1 is the target face and
plate 2 the moving face. Two faces can mate in four orientations
(:func:`physics.parts.mating.mated_pose`, ``k`` quarter turns), and only
``k = 2`` is the optics' aligned pose; in the others the target plate is
seen through a *virtual* frame turned ``(k - 2)`` quarter turns about its
normal. The plate layouts are symmetric under those turns (G3: every
quarter turn; G2: half turns only), so the virtual plate's parts are the
physical ones under new names: a permutation of the readings.

Sample sets arrive one slot at a time (``IrSampleSet``: values emitter-major,
the emitting face's emitters by the receiving face's detectors). The
assembler keeps the newest set of each (receiving face, emitting slot) and
builds a vector only from sets that all started after a given time, so a
step never mixes readings from before and after a move.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bus.proto import polybot_pb2 as pb
from physics.parts.datasheet import datasheet

Face = tuple[int, int]          # (module id, face)


def relabel(generation: str, quarter_turns: int) -> tuple[np.ndarray, np.ndarray]:
    """(emitter, detector) index maps of a plate seen through a frame turned about its normal.

    A part with physical index ``i`` has index ``perm[i]`` in the frame
    ``T @ Rx(quarter_turns * 90 deg)``. Raises :class:`ValueError` when the
    layout is not symmetric under that turn (G2 at an odd number of quarter turns).
    """
    maps = datasheet(generation).ir.optics.layout.turned(quarter_turns)
    if maps is None:
        raise ValueError(f"{generation} plates are not symmetric under {quarter_turns % 4} "
                         "quarter turns: their IR cannot guide a docking in that orientation")
    return maps


@dataclass(frozen=True)
class SetStamp:
    stamp_s: float
    values: tuple[int, ...]
    overlap: bool


class ReadingAssembler:
    """Builds medium-range reading vectors for one (target, moving) face pair."""

    def __init__(self, generation: str, target: Face, moving: Face, target_slot: int,
                 moving_slot: int, orientation: int, cycle_s: float) -> None:
        self.generation = generation
        self.target, self.moving = target, moving
        self.target_slot, self.moving_slot = target_slot, moving_slot
        self.cycle_s = cycle_s
        self.emitters, self.detectors = relabel(generation, orientation - 2)
        self.sets: dict[tuple[Face, int], SetStamp] = {}
        self.n_detectors = datasheet(generation).ir.optics.layout.n_detectors
        self.paired = datasheet(generation).ir.paired_slots

    def add(self, msg: pb.IrSampleSet, received_s: float) -> None:
        """File a set received at ``received_s`` (the caller's clock, like every ``since_s``)."""
        face = (msg.header.src, msg.face)
        if face not in (self.target, self.moving) or len(msg.values) != 4 * self.n_detectors:
            return
        # Sent when its last sample was read: it began a cycle earlier.
        self.sets[(face, msg.slot)] = SetStamp(received_s - self.cycle_s, tuple(msg.values),
                                              msg.overlap)

    def _fresh(self, key: tuple[Face, int], since_s: float) -> np.ndarray | None:
        s = self.sets.get(key)
        if s is None or s.stamp_s < since_s or s.overlap:
            return None
        return np.array(s.values, dtype=float).reshape(4, self.n_detectors)

    def peak(self, since_s: float = -math.inf) -> dict[Face, float]:
        """Brightest reading of each face (of the other face's slot) since ``since_s``."""
        out = {}
        for face, slot in ((self.moving, self.target_slot), (self.target, self.moving_slot)):
            v = self._fresh((face, slot), since_s)
            if v is not None:
                out[face] = float(v.max())
        return out

    def _target_emits(self, since_s: float) -> np.ndarray | None:
        """(emitter, detector): the target's emitters (virtual names) read by the moving face."""
        v = self._fresh((self.moving, self.target_slot), since_s)
        if v is None:
            return None
        out = np.empty_like(v)
        out[self.emitters] = v
        return out

    def _moving_emits(self, since_s: float) -> np.ndarray | None:
        """(emitter, detector): the moving face's emitters read by the target (virtual names)."""
        v = self._fresh((self.target, self.moving_slot), since_s)
        if v is None:
            return None
        out = np.empty_like(v)
        out[:, self.detectors] = v
        return out

    def estimate_readings(self, since_s: float) -> np.ndarray | None:
        """The 16 readings of :func:`coordinator.medium_range.estimate_offset` (G3: plate 1 emits).

        Paired-slot (G2) readings need both plates' slots (the order ``j, i, X`` of
        :func:`physics.parts.ir_model.reading_labels`); G3 uses the target's slot.
        """
        if not self.paired:
            t = self._target_emits(since_s)
            return None if t is None else t.reshape(-1)
        return self.centering_readings(since_s)

    def centering_readings(self, since_s: float) -> np.ndarray | None:
        """The readings of :func:`coordinator.medium_range.centering_step` (G2 16, G3 32)."""
        t, m = self._target_emits(since_s), self._moving_emits(since_s)
        if t is None or m is None:
            return None
        if not self.paired:
            return np.concatenate([t.reshape(-1), m.reshape(-1)])
        # G2 X_ij, index 8 (j - 1) + 4 (i - 1) + X: receiver i of plate j, emitter X of the other.
        plate1 = m.T.reshape(-1)      # the target's receivers, the moving face's emitters
        plate2 = t.T.reshape(-1)      # the moving face's receivers, the target's emitters
        return np.concatenate([plate1, plate2])
