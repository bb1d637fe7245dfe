"""Lockstep over CAN: every receiver hands its firmware the same frames at the same tick.

A CAN bus is not ordered with the Zenoh hardware plane, and frames carry
no sim stamp, so a receiver cannot tell by itself which tick a frame
belongs to. The rule, independent of OS scheduling:

1. each module's ``Drive`` for tick k says how many frames it sent during
   k (``bus_frames``); once every drive is in, the physics server
   publishes ``CanTick`` (sim plane): tick k, when those frames were queued
   (k's start) and the count per module;
2. a receiver's CAN backend, on ``CanTick``, waits until it holds that
   many frames from each module (frames of one sender arrive in the order
   it sent them, so the first n of a sender's stream are its tick-k frames;
   a receiver holds its own frames too, as a CAN controller confirms its
   transmissions);
3. it offers them all, queued at k's start, to a model of the bus
   (``bus/can/arbitration.py``): the lowest identifier first, each frame
   taking its bits at the bit rate; every frame whose last bit is on the
   bus by the start of tick k + 1 is handed on, stamped with its start of
   frame. An idle bus hands on all of tick k's frames at k + 1; a saturated
   one hands the rest on at later ticks, as a real bus would.

``CanTick`` comes before tick k + 1's ``Sense`` and truth over the same
FIFO link, so a module's port holds tick k's frames before its next tick
runs, and the supervisor's ACK of a truth still means "everything stamped
before it is in" (docs/architecture.md, Time).
"""

from __future__ import annotations

from collections import defaultdict, deque
from dataclasses import dataclass

from bus.can.arbitration import ArbitratedBus, Transmission
from bus.can.bits import FrameBits
from bus.proto import polybot_pb2 as pb


@dataclass(frozen=True)
class RawFrame:
    """One frame a participant sent or received, with its length on the wire."""

    arbitration_id: int
    data: bytes
    fd: bool
    src: int
    rx: bool
    bits: FrameBits


class LockstepRelease:
    """Attributes each sender's frames to ticks by the counts, then runs the bus model."""

    def __init__(self, bitrate: int, data_bitrate: int | None = None) -> None:
        self.bitrate, self.data_bitrate = bitrate, data_bitrate
        self.bus = ArbitratedBus()
        self._held: dict[int, deque[RawFrame]] = defaultdict(deque)
        self.missing = 0      # frames a CanTick counted that never came (a sender died mid-tick)

    def hold(self, frame: RawFrame) -> None:
        self._held[frame.src].append(frame)

    def still_missing(self, tick: pb.CanTick) -> int:
        return sum(max(0, s.frames - len(self._held[s.module])) for s in tick.sent)

    def release(self, tick: pb.CanTick) -> list[Transmission]:
        """Offer the counted frames to the bus model; what it delivers by ``tick``'s horizon."""
        for sent in tick.sent:        # module order: the same order at every receiver
            held = self._held[sent.module]
            for _ in range(sent.frames):
                if not held:
                    self.missing += 1
                    continue
                frame = held.popleft()
                self.bus.offer(tick.offered_ns, frame.arbitration_id,
                               frame.bits.duration_ns(self.bitrate, self.data_bitrate), frame)
        return self.bus.run_until(tick.header.stamp_ns)

    @property
    def backlog(self) -> int:
        """Frames counted but not yet delivered (a saturated bus)."""
        return self.bus.waiting
