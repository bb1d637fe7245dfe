"""One CAN bus in time: frames wait their turn, the lowest identifier wins.

A frame offered at time t waits until the bus is idle; of the frames
waiting then, the one with the lowest identifier transmits (ties, which
only one sender can make, go in its send order) and takes its bits at the
bit rate. A frame is received when its last bit is. Clock-agnostic
(integer nanoseconds): lockstep runs it on sim time (``bus/can/lockstep.py``)
and the ``emulated`` python-can interface on the wall clock.
"""

from __future__ import annotations

import heapq
from collections import deque
from dataclasses import dataclass, field
from typing import Any


@dataclass(order=True)
class _Waiting:
    arbitration_id: int
    order: int
    offered_ns: int = field(compare=False)
    duration_ns: int = field(compare=False)
    item: Any = field(compare=False)


@dataclass(frozen=True)
class Transmission:
    """A frame on the bus: start of frame, end of frame, how long it waited."""

    sof_ns: int
    eof_ns: int
    offered_ns: int
    item: Any

    @property
    def latency_ns(self) -> int:
        return self.eof_ns - self.offered_ns


class ArbitratedBus:
    """Frames offered in time order come off in CAN arbitration order at the bit rate."""

    def __init__(self) -> None:
        self._future: deque[_Waiting] = deque()   # offered, in offer-time order
        self._ready: list[_Waiting] = []          # heap: offered by the time the bus is idle
        self._in_flight: Transmission | None = None
        self._order = 0
        self.free_at_ns = 0

    def offer(self, offered_ns: int, arbitration_id: int, duration_ns: int, item: Any) -> None:
        """Queue a frame; offers must come in non-decreasing ``offered_ns``."""
        if self._future and offered_ns < self._future[-1].offered_ns:
            raise ValueError("frames must be offered in time order")
        self._future.append(_Waiting(arbitration_id, self._order, offered_ns, duration_ns, item))
        self._order += 1

    @property
    def waiting(self) -> int:
        return len(self._future) + len(self._ready) + (self._in_flight is not None)

    def next_event_ns(self) -> int | None:
        """When the next frame ends (or could start), for a wall-clock driver to sleep until."""
        if self._in_flight is not None:
            return self._in_flight.eof_ns
        if self._ready:
            return self.free_at_ns
        if self._future:
            return max(self.free_at_ns, self._future[0].offered_ns)
        return None

    def run_until(self, horizon_ns: int) -> list[Transmission]:
        """Every frame whose last bit is on the bus by ``horizon_ns``, in bus order."""
        out = []
        while True:
            if self._in_flight is not None:
                if self._in_flight.eof_ns > horizon_ns:
                    break
                out.append(self._in_flight)
                self.free_at_ns = self._in_flight.eof_ns
                self._in_flight = None
            if not self._ready and not self._future:
                break
            start = self.free_at_ns
            if not self._ready:
                start = max(start, self._future[0].offered_ns)
            if start >= horizon_ns:
                break
            while self._future and self._future[0].offered_ns <= start:
                heapq.heappush(self._ready, self._future.popleft())
            win = heapq.heappop(self._ready)
            self._in_flight = Transmission(start, start + win.duration_ns, win.offered_ns,
                                           win.item)
        return out
