"""Fencing: a module acts only on commands of the coordinator of the newest term it knows.

Commands carry the term (``epoch``) of the coordinator that sent them; the
sender is the one its key names (access control and :class:`bus.node.Node`
make the header's ``src`` agree with the key). A command from an older
term, from a term this module has not heard begin (a new coordinator
announces its term before it commands, and every module works the term out
from liveliness as well), or from a module that is not the coordinator of
this module's term, is refused and counted. Without the second rule one
forged command of a huge epoch would fence the real coordinator out.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping

from google.protobuf.message import Message


def fence_problem(msg: Message, epoch: int, leader: int | None) -> str | None:
    """Why ``msg`` (a command with an ``epoch``) must be refused, or None to accept it.

    ``leader`` is the coordinator of term ``epoch`` as this module knows it
    (None: no check, a part used outside a module).
    """
    if msg.epoch < epoch:
        return f"stale epoch {msg.epoch} < {epoch}"
    if leader is not None and msg.epoch > epoch:
        return f"unannounced epoch {msg.epoch} (this module's term is {epoch})"
    if leader is not None and msg.header.src != leader:
        return (f"usurper module {msg.header.src} (the coordinator of term {epoch} "
                f"is module {leader})")
    return None


def election_problem(msg: Message, epoch: int, leader: int,
                     configured: Collection[int]) -> str | None:
    """Why an announced term (``Election``) must be refused, or None to consider it.

    A term is announced by its own leader, one of the robot's modules; an
    announcement of an older term, or of this term with another leader, is
    not news but a stale or conflicting claim.
    """
    if msg.leader != msg.header.src:
        return f"misattributed election: module {msg.header.src} announced module {msg.leader}"
    if msg.leader not in configured:
        return f"unknown leader {msg.leader} (not a module of this robot)"
    if msg.epoch < epoch:
        return f"stale election of term {msg.epoch} < {epoch}"
    if msg.epoch == epoch and msg.leader != leader:
        return (f"conflicting election: term {epoch}'s leader is module {leader}, "
                f"not {msg.leader}")
    return None


def report_problem(msg: Message, terms: Mapping[int, int]) -> str | None:
    """Why a coordinator's report (phase, topology change, mission) must be refused.

    ``terms`` maps each term this receiver knows to its leader; a report is
    taken only from the leader of the term it names.
    """
    leader = terms.get(msg.epoch)
    if leader is None:
        return f"unknown term {msg.epoch} in a report of module {msg.header.src}"
    if msg.header.src != leader:
        return (f"usurper module {msg.header.src} reporting for term {msg.epoch} "
                f"(its coordinator is module {leader})")
    return None
