"""A participant on a transport: typed publish/subscribe through the catalogue.

A node stamps and numbers what it sends, decodes and checks what it receives,
and counts, logs once and drops what is malformed. Handlers run either
``inline`` (on whatever thread the transport delivers on; the single-process
``local`` run uses this) or ``queued`` (handed to the thread that calls
:meth:`Node.spin_once`, as module processes do), so component code is the
same in one process and in many.
"""

from __future__ import annotations

import logging
import queue
from collections import Counter
from collections.abc import Callable
from typing import Any

from google.protobuf.message import Message

from bus.catalogue import SCHEMA_VERSION, Topic, decode
from bus.errors import MalformedMessage
from bus.transport import Handle, SampleCallback, TokenCallback, Transport

log = logging.getLogger("polybot.bus")

MessageHandler = Callable[[Message, str], None]


class Node:
    """Typed access to a transport for one participant (``src`` is its module id, 0 otherwise)."""

    def __init__(
        self, transport: Transport, robot: str, src: int, *, inline: bool = True, name: str = ""
    ) -> None:
        self.transport = transport
        self.robot = robot
        self.src = src
        self.name = name or f"node{src}"
        self.inline = inline
        self.stamp_ns = 0
        self.dropped: Counter[tuple[str, str]] = Counter()
        self._seq: dict[str, int] = {}
        self._inbox: queue.SimpleQueue[tuple[Callable[..., None], tuple[Any, ...]]] = (
            queue.SimpleQueue()
        )

    # -- sending ------------------------------------------------------------
    def publish(self, topic: Topic, msg: Message, **ids: int | str) -> None:
        """Fill ``msg.header`` (schema, stamp, source, sequence) and send it."""
        key = topic.key(self.robot, **{"src": self.src, **ids})
        seq = self._seq.get(key, 0)
        self._seq[key] = seq + 1
        header = msg.header
        header.schema = SCHEMA_VERSION
        header.stamp_ns = self.stamp_ns
        header.src = self.src
        header.seq = seq
        self.transport.publish(key, msg.SerializeToString())

    # -- receiving ----------------------------------------------------------
    def _dispatch(self, fn: Callable[..., None], *args: Any) -> None:
        if self.inline:
            fn(*args)
        else:
            self._inbox.put((fn, args))

    def subscribe(self, topic: Topic, handler: MessageHandler, keyexpr: str | None = None) -> Handle:
        """Deliver decoded, checked ``topic`` messages to ``handler(msg, key)``.

        ``keyexpr`` narrows the subscription (default: every module's key).
        """

        def on_sample(key: str, payload: bytes) -> None:
            try:
                msg = decode(topic, payload)
            except MalformedMessage as err:
                self.drop(err.topic, err.reason, key)
                return
            sender = topic.sender_of(key)
            if sender is not None and sender != msg.header.src:
                self.drop(topic.name, f"forged sender: the header says {msg.header.src}, "
                          f"the key {sender}", key)
                return
            self._dispatch(handler, msg, key)

        return self.transport.subscribe(keyexpr or topic.keyexpr(self.robot), on_sample)

    def subscribe_raw(self, keyexpr: str, handler: SampleCallback) -> Handle:
        """Deliver undecoded samples (the recorder needs the exact bytes)."""
        return self.transport.subscribe(keyexpr, lambda k, p: self._dispatch(handler, k, p))

    def watch(self, keyexpr: str, handler: TokenCallback) -> Handle:
        return self.transport.watch_tokens(keyexpr, lambda k, a: self._dispatch(handler, k, a))

    def token(self, key: str) -> Handle:
        return self.transport.declare_token(key)

    def drop(self, topic: str, reason: str, key: str = "") -> None:
        """Count a malformed or refused message; log the first of each kind."""
        kind = reason.split(" ", 1)[0] if reason else "?"
        self.dropped[(topic, kind)] += 1
        if self.dropped[(topic, kind)] == 1:
            log.warning("%s: dropped %s message%s: %s (further ones are counted, not logged)",
                        self.name, topic, f" on {key}" if key else "", reason)

    def spin_once(self, timeout: float | None = None) -> bool:
        """Run one queued handler; False when none came within ``timeout``."""
        try:
            fn, args = self._inbox.get(timeout=timeout)
        except queue.Empty:
            return False
        fn(*args)
        return True

    def close(self) -> None:
        self.transport.close()
