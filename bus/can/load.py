"""Bus load as a real bus has it: every frame's bits at the bit rate, per 100 ms window.

A frame's time on the wire includes its stuff bits and the interframe
space (``bus/can/bits.py``), counted two ways: with the frame's own
stuffing ("actual") and with the worst case the standard allows. Load is
busy time over elapsed time: the mean over the run and the peak over
100 ms windows, for the whole bus and per topic.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from typing import Any

from bus.can.bits import FrameBits

WINDOW_NS = 100_000_000


@dataclass
class _Tally:
    frames: int = 0
    busy_ns: int = 0
    busy_worst_ns: int = 0
    windows: dict[int, list[int]] = field(default_factory=lambda: defaultdict(lambda: [0, 0, 0]))

    def add(self, window: int, actual_ns: int, worst_ns: int) -> None:
        self.frames += 1
        self.busy_ns += actual_ns
        self.busy_worst_ns += worst_ns
        w = self.windows[window]
        w[0] += 1
        w[1] += actual_ns
        w[2] += worst_ns

    def figures(self, duration_ns: int) -> dict[str, Any]:
        span = max(duration_ns, 1)
        peak = max(self.windows.values(), default=[0, 0, 0], key=lambda w: w[1])
        peak_worst = max((w[2] for w in self.windows.values()), default=0)
        return {
            "frames": self.frames,
            "frames_per_s": round(self.frames * 1e9 / span, 1),
            "peak_frames_per_s": round(peak[0] * 1e9 / WINDOW_NS, 1),
            "load": {"mean": round(self.busy_ns / span, 4),
                     "peak_100ms": round(peak[1] / WINDOW_NS, 4)},
            "load_worst_case_stuffing": {"mean": round(self.busy_worst_ns / span, 4),
                                         "peak_100ms": round(peak_worst / WINDOW_NS, 4)},
        }


class LoadMeter:
    """Adds up the frames one participant saw on the bus."""

    def __init__(self, bitrate: int, data_bitrate: int | None = None) -> None:
        self.bitrate, self.data_bitrate = bitrate, data_bitrate
        self.total = _Tally()
        self.topics: dict[str, _Tally] = defaultdict(_Tally)
        self.first_ns: int | None = None
        self.last_ns = 0
        self.max_latency_ns = 0

    def add(self, stamp_ns: int, topic: str, bits: FrameBits, latency_ns: int = 0) -> None:
        actual = bits.duration_ns(self.bitrate, self.data_bitrate)
        worst = bits.duration_ns(self.bitrate, self.data_bitrate, worst=True)
        window = stamp_ns // WINDOW_NS
        self.total.add(window, actual, worst)
        self.topics[topic].add(window, actual, worst)
        self.first_ns = stamp_ns if self.first_ns is None else min(self.first_ns, stamp_ns)
        self.last_ns = max(self.last_ns, stamp_ns + actual)
        self.max_latency_ns = max(self.max_latency_ns, latency_ns)

    def summary(self, duration_ns: int | None = None) -> dict[str, Any]:
        """Figures over ``duration_ns`` (default: first to last frame)."""
        span = duration_ns if duration_ns is not None else self.last_ns - (self.first_ns or 0)
        out = {"bitrate": self.bitrate, "duration_s": round(span / 1e9, 3),
               **self.total.figures(span),
               "max_latency_ms": round(self.max_latency_ns / 1e6, 3)}
        if self.data_bitrate:
            out["data_bitrate"] = self.data_bitrate
        out["topics"] = {name: t.figures(span) for name, t in sorted(self.topics.items())}
        return out


@dataclass
class CanReport:
    """What one participant's CAN controller saw; written by each process, read by the summary."""

    participant: str
    interface: str | None
    channel: str | None
    fd: bool
    mode: str
    counters: dict[str, int]
    dropped: dict[str, int]
    values_saturated: int
    backlog_frames: int
    load: dict[str, Any]

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> CanReport:
        return cls(**json.loads(text))
