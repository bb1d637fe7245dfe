"""A docking phase: one ``step(ctx, tick)`` a control tick, and an explicit result.

A phase's body is written as the sequence it is (a generator that yields at
each tick boundary); :meth:`Phase.step` advances it once and says what came of
it: :class:`Running` (with what the phase waits for), :class:`Done` (the
method used and why it ended) or :class:`Failed` (a ``FailureReason`` with its
figure and limit). Inside a body, anything that cannot reach its goal raises
:class:`PhaseFailed`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Generator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from google.protobuf.message import Message

from bus.catalogue import Topic
from bus.reasons import describe

if TYPE_CHECKING:
    from coordinator.docking.context import DockContext

Script = Generator[None, None, "Done"]
"""A phase body: yields once per control tick, returns how it ended."""


@dataclass(frozen=True)
class Tick:
    """One control tick's inputs: the local time (s) and the robot-bus messages it brought."""

    now: float
    messages: Sequence[tuple[Topic, Message]] = ()


@dataclass(frozen=True)
class Running:
    """Not there yet; ``waiting`` is (``FailureReason``, figure so far, figure needed)."""

    waiting: tuple[int, float, float]


@dataclass(frozen=True)
class Done:
    """Reached its goal: the ``DockMethod`` used last, and why it ended (for the debug log)."""

    method: int
    why: str = ""


@dataclass(frozen=True)
class Failed:
    """Cannot reach its goal: a ``FailureReason`` and the figure that fell short of the limit."""

    reason: int
    value: float = 0.0
    limit: float = 0.0

    def __str__(self) -> str:
        return describe(self.reason, self.value, self.limit)


PhaseResult = Running | Done | Failed


class PhaseFailed(Exception):
    """Raised in a phase body: a ``FailureReason`` and the figure that fell short."""

    def __init__(self, reason: int, value: float = 0.0, limit: float = 0.0) -> None:
        super().__init__(describe(reason, value, limit))
        self.reason, self.value, self.limit = reason, value, limit

    @property
    def result(self) -> Failed:
        return Failed(self.reason, self.value, self.limit)


class Phase(ABC):
    """One docking phase (``phase``: its ``DockPhase``), stepped by the script once a tick."""

    phase: ClassVar[int]

    def __init__(self) -> None:
        self._body: Script | None = None
        self._result: Done | Failed | None = None

    def method(self, ctx: DockContext) -> int:
        """The ``DockMethod`` the phase announces when it starts."""
        return 0

    @abstractmethod
    def run(self, ctx: DockContext) -> Script:
        """The phase's body (see the module doc)."""

    def step(self, ctx: DockContext, tick: Tick) -> PhaseResult:
        """Advance the body by one tick (``ctx`` has already taken ``tick`` in)."""
        if self._result is not None:
            return self._result
        if self._body is None:
            self._body = self.run(ctx)
        try:
            next(self._body)
        except StopIteration as stop:
            self._result = stop.value
            return self._result
        except PhaseFailed as failure:
            self._result = failure.result
            return self._result
        return Running(ctx.waiting)
