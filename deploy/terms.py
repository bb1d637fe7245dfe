"""The coordinator's terms as the supervisor hears them, and the fence it keeps with them.

The supervisor judges the run by what the coordinator reports (mission,
phases, topology changes, the joints it commanded), so it fences those
reports as the modules fence commands (``modules/fencing.py``): it takes a
report only from the leader of the newest term, and a term only from its
own leader's announcement, newer than the last. Term 1 needs no
announcement: every module is alive at power-up and the lowest id leads
(``coordinator/election.py``). A forged report, a stale one or a fake
election is counted (``Node.dropped``) and has no say in the verdict.
"""

from __future__ import annotations

from collections.abc import Iterable

from google.protobuf.message import Message

from bus.catalogue import JOINT_COMMAND, Topic
from modules.fencing import election_problem, fence_problem, report_problem


class TermBook:
    """Terms announced on the robot bus (``announced``), the first one known beforehand."""

    def __init__(self, module_ids: Iterable[int]) -> None:
        self.modules = frozenset(module_ids)
        self.known: dict[int, int] = {1: min(self.modules)} if self.modules else {}
        self.announced: dict[int, int] = {}     # epoch -> leader, as announced

    @property
    def epoch(self) -> int:
        return max(self.known, default=0)

    @property
    def leader(self) -> int | None:
        return self.known.get(self.epoch)

    def election(self, msg: Message) -> str | None:
        """Take an announced term, or say why not."""
        problem = election_problem(msg, self.epoch, self.leader if self.leader else -1,
                                   self.modules)
        if problem is None:
            self.known[msg.epoch] = msg.leader
            self.announced.setdefault(msg.epoch, msg.leader)
        return problem

    def fence(self, topic: Topic, msg: Message) -> str | None:
        """Why a coordinator's report or command cannot count, or None."""
        if topic is JOINT_COMMAND:
            return fence_problem(msg, self.epoch, self.leader)
        problem = report_problem(msg, self.known)
        if problem is None and msg.epoch < self.epoch:
            problem = f"stale report of term {msg.epoch} (term {self.epoch} has begun)"
        return problem
