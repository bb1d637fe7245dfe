"""Who coordinates: a deterministic rule over the live modules, with terms (epochs).

The rule is "lowest module id among the live modules". Every election opens
a new term, ``epoch = previous + 1``; the elected module announces it on the
robot bus (:data:`~bus.catalogue.ELECTION`) and every command it sends
carries the epoch, so commands from an older coordinator are refused
(fencing). At power-up every configured module is alive (the physics server
waits for all of them), so all modules agree on term 1 without talking.
Liveliness changes are applied at tick boundaries, so that in lockstep a
term begins at a tick, not whenever the operating system delivered a token.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True)
class Election:
    leader: int
    epoch: int


def elect(candidates: Iterable[int], previous_epoch: int = 0) -> Election:
    """Elect among ``candidates``; the new term is ``previous_epoch + 1``."""
    ids = sorted(set(candidates))
    if not ids:
        raise ValueError("an election needs at least one candidate module")
    return Election(leader=ids[0], epoch=previous_epoch + 1)


class Elector:
    """One module's view of the live modules and the current term."""

    def __init__(self, configured: Iterable[int]) -> None:
        self.configured = frozenset(configured)
        self.live = set(self.configured)
        self.term = elect(self.live)
        self.elections = 1
        self._changes: list[tuple[int, bool]] = []

    def token(self, module: int, alive: bool) -> None:
        """A module's liveliness token appeared or went (applied at the next tick); a token
        of a module the robot was not flashed with is nobody's and changes nothing."""
        if module in self.configured:
            self._changes.append((module, alive))

    @property
    def pending(self) -> bool:
        """Whether liveliness changes wait for the next :meth:`tick`."""
        return bool(self._changes)

    def tick(self) -> Election | None:
        """Apply liveliness changes; return the new term if the coordinator went away."""
        for module, alive in self._changes:
            (self.live.add if alive else self.live.discard)(module)
        self._changes.clear()
        if self.term.leader in self.live or not self.live:
            return None
        self.term = elect(self.live, self.term.epoch)
        self.elections += 1
        return self.term

    def observe(self, announced: Election) -> bool:
        """Adopt an announced newer term; True if it changed this module's view."""
        if announced.epoch <= self.term.epoch:
            return False
        self.elections += announced.epoch - self.term.epoch
        self.term = announced
        return True
