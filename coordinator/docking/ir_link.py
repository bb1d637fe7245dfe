"""The IR between the two docking faces: their emitter slots, the slot sync, the readings.

The two faces get slots 0 and 1 (paper III-B: "slot one or two") and a
``SlotSync`` every ``sync_period_s``; their sample sets go to a
:class:`~coordinator.ir_readings.ReadingAssembler` that turns them into the
medium-range methods' reading vectors for the mating orientation.
"""

from __future__ import annotations

import math

from bus.catalogue import SLOT_ASSIGN, SLOT_SYNC
from bus.flash import Face
from bus.port import RobotBusPort
from bus.proto import polybot_pb2 as pb
from coordinator.docking.profile import DockingProfile
from coordinator.ir_readings import ReadingAssembler


class IrLink:
    """Slots, sync and the reading assembler of one (moving, target) face pair."""

    def __init__(self, generation: str, moving: Face, target: Face, port: RobotBusPort,
                 epoch: int, profile: DockingProfile) -> None:
        self.generation, self.moving, self.target = generation, moving, target
        self.port, self.epoch, self.profile = port, epoch, profile
        self.readings: ReadingAssembler | None = None
        self.cycle_start: float | None = None
        self.last_sync = -math.inf

    @property
    def cycle_s(self) -> float:
        return 2 * self.profile.slot_us * 1e-6

    def start(self, now: float, orientation: int) -> None:
        """Give the two docking faces a slot each and start assembling their readings."""
        for slot, (module, face) in enumerate((self.moving, self.target)):
            self.port.send(SLOT_ASSIGN, pb.SlotAssign(
                epoch=self.epoch, target_module=module, face=face, slot=slot, n_slots=2,
                slot_us=self.profile.slot_us), module=module)
        self.cycle_start = now
        self.last_sync = -math.inf
        self.renew(orientation)

    def renew(self, orientation: int) -> None:
        """Forget the readings so far; assemble anew for ``orientation``."""
        self.readings = ReadingAssembler(self.generation, self.target, self.moving,
                                         target_slot=1, moving_slot=0, orientation=orientation,
                                         cycle_s=self.cycle_s)

    def keep_in_sync(self, now: float) -> None:
        """Our cycle's phase now, every ``sync_period_s``; every module aligns to it on reception."""
        if self.cycle_start is None or now - self.last_sync < self.profile.sync_period_s:
            return
        cycle_us = 2 * self.profile.slot_us
        phase_us = int(round((now - self.cycle_start) * 1e6)) % cycle_us
        self.port.send(SLOT_SYNC, pb.SlotSync(epoch=self.epoch, phase_us=phase_us))
        self.last_sync = now

    def add(self, msg: pb.IrSampleSet, received_s: float) -> None:
        if self.readings is not None:
            self.readings.add(msg, received_s)

    def peak(self, since: float) -> dict[Face, float]:
        """Brightest reading of each face since ``since`` (both faces once both have read)."""
        assert self.readings is not None
        return self.readings.peak(since)

    def sees(self, since: float) -> bool:
        """Each face reads the other at least ``ir_seen_counts`` since ``since``."""
        peak = self.peak(since)
        return len(peak) == 2 and min(peak.values()) >= self.profile.ir_seen_counts
