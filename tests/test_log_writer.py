"""The log writer's reorder window: its fast path for messages in order sorts as a heap would."""

from __future__ import annotations

import heapq
import tempfile
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from bus.log.reader import LogReader
from bus.log.writer import LogWriter

WINDOW = 1_000


def heap_order(times: list[int], window: int, held_bytes: int, size: int) -> list[tuple[int, int]]:
    """What a window kept as a heap of (log time, arrival) writes: (log time, arrival) pairs."""
    held: list[tuple[int, int]] = []
    out: list[tuple[int, int]] = []
    newest = last = 0
    for arrival, t in enumerate(times):
        heapq.heappush(held, (t, arrival))
        newest = max(newest, t)
        while held and (held[0][0] <= newest - window or len(held) * size > held_bytes):
            t0, a = heapq.heappop(held)
            last = max(last, t0)
            out.append((last, a))
    while held:
        t0, a = heapq.heappop(held)
        last = max(last, t0)
        out.append((last, a))
    return out


# Mostly in order, some at the same time, a few late (within the window or beyond it).
steps = st.lists(st.tuples(st.integers(0, 3), st.one_of(st.just(0), st.just(0),
                                                           st.integers(0, 30))),
                 min_size=1, max_size=200)


@settings(max_examples=60, deadline=None)
@given(steps=steps, held_bytes=st.sampled_from([16, 64, 16 * 1024]))
def test_the_window_writes_what_a_heap_would(steps: list[tuple[int, int]],
                                             held_bytes: int) -> None:
    times, clock = [], 5_000
    for advance, lag in steps:
        clock += 100 * advance
        times.append(max(0, clock - 100 * lag))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "x.mcap"
        log = LogWriter(path, window_ns=WINDOW, held_bytes=held_bytes)
        for arrival, t in enumerate(times):
            log.write("k", t, f"{arrival:04d}".encode(), "text")
        log.close()
        written = [(m.log_time, int(m.data)) for m in LogReader(path).messages()]
    assert written == heap_order(times, WINDOW, held_bytes, 4)
    assert [w[0] for w in written] == sorted(w[0] for w in written)
