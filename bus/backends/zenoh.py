"""The Zenoh backend (zenoh-python 1.x).

Publishers block on congestion instead of dropping (Zenoh's default for puts
is to drop), because lockstep counts on every message arriving. Callbacks
run directly on the receive thread, so a session sees its samples in the
order they came over the link. Every
publication uses one priority, so that a single router forwards them in the
order they were sent: lockstep reproducibility relies on that FIFO order
(docs/architecture.md, "Time").
"""

from __future__ import annotations

import threading
from typing import Any

import zenoh

from bus.errors import TransportError
from bus.transport import Handle, SampleCallback, TokenCallback, Transport
from bus.zenoh_config import ZenohSettings, build_config

_log_initialised = False
FLUSH_KEY = "polybot/@flush"   # queried by flush(); nobody answers it


class _ZenohHandle(Handle):
    def __init__(self, entity: Any) -> None:
        self._entity: Any = entity

    def undeclare(self) -> None:
        if self._entity is not None:
            entity, self._entity = self._entity, None
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass  # the session is already closed


def _direct(fn: Any) -> zenoh.handlers.Callback:
    """Run ``fn`` on the link's receive thread, in arrival order.

    zenoh-python's default ("indirect") callbacks each get a thread of their
    own, so two subscriptions of one session can see their samples out of
    the order they arrived in; lockstep reproducibility needs that order.
    """
    return zenoh.handlers.Callback(fn, indirect=False)


class ZenohTransport(Transport):
    """A Zenoh session behind the :class:`~bus.transport.Transport` interface."""

    backend = "zenoh"

    def __init__(self, settings: ZenohSettings | None = None, **kwargs: Any) -> None:
        global _log_initialised
        if not _log_initialised:
            zenoh.init_log_from_env_or("error")
            _log_initialised = True
        self.settings = settings or ZenohSettings(**kwargs)
        try:
            self._session = zenoh.open(build_config(self.settings))
        except zenoh.ZError as err:
            raise TransportError(
                f"could not open a Zenoh session ({str(err).splitlines()[0]}); "
                "check the endpoints (is the router running, is the port free?)"
            ) from None
        self._publishers: dict[str, Any] = {}
        self._handles: list[Handle] = []
        self._lock = threading.Lock()
        self._closed = False

    @property
    def session(self) -> Any:
        """The ``zenoh.Session``, for what the Transport contract leaves out (the agent's
        queries, ``deploy/hosts/``); it closes with this transport."""
        self._check_open()
        return self._session

    def _check_open(self) -> None:
        if self._closed:
            raise TransportError("this Zenoh transport is closed; open a new one")

    def publish(self, key: str, payload: bytes) -> None:
        self._check_open()
        publisher = self._publishers.get(key)
        if publisher is None:
            with self._lock:
                publisher = self._publishers.get(key)
                if publisher is None:
                    publisher = self._session.declare_publisher(
                        key,
                        congestion_control=zenoh.CongestionControl.BLOCK,
                        reliability=zenoh.Reliability.RELIABLE,
                        express=False,
                    )
                    self._publishers[key] = publisher
        publisher.put(payload)

    def subscribe(self, keyexpr: str, callback: SampleCallback) -> Handle:
        return self._subscribe(keyexpr, callback, zenoh.Locality.ANY)

    def subscribe_others(self, keyexpr: str, callback: SampleCallback) -> Handle:
        """Samples from other sessions only (Zenoh's ``allowed_origin=REMOTE``)."""
        return self._subscribe(keyexpr, callback, zenoh.Locality.REMOTE)

    def _subscribe(self, keyexpr: str, callback: SampleCallback, origin: zenoh.Locality) -> Handle:
        self._check_open()

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        handle = _ZenohHandle(self._session.declare_subscriber(keyexpr, _direct(on_sample),
                                                               allowed_origin=origin))
        self._handles.append(handle)
        return handle

    def declare_token(self, key: str) -> Handle:
        self._check_open()
        handle = _ZenohHandle(self._session.liveliness().declare_token(key))
        self._handles.append(handle)
        return handle

    def watch_tokens(self, keyexpr: str, callback: TokenCallback) -> Handle:
        self._check_open()

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        sub = self._session.liveliness().declare_subscriber(keyexpr, _direct(on_sample),
                                                            history=True)
        handle = _ZenohHandle(sub)
        self._handles.append(handle)
        return handle

    def flush(self, timeout_s: float = 5.0) -> None:
        """A query follows the puts down the same link: its final reply means the router
        has them (a session closed with puts still queued drops them)."""
        self._check_open()
        for _ in self._session.get(f"{FLUSH_KEY}/{id(self)}", timeout=timeout_s):
            pass

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for handle in reversed(self._handles):
            handle.undeclare()
        for publisher in self._publishers.values():
            try:
                publisher.undeclare()
            except zenoh.ZError:
                pass
        self._handles.clear()
        self._publishers.clear()
        self._session.close()
