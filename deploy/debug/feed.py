"""A transport that plays recorded samples to one process, in lockstep, and keeps what it sends.

``rerun`` runs a module over this instead of Zenoh, python-can or the local
hub: :meth:`RecordedTransport.feed` hands a recorded sample to every
subscription it matches, synchronously, so the process handles its inputs
in exactly the log's order; whatever the process publishes is kept in
:attr:`RecordedTransport.sent` and, as on every real backend, delivered to
its own matching subscriptions too. It does not care which transport carried
the robot bus when the log was made: it only sees keys and bytes. A log
whose robot bus was CAN (``framed``) differs in one way: a CAN controller
hears its own frames back off the bus, so the module's own robot-bus
messages are not looped back here (the recorded ones are fed, as the bus
gave them), and :meth:`frames_sent` counts the frames they take.
"""

from __future__ import annotations

from collections.abc import Iterable

from bus.can.codec import FrameEncoder
from bus.catalogue import topic_of_key
from bus.transport import (CallbackHandle, Handle, SampleCallback, TokenCallback, Transport,
                           keyexpr_matches)


class RecordedTransport(Transport):
    """Feeds recorded samples; ``tokens`` are the liveliness tokens alive at the start."""

    backend = "recorded"

    def __init__(self, tokens: Iterable[str] = (), framed: bool = False, fd: bool = False
                 ) -> None:
        self.tokens = list(tokens)
        self.framed = framed
        self._encoder = FrameEncoder(fd=fd) if framed else None
        self._frames = 0
        self.sent: list[tuple[str, bytes]] = []
        self._subs: dict[int, tuple[str, SampleCallback]] = {}
        self._watchers: list[tuple[str, TokenCallback]] = []
        self._routes: dict[str, list[SampleCallback]] = {}
        self._next = 0
        self.closed = False

    def _targets(self, key: str) -> list[SampleCallback]:
        targets = self._routes.get(key)
        if targets is None:
            targets = self._routes[key] = [cb for expr, cb in self._subs.values()
                                           if keyexpr_matches(expr, key)]
        return targets

    def wants(self, key: str) -> bool:
        """Whether any subscription of the process takes ``key``."""
        return bool(self._targets(key))

    def feed(self, key: str, payload: bytes) -> None:
        """Deliver one recorded sample now, to every matching subscription."""
        for callback in self._targets(key):
            callback(key, payload)

    def publish(self, key: str, payload: bytes) -> None:
        payload = bytes(payload)
        self.sent.append((key, payload))
        topic = topic_of_key(key)
        if self._encoder is not None and topic is not None and topic.can is not None:
            self._frames += len(self._encoder.encode(topic, topic.message.FromString(payload)))
            return
        self.feed(key, payload)

    def verbatim(self, key: str) -> bool:
        """A framed log's robot bus was rebuilt from frames, and its own messages are fed."""
        topic = topic_of_key(key)
        return not (self.framed and topic is not None and topic.can is not None)

    def frames_sent(self) -> int:
        """CAN frames the robot-bus messages sent so far took (``Drive.bus_frames`` counts them)."""
        return self._frames

    def subscribe(self, keyexpr: str, callback: SampleCallback) -> Handle:
        sid, self._next = self._next, self._next + 1
        self._subs[sid] = (keyexpr, callback)
        self._routes.clear()

        def drop() -> None:
            self._subs.pop(sid, None)
            self._routes.clear()

        return CallbackHandle(drop)

    def declare_token(self, key: str) -> Handle:
        return CallbackHandle(lambda: None)

    def watch_tokens(self, keyexpr: str, callback: TokenCallback) -> Handle:
        for key in self.tokens:
            if keyexpr_matches(keyexpr, key):
                callback(key, True)
        entry = (keyexpr, callback)
        self._watchers.append(entry)
        return CallbackHandle(lambda: self._watchers.remove(entry))

    def token_event(self, key: str, alive: bool) -> None:
        """A recorded liveliness change: tell every watcher of ``key``."""
        for keyexpr, callback in list(self._watchers):
            if keyexpr_matches(keyexpr, key):
                callback(key, alive)

    def close(self) -> None:
        self.closed = True
        self._subs.clear()
        self._routes.clear()
        self._watchers.clear()
