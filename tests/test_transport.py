"""Back-to-back tests of every transport backend (python-can style).

One test class runs against each backend through the ``make`` fixture, a
factory of transports that are already connected to each other: for
``local``, several :class:`LocalTransport` on one fresh channel; for
``zenoh``, a router listening on a free loopback port and clients connected
to it (as the launcher and its children are).
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Iterator

import pytest

from bus.errors import TransportError
from bus.transport import Transport, keyexpr_matches, open_transport, registered_backends

pytestmark = pytest.mark.timeout(60)

WAIT_S = 5.0
PROBE = b"__probe__"


# ------------------------------------------------------------------ helpers
def wait_for(predicate: Callable[[], bool], timeout: float = WAIT_S) -> bool:
    """Poll ``predicate`` until it holds or ``timeout`` passes; return whether it held."""
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.002)


class Inbox:
    """A subscription callback that records (key, payload), keeping probes aside."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.items: list[tuple[str, bytes]] = []
        self.probed: set[str] = set()  # keys a probe arrived on

    def __call__(self, key: str, payload: bytes) -> None:
        if payload == PROBE:
            with self._lock:
                self.probed.add(key)
            return
        with self._lock:
            self.items.append((key, payload))

    @property
    def payloads(self) -> list[bytes]:
        with self._lock:
            return [p for _, p in self.items]

    @property
    def keys(self) -> list[str]:
        with self._lock:
            return [k for k, _ in self.items]

    def has(self, payload: bytes) -> bool:
        return payload in self.payloads


class Tokens:
    """A token-watch callback that records events and the current alive set."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.events: list[tuple[str, bool]] = []

    def __call__(self, key: str, alive: bool) -> None:
        with self._lock:
            self.events.append((key, alive))

    def alive(self) -> set[str]:
        state: dict[str, bool] = {}
        with self._lock:
            for key, up in self.events:
                state[key] = up
        return {k for k, up in state.items() if up}

    def seen(self, key: str, alive: bool) -> bool:
        with self._lock:
            return (key, alive) in self.events


def settle(publisher: Transport, key: str, *inboxes: Inbox) -> None:
    """Publish probes on ``key`` until every inbox has one: the routes are in place.

    Subscriptions reach a Zenoh router asynchronously; a test that published
    straight after subscribing could lose its first messages for that reason
    alone. Probes are ignored by :class:`Inbox`.
    """

    def routed() -> bool:
        return all(key in box.probed for box in inboxes)

    deadline = time.monotonic() + WAIT_S
    while not routed():
        assert time.monotonic() < deadline, f"no route for {key} within {WAIT_S} s"
        publisher.publish(key, PROBE)
        wait_for(routed, timeout=0.05)


# ------------------------------------------------------------------ fixture
@pytest.fixture(params=["local", "zenoh", "can"])
def make(request: pytest.FixtureRequest) -> Iterator[Callable[[], Transport]]:
    """A factory of connected transports of one backend; all closed at teardown.

    ``can`` is the routed transport the processes of a CAN run use: its
    robot bus on python-can's ``virtual`` bus, every other key (these tests'
    ``test/...`` keys, tokens) on ``local``. The CAN backend itself carries
    only typed robot-bus messages and no tokens, so its own back-to-back
    class is ``tests/test_can_transport.py``.
    """
    opened: list[Transport] = []
    backend = request.param

    if backend == "can":
        from bus.backends.local import LocalTransport
        from bus.can.routing import robot_bus_on_can
        from bus.can.settings import CanSettings

        channel = f"test-{uuid.uuid4()}"

        def factory() -> Transport:
            transport = robot_bus_on_can(LocalTransport(channel=channel), "t",
                                         CanSettings("virtual", channel), lockstep=False,
                                         name=f"can{len(opened)}")
            opened.append(transport)
            return transport

    elif backend == "local":
        from bus.backends.local import LocalTransport

        channel = f"test-{uuid.uuid4()}"

        def factory() -> Transport:
            transport = LocalTransport(channel=channel)
            opened.append(transport)
            return transport

    else:
        pytest.importorskip("zenoh")
        from bus.backends.zenoh import ZenohTransport
        from bus.zenoh_config import ZenohSettings, free_port, loopback_endpoint

        endpoint = loopback_endpoint(free_port())

        def factory() -> Transport:
            if not opened:
                settings = ZenohSettings(mode="router", listen=(endpoint,))
            else:
                settings = ZenohSettings(mode="client", connect=(endpoint,))
            transport = ZenohTransport(settings)
            opened.append(transport)
            return transport

    try:
        yield factory
    finally:
        for transport in reversed(opened):  # clients first, the router last
            transport.close()


def prefix() -> str:
    """A key prefix of its own for each test."""
    return f"test/{uuid.uuid4().hex[:12]}"


# -------------------------------------------------------------------- tests
class TestBackToBack:
    def test_delivery_between_two_participants(self, make):
        a, b = make(), make()
        key = f"{prefix()}/x"
        at_b = Inbox()
        b.subscribe(key, at_b)
        settle(a, key, at_b)

        a.publish(key, b"hello")
        assert wait_for(lambda: at_b.has(b"hello"))
        assert at_b.items == [(key, b"hello")]

    def test_delivery_both_ways(self, make):
        a, b = make(), make()
        p = prefix()
        at_a, at_b = Inbox(), Inbox()
        a.subscribe(f"{p}/to_a", at_a)
        b.subscribe(f"{p}/to_b", at_b)
        settle(b, f"{p}/to_a", at_a)
        settle(a, f"{p}/to_b", at_b)

        a.publish(f"{p}/to_b", b"from a")
        b.publish(f"{p}/to_a", b"from b")
        assert wait_for(lambda: at_a.has(b"from b") and at_b.has(b"from a"))
        assert at_a.payloads == [b"from b"]
        assert at_b.payloads == [b"from a"]

    def test_self_delivery(self, make):
        a = make()
        make()  # a second participant on the network, unsubscribed
        key = f"{prefix()}/self"
        mine = Inbox()
        a.subscribe(key, mine)

        a.publish(key, b"me")
        assert wait_for(lambda: mine.has(b"me"))
        assert mine.items == [(key, b"me")]

    def test_subscribe_others_skips_own_publications(self, make):
        a, b = make(), make()
        key = f"{prefix()}/guarded"
        others, everyone = Inbox(), Inbox()
        a.subscribe_others(key, others)
        a.subscribe(key, everyone)
        settle(b, key, others)

        a.publish(key, b"mine")
        b.publish(key, b"theirs")
        assert wait_for(lambda: everyone.has(b"mine") and everyone.has(b"theirs"))
        assert wait_for(lambda: others.has(b"theirs"))
        assert others.payloads == [b"theirs"], "its own publication came back"

    def test_single_and_multi_chunk_wildcards(self, make):
        a, b = make(), make()
        p = prefix()
        one, many = Inbox(), Inbox()
        b.subscribe(f"{p}/a/*", one)
        b.subscribe(f"{p}/a/**", many)
        settle(a, f"{p}/a/probe", one, many)

        for key in (f"{p}/a", f"{p}/a/b", f"{p}/a/b/c", f"{p}/other/b"):
            a.publish(key, key.encode())
        a.publish(f"{p}/a/end", b"end")  # after everything else from this publisher
        assert wait_for(lambda: one.has(b"end") and many.has(b"end"))

        assert one.keys == [f"{p}/a/b", f"{p}/a/end"]
        assert many.keys == [f"{p}/a", f"{p}/a/b", f"{p}/a/b/c", f"{p}/a/end"]

    def test_per_publisher_order_of_200_messages(self, make):
        a, b = make(), make()
        p = prefix()
        remote, mine = Inbox(), Inbox()
        b.subscribe(f"{p}/*", remote)
        a.subscribe(f"{p}/*", mine)
        settle(a, f"{p}/x", remote, mine)

        sent = [str(i).encode() for i in range(200)]
        for i, payload in enumerate(sent):
            a.publish(f"{p}/{'xy'[i % 2]}", payload)  # two keys, one publisher
        assert wait_for(lambda: len(remote.items) >= 200 and len(mine.items) >= 200)

        assert remote.payloads == sent
        assert mine.payloads == sent
        assert remote.keys[:4] == [f"{p}/x", f"{p}/y", f"{p}/x", f"{p}/y"]

    def test_no_delivery_after_undeclare(self, make):
        a, b = make(), make()
        key = f"{prefix()}/u"
        gone, control = Inbox(), Inbox()
        handle = b.subscribe(key, gone)
        b.subscribe(key, control)
        settle(a, key, gone, control)

        a.publish(key, b"before")
        assert wait_for(lambda: gone.has(b"before") and control.has(b"before"))
        handle.undeclare()
        handle.undeclare()  # twice is harmless
        a.publish(key, b"after")
        assert wait_for(lambda: control.has(b"after"))

        assert gone.payloads == [b"before"]
        assert control.payloads == [b"before", b"after"]

    def test_token_seen_by_watchers_started_before_and_after(self, make):
        owner, early_host, late_host = make(), make(), make()
        p = prefix()
        early, late = Tokens(), Tokens()
        early_host.watch_tokens(f"{p}/live/**", early)

        owner.declare_token(f"{p}/live/module/1")
        owner.declare_token(f"{p}/elsewhere/2")  # outside the watched expression
        assert wait_for(lambda: early.seen(f"{p}/live/module/1", True))

        late_host.watch_tokens(f"{p}/live/**", late)  # history: hears of the alive token
        assert wait_for(lambda: late.seen(f"{p}/live/module/1", True))
        assert early.alive() == {f"{p}/live/module/1"}
        assert late.alive() == {f"{p}/live/module/1"}

    def test_token_gone_on_undeclare(self, make):
        owner, watcher_host = make(), make()
        p = prefix()
        watcher = Tokens()
        watcher_host.watch_tokens(f"{p}/live/*", watcher)
        keep = owner.declare_token(f"{p}/live/keep")
        drop = owner.declare_token(f"{p}/live/drop")
        assert wait_for(lambda: watcher.alive() == {f"{p}/live/keep", f"{p}/live/drop"})

        drop.undeclare()
        assert wait_for(lambda: watcher.seen(f"{p}/live/drop", False))
        drop.undeclare()  # twice is harmless
        assert watcher.alive() == {f"{p}/live/keep"}
        keep.undeclare()
        assert wait_for(lambda: watcher.alive() == set())

    def test_token_gone_when_owner_closes(self, make):
        watcher_host, owner = make(), make()
        p = prefix()
        watcher = Tokens()
        watcher_host.watch_tokens(f"{p}/live/**", watcher)
        owner.declare_token(f"{p}/live/a")
        owner.declare_token(f"{p}/live/b")
        assert wait_for(lambda: watcher.alive() == {f"{p}/live/a", f"{p}/live/b"})

        owner.close()
        assert wait_for(lambda: watcher.alive() == set())
        assert watcher.seen(f"{p}/live/a", False) and watcher.seen(f"{p}/live/b", False)

    def test_what_was_sent_before_a_message_reaches_others_before_its_replies(self, make):
        # The lockstep's causal-order rule (docs/architecture.md): a module publishes its
        # robot-bus messages, then its Drive; the physics server answers the Drive with
        # the next tick. Whatever the module sent before the Drive must reach a third
        # participant before that answer does. On zenoh the first transport is the router
        # and every participant a client of it, as in a run. (A reply can overtake the
        # very message it answers at a third party: the router hands one sample to its
        # subscribers one link at a time, and the rule does not need that.)
        make()
        sender, responder, observer_host = make(), make(), make()
        p = prefix()
        data, drive, tick = f"{p}/data", f"{p}/drive", f"{p}/tick"
        heard = Inbox()

        def answer(key: str, payload: bytes) -> None:
            heard(key, payload)
            if payload != PROBE:
                responder.publish(tick, b"tick:" + payload)

        # The responder subscribes before the observer, so that on the local backend
        # its callback runs first for each drive: its answer must still reach the
        # observer after the data sent before that drive.
        responder.subscribe(drive, answer)
        observed = Inbox()
        observer_host.subscribe(data, observed)
        observer_host.subscribe(tick, observed)
        settle(sender, drive, heard)
        settle(sender, data, observed)
        settle(responder, tick, observed)

        rounds = [f"{i}".encode() for i in range(10)]
        for payload in rounds:
            sender.publish(data, b"data:" + payload)
            sender.publish(drive, payload)
        assert wait_for(lambda: len(observed.items) >= 2 * len(rounds))

        seen = observed.payloads
        assert sorted(seen) == sorted([b"data:" + x for x in rounds] + [b"tick:" + x for x in rounds])
        for payload in rounds:
            assert seen.index(b"data:" + payload) < seen.index(b"tick:" + payload), seen
        assert [x for x in seen if x.startswith(b"data:")] == [b"data:" + x for x in rounds]

    def test_close_twice_is_harmless(self, make):
        hub = make()  # stays open (on zenoh: the router the others connect to)
        a = make()
        a.subscribe(f"{prefix()}/x", Inbox())
        handle = a.declare_token(f"{prefix()}/live/x")
        a.close()
        a.close()
        handle.undeclare()  # after close: harmless too
        with make() as b:
            pass
        b.close()
        with pytest.raises(TransportError):
            b.publish(f"{prefix()}/x", b"")
        key = f"{prefix()}/still"
        inbox = Inbox()
        hub.subscribe(key, inbox)
        hub.publish(key, b"ok")  # the others closing left it working
        assert wait_for(lambda: inbox.has(b"ok"))

    def test_closed_transport_raises(self, make):
        a = make()
        a.close()
        key = f"{prefix()}/x"
        with pytest.raises(TransportError, match="closed"):
            a.publish(key, b"x")
        with pytest.raises(TransportError, match="closed"):
            a.subscribe(key, Inbox())
        with pytest.raises(TransportError, match="closed"):
            a.declare_token(key)
        with pytest.raises(TransportError, match="closed"):
            a.watch_tokens(key, Tokens())


# ------------------------------------------------------------ registry, keys
def test_unknown_backend_names_the_choices():
    with pytest.raises(TransportError) as info:
        open_transport("nope")
    message = str(info.value)
    assert "'nope'" in message
    for name in registered_backends():
        assert name in message
    assert {"local", "zenoh", "can"} <= set(registered_backends())


def test_open_transport_local_by_name():
    channel = f"test-{uuid.uuid4()}"
    with open_transport("local", channel=channel) as a, open_transport("local", channel=channel) as b:
        assert a.backend == "local"
        inbox = Inbox()
        b.subscribe("k", inbox)
        a.publish("k", b"v")
        assert inbox.items == [("k", b"v")]  # the local backend delivers synchronously


@pytest.mark.parametrize(
    ("keyexpr", "key", "expected"),
    [
        ("a/b", "a/b", True),
        ("a/b", "a/bc", False),
        ("a/b", "a/b/c", False),
        ("a/b/c", "a/b", False),
        ("a/*", "a/b", True),
        ("a/*", "a", False),
        ("a/*", "a/b/c", False),
        ("*/b", "a/b", True),
        ("a/*/c", "a/b/c", True),
        ("a/*/c", "a/c", False),
        ("a/**", "a", True),
        ("a/**", "a/b", True),
        ("a/**", "a/b/c/d", True),
        ("a/**", "b/a", False),
        ("**", "x", True),
        ("**", "x/y/z", True),
        ("a/**/c", "a/c", True),
        ("a/**/c", "a/b/c", True),
        ("a/**/c", "a/b/d/c", True),
        ("a/**/c", "a/b/d", False),
        ("**/c", "a/b/c", True),
        ("**/c", "a/b/c/d", False),
        ("polybot/*/bus/joint_state/*", "polybot/grow/bus/joint_state/3", True),
        ("polybot/*/bus/joint_state/*", "polybot/grow/bus/joint_cmd/3", False),
        ("polybot/*/bus/mission", "polybot/grow/bus/mission", True),
    ],
)
def test_keyexpr_matches(keyexpr, key, expected):
    assert keyexpr_matches(keyexpr, key) is expected
