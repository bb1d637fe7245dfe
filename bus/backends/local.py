"""The in-process backend: a hub per channel name, like python-can's ``virtual``.

Every transport opened on the same ``channel`` in one process shares a hub.
Publications and token events go through one FIFO; whichever thread finds the
FIFO idle drains it and runs the callbacks, so delivery never recurses, keeps
causal order (a reply published from a callback lands after what caused it)
and, in a single-threaded run, is fully deterministic.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable
from typing import ClassVar

from bus.errors import TransportError
from bus.transport import (CallbackHandle, DeliveryFifo, Handle, SampleCallback, TokenCallback,
                           Transport, keyexpr_matches)


class LocalHub:
    """The shared medium of one local channel."""

    _hubs: ClassVar[dict[str, LocalHub]] = {}
    _hubs_lock: ClassVar[threading.Lock] = threading.Lock()

    @classmethod
    def named(cls, channel: str) -> LocalHub:
        with cls._hubs_lock:
            hub = cls._hubs.get(channel)
            if hub is None:
                hub = cls._hubs[channel] = LocalHub()
            return hub

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._ids = itertools.count()
        self._subs: dict[int, tuple[str, SampleCallback, object]] = {}   # expr, callback, deaf to
        self._watchers: dict[int, tuple[str, TokenCallback]] = {}
        self._tokens: dict[str, int] = {}
        # (key, sender) -> the callbacks a publication reaches; cleared when subscriptions change
        self._route_cache: dict[tuple[str, object], list[SampleCallback]] = {}
        self._post = DeliveryFifo().post

    # -- delivery ---------------------------------------------------------
    def publish(self, key: str, payload: bytes, sender: object = None) -> None:
        """Deliver to every matching subscription but those deaf to ``sender``."""
        with self._lock:
            targets = self._route_cache.get((key, sender))
            if targets is None:
                targets = [cb for expr, cb, deaf in self._subs.values()
                           if keyexpr_matches(expr, key) and (deaf is None or deaf is not sender)]
                self._route_cache[(key, sender)] = targets

        def deliver() -> None:
            for callback in targets:
                callback(key, payload)

        self._post(deliver)

    def subscribe(self, keyexpr: str, callback: SampleCallback, deaf_to: object = None) -> int:
        """Subscribe; publications whose ``sender`` is ``deaf_to`` (if given) are skipped."""
        with self._lock:
            sid = next(self._ids)
            self._subs[sid] = (keyexpr, callback, deaf_to)
            self._route_cache.clear()
            return sid

    def unsubscribe(self, sid: int) -> None:
        with self._lock:
            if self._subs.pop(sid, None) is not None:
                self._route_cache.clear()

    # -- liveliness -------------------------------------------------------
    def _notify(self, key: str, alive: bool) -> None:
        with self._lock:
            watchers = [cb for expr, cb in self._watchers.values() if keyexpr_matches(expr, key)]
        self._post(lambda: [cb(key, alive) for cb in watchers])

    def add_token(self, key: str) -> None:
        with self._lock:
            self._tokens[key] = self._tokens.get(key, 0) + 1
            first = self._tokens[key] == 1
        if first:
            self._notify(key, True)

    def drop_token(self, key: str) -> None:
        with self._lock:
            count = self._tokens.get(key, 0) - 1
            if count > 0:
                self._tokens[key] = count
                return
            self._tokens.pop(key, None)
        self._notify(key, False)

    def watch(self, keyexpr: str, callback: TokenCallback) -> int:
        with self._lock:
            wid = next(self._ids)
            self._watchers[wid] = (keyexpr, callback)
            alive = [k for k in self._tokens if keyexpr_matches(keyexpr, k)]
        for key in alive:
            self._post(lambda key=key: callback(key, True))
        return wid

    def unwatch(self, wid: int) -> None:
        with self._lock:
            self._watchers.pop(wid, None)


class LocalTransport(Transport):
    """In-process transport; the same semantics as the networked backends."""

    backend = "local"

    def __init__(self, channel: str = "default") -> None:
        self._hub = LocalHub.named(channel)
        self._handles: list[Handle] = []
        self._closed = False

    def _check_open(self) -> None:
        if self._closed:
            raise TransportError("this local transport is closed; open a new one")

    def _keep(self, undeclare: Callable[[], None]) -> Handle:
        handle = CallbackHandle(undeclare)
        self._handles.append(handle)
        return handle

    def publish(self, key: str, payload: bytes) -> None:
        self._check_open()
        self._hub.publish(key, bytes(payload), self)

    def subscribe(self, keyexpr: str, callback: SampleCallback) -> Handle:
        self._check_open()
        sid = self._hub.subscribe(keyexpr, callback)
        return self._keep(lambda: self._hub.unsubscribe(sid))

    def subscribe_others(self, keyexpr: str, callback: SampleCallback) -> Handle:
        """Publications of other transports only (this one's are skipped in the hub)."""
        self._check_open()
        sid = self._hub.subscribe(keyexpr, callback, deaf_to=self)
        return self._keep(lambda: self._hub.unsubscribe(sid))

    def declare_token(self, key: str) -> Handle:
        self._check_open()
        self._hub.add_token(key)
        return self._keep(lambda: self._hub.drop_token(key))

    def watch_tokens(self, keyexpr: str, callback: TokenCallback) -> Handle:
        self._check_open()
        wid = self._hub.watch(keyexpr, callback)
        return self._keep(lambda: self._hub.unwatch(wid))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for handle in reversed(self._handles):
            handle.undeclare()
        self._handles.clear()
