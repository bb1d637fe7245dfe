"""Fencing: a module acts only on commands of the coordinator of the newest term it knows.

Commands carry the term (``epoch``) of the coordinator that sent them; the
sender is the one its key names (access control and :class:`bus.node.Node`
make the header's ``src`` agree with the key). A command from an older
term, or from a module that is not the coordinator of this module's term,
is refused and counted.
"""

from __future__ import annotations

from google.protobuf.message import Message


def fence_problem(msg: Message, epoch: int, leader: int | None) -> str | None:
    """Why ``msg`` (a command with an ``epoch``) must be refused, or None to accept it.

    ``leader`` is the coordinator of term ``epoch`` as this module knows it
    (None: no check, a part used outside a module).
    """
    if msg.epoch < epoch:
        return f"stale epoch {msg.epoch} < {epoch}"
    if leader is not None and msg.header.src != leader:
        return (f"usurper module {msg.header.src} (the coordinator of term {epoch} "
                f"is module {leader})")
    return None
