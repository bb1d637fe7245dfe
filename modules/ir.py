"""The IR driver of a segment's firmware: emitter time slots and detector sampling.

Every face that has a slot lights its four emitters one by one inside that
slot, timed by the module's own clock; during every other face's slot it
samples its detectors, once in the dark gap before each emitter (ambient)
and once while that emitter is lit. An exchange's readings, ambient
subtracted, go out as one :data:`~bus.catalogue.IR_SAMPLES` message (paper,
III-B and Fig. 5).

A slot is four sub-slots, one per emitter; each sub-slot begins dark
(``DARK_FRACTION`` of it) and then lights its emitter. Without the
coordinator's periodic :data:`~bus.catalogue.SLOT_SYNC`, the modules' clocks
drift apart, slots slide into each other and light turns up in dark gaps:
the exchange is flagged ``overlap`` (ambient steps, which move every
detector alike, are not).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from google.protobuf.message import Message

from bus.catalogue import IR_SAMPLES, SLOT_ASSIGN, SLOT_SYNC, Topic
from bus.proto import polybot_pb2 as pb
from modules.fencing import fence_problem
from modules.hardware import IrHardware
from bus.port import RobotBusPort
from physics.parts.datasheet import datasheet

EMITTERS = 4
DARK_FRACTION = 0.25             # of each sub-slot: the gap that ambient samples use
OVERLAP_COUNTS = 20              # light in a dark gap beyond noise (~3 counts): overlap


@dataclass
class _Exchange:
    """Samples of one receiving face during one other face's slot in one cycle.

    ``dark`` and ``lit`` hold reading ``e * n_detectors + d`` (emitter e, detector d), None
    until it comes: the order the sample set's values go out in, without a key each.
    """

    face: int
    slot: int
    cycle: int
    expected: int
    dark: list[int | None] = field(default_factory=list)
    lit: list[int | None] = field(default_factory=list)
    filled: int = 0     # readings in, each counted once


class IrDriver:
    """Plans emitter pulses and sample requests each tick; assembles sample sets."""

    def __init__(self, module_id: int, generation: str, port: RobotBusPort) -> None:
        self.module_id = module_id
        self.detectors = datasheet(generation).ir.optics.layout.n_detectors
        self.port = port
        self.owners: dict[int, tuple[int, int]] = {}   # slot -> (module, face)
        self.n_slots = 0
        self.slot_ns = 0
        self.phase0_ns = 0          # local time at which cycle 0 began
        self.epoch = 0
        self.leader: int | None = None
        self.synced = False
        self._next_id = 1
        # request id -> (its exchange, that exchange's dark or lit readings, the index in them)
        self._pending: dict[int, tuple[_Exchange, list[int | None], int]] = {}
        self._exchanges: dict[tuple[int, int, int], _Exchange] = {}
        self.sets_sent = 0
        self.overlaps = 0
        # (the owners it was read from, my_slots, the slots in order): read once per schedule
        self._schedule: tuple[dict[int, tuple[int, int]], dict[int, int],
                              list[tuple[int, tuple[int, int]]]] | None = None

    # -- schedule -----------------------------------------------------------
    @property
    def my_slots(self) -> dict[int, int]:
        """face -> slot of this module's faces that have one."""
        return {f: s for s, (m, f) in self.owners.items() if m == self.module_id}

    @property
    def cycle_ns(self) -> int:
        return self.n_slots * self.slot_ns

    def handle(self, topic: Topic, msg: Message, rx_local_ns: int) -> None:
        if topic is SLOT_ASSIGN:
            problem = fence_problem(msg, self.epoch, self.leader)
            if problem:
                self.port.refuse(topic, problem)
                return
            if msg.n_slots == 0 or msg.slot_us == 0 or msg.slot >= msg.n_slots or msg.face > 1:
                self.port.refuse(topic, f"inconsistent slot {msg.slot}/{msg.n_slots} of "
                                 f"{msg.slot_us} us for face {msg.face}")
                return
            if (msg.n_slots, msg.slot_us * 1000) != (self.n_slots, self.slot_ns) or \
                    msg.epoch > self.epoch:
                self.owners = {s: o for s, o in self.owners.items() if s < msg.n_slots}
            self.epoch, self.n_slots, self.slot_ns = msg.epoch, msg.n_slots, msg.slot_us * 1000
            self.owners = {s: o for s, o in self.owners.items() if o != (msg.target_module, msg.face)}
            self.owners[msg.slot] = (msg.target_module, msg.face)
            self._schedule = None
        elif topic is SLOT_SYNC and self.cycle_ns:
            problem = fence_problem(msg, self.epoch, self.leader)
            if problem:
                self.port.refuse(topic, problem)
                return
            # At the frame's time on the bus the coordinator's cycle was at phase_us.
            self.phase0_ns = rx_local_ns - msg.phase_us * 1000
            self.synced = True
            # Cycles are renumbered: exchanges under way would mix two timelines.
            self._exchanges.clear()
            self._pending.clear()

    def phase_us(self, local_ns: int) -> int:
        """This module's cycle phase at ``local_ns`` (what a SlotSync carries)."""
        return ((local_ns - self.phase0_ns) % self.cycle_ns) // 1000 if self.cycle_ns else 0

    # -- each tick ----------------------------------------------------------
    def plan(self, start_ns: int, end_ns: int, hw: IrHardware) -> None:
        """Schedule the pulses and samples of local window [start, end) on ``hw``."""
        cached = self._schedule
        if cached is None or cached[0] is not self.owners:
            cached = self._schedule = (self.owners, self.my_slots, sorted(self.owners.items()))
        _, mine, schedule = cached
        if not self.cycle_ns or not mine:
            return          # no slot of its own: this module neither emits nor samples
        sub = self.slot_ns // EMITTERS
        dark = int(sub * DARK_FRACTION)
        first = math.floor((start_ns - self.phase0_ns) / self.cycle_ns)
        last = math.floor((end_ns - self.phase0_ns) / self.cycle_ns)
        for cycle in range(first, last + 1):
            base = self.phase0_ns + cycle * self.cycle_ns
            for slot, (owner, owner_face) in schedule:
                slot_start = base + slot * self.slot_ns
                # Every pulse and sample of a slot lies within it: skip a slot off the window.
                if slot_start >= end_ns or slot_start + self.slot_ns <= start_ns:
                    continue
                for face, my_slot in mine.items():
                    if my_slot == slot and owner == self.module_id:
                        for e in range(EMITTERS):
                            on = slot_start + e * sub + dark
                            if start_ns <= on < end_ns:
                                hw.pulse(face, e, on, slot_start + (e + 1) * sub)
                    elif (owner, owner_face) != (self.module_id, face):
                        self._plan_samples(hw, face, slot, cycle, slot_start, sub, dark,
                                           start_ns, end_ns)

    def _plan_samples(self, hw: IrHardware, face: int, slot: int, cycle: int, slot_start: int,
                      sub: int, dark: int, start_ns: int, end_ns: int) -> None:
        key = (face, slot, cycle)
        n_det = self.detectors
        pending, sample = self._pending, hw.sample
        for e in range(EMITTERS):
            for lit, at in ((False, slot_start + e * sub + dark // 2),
                            (True, slot_start + e * sub + dark + (sub - dark) // 2)):
                if not start_ns <= at < end_ns:
                    continue
                ex = self._exchanges.get(key)
                if ex is None:
                    ex = self._exchanges[key] = _Exchange(
                        face, slot, cycle, 2 * EMITTERS * n_det,
                        [None] * (EMITTERS * n_det), [None] * (EMITTERS * n_det))
                readings = ex.lit if lit else ex.dark
                sid = self._next_id
                for d in range(n_det):
                    pending[sid] = (ex, readings, e * n_det + d)
                    sample(sid, face, d, at)
                    sid += 1
                self._next_id = sid

    def receive(self, levels: list[tuple[int, int]]) -> None:
        """File the levels the hardware returned; publish every completed exchange."""
        pop = self._pending.pop
        for sid, counts in levels:
            entry = pop(sid, None)
            if entry is None:
                continue
            ex, readings, i = entry
            if readings[i] is None:
                ex.filled += 1
            readings[i] = counts
            if ex.filled == ex.expected:
                self._publish(ex)

    def _light_in_the_dark(self, ex: _Exchange) -> bool:
        """Did some emitter shine into a dark gap of this exchange?

        Ambient light moves every detector of a plate together (a step
        between two gaps shifts them all alike); an emitter lit out of turn
        reaches each detector differently. So: each dark sample's departure
        from its detector's mean over the exchange, minus the departure
        common to all detectors at that gap.
        """
        n_det = self.detectors
        dark = ex.dark
        mean = [sum(dark[d::n_det]) / EMITTERS for d in range(n_det)]   # over the emitters
        for e in range(EMITTERS):
            dev = [v - m for v, m in zip(dark[e * n_det:(e + 1) * n_det], mean)]
            common = sum(dev) / len(dev)
            if max([abs(v - common) for v in dev]) > OVERLAP_COUNTS:
                return True
        return False

    def _publish(self, ex: _Exchange) -> None:
        if self._exchanges.get((ex.face, ex.slot, ex.cycle)) is ex:
            del self._exchanges[(ex.face, ex.slot, ex.cycle)]
        values = [max(0, lit - dark) for lit, dark in zip(ex.lit, ex.dark)]   # e-major, as sent
        overlap = self._light_in_the_dark(ex)
        self.overlaps += overlap
        self.sets_sent += 1
        sample_set = pb.IrSampleSet()   # field by field: upb's keywords cost more, same bytes
        sample_set.face, sample_set.slot, sample_set.cycle = ex.face, ex.slot, ex.cycle % 16
        sample_set.n_detectors, sample_set.overlap = self.detectors, overlap
        sample_set.values.extend(values)
        self.port.send(IR_SAMPLES, sample_set, module=self.module_id)
