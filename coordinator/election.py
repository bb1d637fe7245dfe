"""Who coordinates: a deterministic rule over the modules a robot knows of.

The rule is "lowest module id among the candidates", with an epoch (term)
that grows with every election, so commands from an older coordinator can
be refused.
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
