"""One transport ABC; backends registered by name and imported lazily.

Modelled on python-can's ``BusABC``: a backend lives in its own module under
``bus/backends/`` and is only imported when somebody opens it, so a machine
without Zenoh can still run the ``local`` backend.

Semantics every backend keeps (tests/test_transport.py runs one test class
against each):

* ``publish`` is reliable and, per publisher, in order; it never drops
  (congestion blocks instead).
* a subscription sees every later publication whose key matches its key
  expression (``*`` is one chunk, ``**`` zero or more), including the
  subscriber's own publications; one made with ``subscribe_others`` skips
  them where the backend can tell (``local``, ``zenoh``).
* callbacks may run on a transport thread; they must be quick and may publish.
* a liveliness token is visible to watchers until it is undeclared or its
  owner's transport closes; a watcher first hears of the tokens alive when it
  starts.
* ``flush`` returns once what was published has left the participant, so a
  transport closed right after it loses nothing.
"""

from __future__ import annotations

import importlib
import threading
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from typing import Any, ClassVar

from bus.errors import TransportError

SampleCallback = Callable[[str, bytes], None]
"""Called with (key, payload) for each matching publication."""

TokenCallback = Callable[[str, bool], None]
"""Called with (token key, alive) when a token appears or goes."""


class Handle(ABC):
    """Something a transport declared (a subscription, a token); undeclare to end it."""

    @abstractmethod
    def undeclare(self) -> None:
        """End the declaration; calling it twice is harmless."""


class CallbackHandle(Handle):
    """A handle whose undeclare runs one callback, once."""

    def __init__(self, undeclare: Callable[[], None]) -> None:
        self._undeclare: Callable[[], None] | None = undeclare

    def undeclare(self) -> None:
        if self._undeclare is not None:
            undeclare, self._undeclare = self._undeclare, None
            undeclare()


class DeliveryFifo:
    """Runs posted deliveries one at a time, in the order they were posted.

    A delivery that publishes (a callback answering from inside a callback)
    queues the new delivery behind the ones already waiting instead of running
    it nested, so every receiver sees causes before their effects.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._fifo: deque[Callable[[], None]] = deque()
        self._draining = False

    def post(self, event: Callable[[], None]) -> None:
        with self._lock:
            self._fifo.append(event)
            if self._draining:
                return
            self._draining = True
        try:
            while True:
                with self._lock:
                    if not self._fifo:
                        self._draining = False
                        return
                    event = self._fifo.popleft()
                event()
        except BaseException:
            with self._lock:
                self._draining = False
            raise


class Transport(ABC):
    """A publish/subscribe transport with liveliness tokens."""

    backend: ClassVar[str] = ""

    @abstractmethod
    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` under ``key`` (a concrete key, no wildcards)."""

    @abstractmethod
    def subscribe(self, keyexpr: str, callback: SampleCallback) -> Handle:
        """Call ``callback(key, payload)`` for every publication matching ``keyexpr``."""

    def subscribe_others(self, keyexpr: str, callback: SampleCallback) -> Handle:
        """Like :meth:`subscribe`, without this participant's own publications where the
        backend can tell them apart; this default cannot, so it delivers them too (a caller
        that must not count its own recognises them itself, as ``Node.guard_own`` does)."""
        return self.subscribe(keyexpr, callback)

    @abstractmethod
    def declare_token(self, key: str) -> Handle:
        """Announce that this participant is alive under ``key``."""

    @abstractmethod
    def watch_tokens(self, keyexpr: str, callback: TokenCallback) -> Handle:
        """Report tokens matching ``keyexpr`` as they appear (True) and go (False)."""

    def flush(self, timeout_s: float = 5.0) -> None:
        """Return once what this participant published has left it (up to ``timeout_s``).

        Backends that deliver synchronously (``local``) have nothing to wait for.
        """

    @abstractmethod
    def close(self) -> None:
        """Undeclare everything and release the transport. Idempotent."""

    def verbatim(self, key: str) -> bool:
        """Whether publications on ``key`` arrive byte for byte as sent, with their sender's
        numbering: receivers then check sequence numbers and recognise their own messages.

        A framed robot bus (CAN) rebuilds each message from its frames (the
        sequence number shortened or absent), so it is not.
        """
        return True

    def frames_sent(self) -> int:
        """Frames this participant put on a framed robot bus (CAN) so far; 0 if none frames it.

        Lockstep over CAN counts them (``bus/can/lockstep.py``).
        """
        return 0

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_BACKENDS: dict[str, str] = {
    "local": "bus.backends.local:LocalTransport",
    "zenoh": "bus.backends.zenoh:ZenohTransport",
    "can": "bus.backends.can:CanTransport",
}


def registered_backends() -> list[str]:
    """Names that :func:`open_transport` accepts."""
    return sorted(_BACKENDS)


def register_backend(name: str, target: str) -> None:
    """Register a backend as ``"package.module:ClassName"``, imported on first use."""
    _BACKENDS[name] = target


def open_transport(name: str, **options: Any) -> Transport:
    """Open the backend registered as ``name`` with backend-specific ``options``."""
    try:
        target = _BACKENDS[name]
    except KeyError:
        choices = ", ".join(registered_backends())
        raise TransportError(f"unknown transport {name!r}; choose one of: {choices}") from None
    module_name, _, class_name = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise TransportError(
            f"transport {name!r} needs a package that is not installed ({err.name}); "
            f"run `make demo` or `pip install -e .` to install it"
        ) from err
    cls = getattr(module, class_name)
    return cls(**options)


def keyexpr_matches(keyexpr: str, key: str) -> bool:
    """Zenoh key-expression matching: ``*`` is one chunk, ``**`` zero or more."""
    return _match(keyexpr.split("/"), key.split("/"))


def _match(pattern: list[str], chunks: list[str]) -> bool:
    if not pattern:
        return not chunks
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_match(rest, chunks[i:]) for i in range(len(chunks) + 1))
    if not chunks:
        return False
    if head == "*" or head == chunks[0]:
        return _match(rest, chunks[1:])
    return False


def keyexprs_intersect(a: str, b: str) -> bool:
    """Whether some concrete key matches both key expressions."""
    return _meet(a.split("/"), b.split("/"))


def _meet(a: list[str], b: list[str]) -> bool:
    if not a or not b:
        return all(x == "**" for x in a + b)
    if a[0] == "**":
        return _meet(a[1:], b) or _meet(a, b[1:])
    if b[0] == "**":
        return _meet(a, b[1:]) or _meet(a[1:], b)
    if a[0] == "*" or b[0] == "*" or a[0] == b[0]:
        return _meet(a[1:], b[1:])
    return False
