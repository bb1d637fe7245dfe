"""A participant on a transport: typed publish/subscribe through the catalogue.

A node stamps and numbers what it sends, decodes and checks what it receives,
and counts, logs once and drops what is malformed. Handlers run either
``inline`` (on whatever thread the transport delivers on; the single-process
``local`` run uses this) or ``queued`` (handed to the thread that calls
:meth:`Node.spin_once`, as module processes do), so component code is the
same in one process and in many.

What a receiver checks, in order (each failure counted under its first word):
the payload's size, that it decodes, its schema version and the topic's own
check (``bus.decoding.decode``); that the key names a sender and the header
claims that one ("forged"); that a command's key names the module the
message addresses ("misaddressed"); and, on keys this node sends on itself
(:meth:`Node.guard_own`), that it sent the message ("impersonated": on an
open bus anyone can use any key, so only the named sender can tell). Sequence
numbers are watched per key: a jump means messages that never arrived
(:attr:`Node.lost`), a number not above the last one a copy or a second
sender (:attr:`Node.out_of_order`); neither is dropped here (the firmware
refuses copies of commands itself).
"""

from __future__ import annotations

import logging
import queue
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

from google.protobuf.message import Message

from bus.catalogue import SCHEMA_VERSION, Topic, topic_of_key
from bus.decoding import decode
from bus.errors import MalformedMessage
from bus.transport import Handle, SampleCallback, TokenCallback, Transport, keyexpr_matches

log = logging.getLogger("polybot.bus")

MessageHandler = Callable[[Message, str], None]
MAX_TRACKED_KEYS = 4096     # per subscription: a flood of new keys cannot grow it further
OWN_REMEMBERED = 256        # own recent publications per key, to recognise their echo


class _Recent:
    """Hashes of a key's last :data:`OWN_REMEMBERED` own payloads, with a quick membership test."""

    def __init__(self) -> None:
        self.order: deque[int] = deque()
        self.count: dict[int, int] = {}

    def add(self, digest: int) -> None:
        order, count = self.order, self.count
        order.append(digest)
        count[digest] = count.get(digest, 0) + 1
        if len(order) > OWN_REMEMBERED:
            old = order.popleft()
            left = count[old] - 1
            if left:
                count[old] = left
            else:
                del count[old]

    def __contains__(self, digest: int) -> bool:
        return digest in self.count


class _Sequence:
    """The newest sequence number seen per key, for one subscription."""

    def __init__(self, node: Node, topic: Topic) -> None:
        self.node, self.topic = node, topic
        self.last: dict[str, int] = {}

    def see(self, key: str, seq: int) -> None:
        last = self.last.get(key)
        if last is None:
            if len(self.last) < MAX_TRACKED_KEYS:
                self.last[key] = seq
            return
        if seq > last + 1:
            self.node.lost[self.topic.name] += seq - last - 1
        elif seq <= last:
            self.node.out_of_order[self.topic.name] += 1
            return
        self.last[key] = seq


_KEY_IDS: dict[tuple[str, str], tuple[int | None, str | None]] = {}


def _key_ids(topic: Topic, key: str) -> tuple[int | None, str | None]:
    """What ``key`` says of a message of ``topic``, parsed once per key: the sender it names
    (None: the topic names none; -1: the key's is not a number), and the module a command
    must address, as written in the key (None: not a command)."""
    ids = _KEY_IDS.get((topic.name, key))
    if ids is None:
        fields = topic.fields(key)
        sender: int | None = None
        if topic.sender is not None:
            value = fields.get(topic.sender, "")
            sender = int(value) if value.isdecimal() and value.isascii() else -1
        commands = (topic.sender != "module"     # a drive's module is its sender
                    and "target_module" in topic.message.DESCRIPTOR.fields_by_name)
        target = fields.get("module") if commands else None
        ids = (sender, target)
        if len(_KEY_IDS) < MAX_TRACKED_KEYS:
            _KEY_IDS[(topic.name, key)] = ids
    return ids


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
        self.lost: Counter[str] = Counter()           # by topic: numbers skipped on a key
        self.out_of_order: Counter[str] = Counter()   # by topic: a number not above the last
        self._seq: dict[str, int] = {}
        self._keys: dict[tuple[object, ...], str] = {}   # (topic, ids given) -> key: formatted once
        self._guarded: list[str] = []
        self._own: dict[str, _Recent] = {}   # key -> hashes of recent own payloads
        self._is_own: dict[str, bool] = {}
        self._inbox: queue.SimpleQueue[tuple[Callable[..., None], tuple[Any, ...]]] = (
            queue.SimpleQueue()
        )

    # -- sending ------------------------------------------------------------
    def publish(self, topic: Topic, msg: Message, **ids: int | str) -> None:
        """Fill ``msg.header`` (schema, stamp, source, sequence) and send it."""
        names = (topic.name, topic.path, *ids.items())
        key = self._keys.get(names)
        if key is None:
            key = topic.key(self.robot, **{"src": self.src, **ids})
            if len(self._keys) < MAX_TRACKED_KEYS:
                self._keys[names] = key
        seq = self._seq.get(key, 0)
        self._seq[key] = seq + 1
        header = msg.header
        header.schema = SCHEMA_VERSION
        header.stamp_ns = self.stamp_ns
        header.src = self.src
        header.seq = seq
        payload = msg.SerializeToString()
        if self._own_key(key):
            recent = self._own.get(key)
            if recent is None:
                recent = self._own[key] = _Recent()
            recent.add(hash(payload))
        self.transport.publish(key, payload)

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
        see = _Sequence(self, topic).see
        verbatim = self.transport.verbatim

        def on_sample(key: str, payload: bytes) -> None:
            try:
                msg = decode(topic, payload)
            except MalformedMessage as err:
                self.drop(err.topic, err.reason, key)
                return
            header = msg.header
            sender, target = _key_ids(topic, key)
            if (sender is not None and sender != header.src) or target is not None:
                problem = self._key_problem(topic, key, msg)
                if problem:
                    self.drop(topic.name, problem, key)
                    return
            if verbatim(key):
                if self._own_key(key) and not self._sent(key, payload):
                    return      # counted by the guard (guard_own)
                see(key, header.seq)
            if self.inline:
                handler(msg, key)
            else:
                self._inbox.put((handler, (msg, key)))

        return self.transport.subscribe(keyexpr or topic.keyexpr(self.robot), on_sample)

    @staticmethod
    def _key_problem(topic: Topic, key: str, msg: Message) -> str | None:
        """Whether ``key`` and the message agree on who sent it and whom it is for."""
        sender, target = _key_ids(topic, key)
        if sender is not None:
            if sender < 0:
                return f"malformed key: no sender module in {key}"
            if sender != msg.header.src:
                return f"forged sender: the header says {msg.header.src}, the key {sender}"
        if target is not None and target != str(msg.target_module):
            return f"misaddressed: the key names module {target}, the message {msg.target_module}"
        return None

    def guard_own(self, *keyexprs: str) -> None:
        """Watch the keys only this node sends on: count what arrives there that it did not
        send (``(topic, "impersonated")``); its own subscriptions never see such a message."""
        self._guarded.extend(keyexprs)
        self._is_own.clear()
        for keyexpr in keyexprs:   # its own publications need not come back to be recognised
            self.transport.subscribe_others(keyexpr, self._on_own)

    def _own_key(self, key: str) -> bool:
        own = self._is_own.get(key)
        if own is None:
            own = any(keyexpr_matches(k, key) for k in self._guarded)
            if len(self._is_own) < MAX_TRACKED_KEYS:
                self._is_own[key] = own
        return own

    def _sent(self, key: str, payload: bytes) -> bool:
        return hash(payload) in self._own.get(key, ())

    def _on_own(self, key: str, payload: bytes) -> None:
        if not self.transport.verbatim(key) or self._sent(key, payload):
            return
        topic = topic_of_key(key)
        self.drop(topic.name if topic else "unknown", f"impersonated: a message on {key}, "
                  f"this node's own key, that it did not send", key)

    def subscribe_raw(self, keyexpr: str, handler: SampleCallback) -> Handle:
        """Deliver undecoded samples (the recorder needs the exact bytes)."""
        if self.inline:     # straight from the transport: no wrapper call per sample
            return self.transport.subscribe(keyexpr, handler)
        return self.transport.subscribe(keyexpr, lambda k, p: self._dispatch(handler, k, p))

    def watch(self, keyexpr: str, handler: TokenCallback) -> Handle:
        if self.inline:
            return self.transport.watch_tokens(keyexpr, handler)
        return self.transport.watch_tokens(keyexpr, lambda k, a: self._dispatch(handler, k, a))

    def token(self, key: str) -> Handle:
        return self.transport.declare_token(key)

    def drop(self, topic: str, reason: str, key: str = "") -> None:
        """Count a malformed or refused message; log the first of each kind."""
        kind = reason.split(" ", 1)[0].rstrip(":") if reason else "?"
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
