"""A participant's sense of sim time between messages, for stamping CAN frames on arrival.

In ``realtime`` a CAN frame is stamped when it arrives, as real firmware
stamps it with its own clock. A participant knows sim time only from the
messages that carry it (a module's ``Sense``, the supervisor's truth), so
this clock follows the last such stamp and runs on with the wall clock
until the next.
"""

from __future__ import annotations

import threading
import time


class FollowingClock:
    """Sim time now: the last stamp marked, plus the wall time since."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._stamp_ns = 0
        self._at = time.monotonic_ns()

    def mark(self, stamp_ns: int) -> None:
        with self._lock:
            self._stamp_ns, self._at = stamp_ns, time.monotonic_ns()

    def __call__(self) -> int:
        with self._lock:
            return self._stamp_ns + time.monotonic_ns() - self._at
