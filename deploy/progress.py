"""Live progress on the terminal: sim time, real-time factor, what the robot does."""

from __future__ import annotations

import sys
import time
from typing import TextIO

TTY_PERIOD_S = 0.2
LOG_PERIOD_S = 2.0


class Progress:
    def __init__(self, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = self.stream.isatty()
        self._last = 0.0
        self._width = 0

    def update(self, sim_s: float, rtf: float, live: int, total: int, doing: str,
               force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < (TTY_PERIOD_S if self.tty else LOG_PERIOD_S):
            return
        self._last = now
        line = (f"sim {sim_s:7.2f} s | {rtf:5.1f}x real time | modules {live}/{total} | {doing}")
        if self.tty:
            pad = max(0, self._width - len(line))
            self.stream.write("\r" + line + " " * pad)
            self._width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def done(self) -> None:
        if self.enabled and self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0

    def say(self, text: str) -> None:
        if self.enabled:
            self.done()
            self.stream.write(text + "\n")
            self.stream.flush()
