"""The CAN backend back to back, against every python-can interface it runs on here.

The CAN backend carries only the catalogue's robot-bus topics, as typed
messages, and no liveliness tokens; so it gets this class of its own rather
than ``tests/test_transport.py``'s, whose tests send arbitrary bytes on
arbitrary keys (that file runs its class over the routed ``can`` transport,
whose other planes ride on ``local``). Interfaces: python-can's ``virtual``
(in-process), this project's ``emulated`` (bit timing, arbitration),
python-can-remote (a server on 127.0.0.1, as the launcher runs it) and
``socketcan`` on ``vcan0`` (skipped where the kernel has none; docs/can.md
says how to make one).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import can
import pytest

from bus.backends.can import CanTransport
from bus.can.bits import frame_bits
from bus.can.identifier import FrameId
from bus.can.settings import CanSettings
from bus.catalogue import CAN_FRAME, JOINT_COMMAND, JOINT_STATE, LATCH_COMMAND, MISSION, SLOT_SYNC
from bus.errors import TransportError
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from bus.zenoh_config import reserve_port
from tests.test_transport import wait_for

pytestmark = pytest.mark.timeout(60)
ROBOT = "t"


class Inbox:
    def __init__(self) -> None:
        self.items: list[tuple[str, object]] = []

    def __call__(self, msg, key: str) -> None:
        self.items.append((key, msg))

    @property
    def keys(self) -> list[str]:
        return [k for k, _ in self.items]


def _has_vcan() -> bool:
    return os.path.exists("/sys/class/net/vcan0")


@contextmanager
def can_server(held: socket.socket, *args: str) -> Iterator[None]:
    """``python -m bus.can.server`` on the port ``held`` keeps, until it listens there."""
    server = subprocess.Popen([sys.executable, "-m", "bus.can.server", *args],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert "listening on" in server.stdout.readline()   # it bound the held port
        held.close()
        yield
    finally:
        held.close()
        server.terminate()
        server.wait(timeout=10)


@pytest.fixture
def remote_server() -> Iterator[str]:
    """A python-can-remote server on 127.0.0.1 (one a test: every test leaves no process)."""
    held = reserve_port()     # no test running beside this one takes it while the server starts
    port = held.getsockname()[1]
    with can_server(held, "--port", str(port)):
        yield f"ws://127.0.0.1:{port}/"


def test_the_runs_can_server_port_is_held_so_no_one_else_takes_it_while_it_starts() -> None:
    """A port only probed as free was once taken by another process (a router of a test
    beside it, most likely) while the CAN server started; the run's bridge then talked to
    whatever had it."""
    from deploy.can_run import plan_bus, server_spec

    spec, settings, held = server_spec(plan_bus(CanSettings(), multiprocess=True), "t")
    port = held.getsockname()[1]
    with held, socket.socket() as stranger:
        with pytest.raises(OSError):
            stranger.bind(("127.0.0.1", port))
        with can_server(held, *spec.args):
            assert settings.channel == f"ws://127.0.0.1:{port}/" and spec.args[:2] == (
                "--port", str(port))
            bus = can.Bus(interface="remote", channel=settings.channel)
            bus.shutdown()


@pytest.fixture(params=["virtual", "emulated", "remote", "socketcan"])
def make(request: pytest.FixtureRequest) -> Iterator[Callable[..., Node]]:
    """A factory of nodes, each on its own CAN controller of one shared bus."""
    interface = request.param
    if interface == "socketcan" and not _has_vcan():
        pytest.skip("no vcan0 (SocketCAN) in this kernel; see docs/can.md to run these on Linux")
    channel = {"virtual": uuid.uuid4().hex, "emulated": uuid.uuid4().hex,
               "socketcan": "vcan0"}.get(interface)
    if interface == "remote":
        channel = request.getfixturevalue("remote_server")
    settings = CanSettings(interface, channel)
    opened: list[Node] = []

    def factory(src: int = 1, **kwargs) -> Node:
        node = Node(CanTransport(ROBOT, settings, name=f"n{src}", **kwargs), ROBOT, src)
        opened.append(node)
        return node

    try:
        yield factory
    finally:
        for node in opened:
            node.close()


def _state(i: int) -> pb.JointState:
    return pb.JointState(angle_rad=i * 1e-3, velocity_rad_s=0.5, target_rad=-0.25, flags=1)


class TestCanBackToBack:
    def test_delivery_between_two_participants(self, make):
        a, b = make(3), make(1)
        inbox = Inbox()
        b.subscribe(JOINT_STATE, inbox)
        a.publish(JOINT_STATE, _state(100), module=3)
        assert wait_for(lambda: inbox.items)
        key, msg = inbox.items[0]
        assert key == JOINT_STATE.key(ROBOT, src=3)
        assert msg.header.src == 3 and msg.angle_rad == pytest.approx(0.1, abs=1e-4)
        assert msg.target_rad == pytest.approx(-0.25, abs=1e-4) and msg.flags == 1

    def test_delivery_both_ways_with_destinations(self, make):
        a, b = make(1), make(4)
        at_a, at_b = Inbox(), Inbox()
        a.subscribe(JOINT_STATE, at_a)
        b.subscribe(JOINT_COMMAND, at_b, JOINT_COMMAND.keyexpr(ROBOT, module=4))
        a.publish(JOINT_COMMAND, pb.JointCommand(target_module=4, epoch=2, angle_rad=0.5), module=4)
        a.publish(JOINT_COMMAND, pb.JointCommand(target_module=5, epoch=2, angle_rad=0.5), module=5)
        b.publish(JOINT_STATE, _state(7), module=4)
        assert wait_for(lambda: at_a.items and at_b.items)
        time.sleep(0.2)
        assert at_b.keys == [JOINT_COMMAND.key(ROBOT, src=1, module=4)]   # not module 5's
        assert at_b.items[0][1].epoch == 2 and at_a.items[0][1].header.src == 4

    def test_self_delivery(self, make):
        a = make(2)
        make(9)   # a second controller on the bus, unsubscribed
        mine = Inbox()
        a.subscribe(MISSION, mine)
        a.publish(MISSION, pb.MissionStatus(epoch=1, state=pb.MISSION_RUNNING, detail=3))
        assert wait_for(lambda: mine.items)
        assert mine.items[0][1].detail == 3 and mine.items[0][1].header.src == 2

    def test_single_and_multi_chunk_wildcards(self, make):
        a, b = make(3), make(1)
        one, many = Inbox(), Inbox()
        b.subscribe(JOINT_STATE, one, f"polybot/{ROBOT}/bus/joint_state/*")
        b.node_all = b.transport.subscribe(f"polybot/{ROBOT}/bus/**",
                                           lambda k, p: many.items.append((k, p)))
        a.publish(JOINT_STATE, _state(1), module=3)
        a.publish(MISSION, pb.MissionStatus(epoch=1, state=pb.MISSION_RUNNING))
        assert wait_for(lambda: len(many.items) >= 2)
        time.sleep(0.1)
        assert one.keys == [JOINT_STATE.key(ROBOT, src=3)]
        assert sorted(many.keys) == sorted([JOINT_STATE.key(ROBOT, src=3), MISSION.key(ROBOT, src=3)])

    def test_per_publisher_order_of_200_messages(self, make):
        a, b = make(3), make(1)
        remote, mine = Inbox(), Inbox()
        b.subscribe(JOINT_STATE, remote)
        a.subscribe(JOINT_STATE, mine)
        for i in range(200):
            a.publish(JOINT_STATE, _state(i), module=3)
        assert wait_for(lambda: len(remote.items) >= 200 and len(mine.items) >= 200, 20)
        for box in (remote, mine):
            assert [round(m.angle_rad * 1000) for _, m in box.items] == list(range(200))

    def test_no_delivery_after_undeclare(self, make):
        a, b = make(3), make(1)
        gone, control = Inbox(), Inbox()
        handle = b.subscribe(JOINT_STATE, gone)
        b.subscribe(JOINT_STATE, control)
        a.publish(JOINT_STATE, _state(1), module=3)
        assert wait_for(lambda: gone.items and control.items)
        handle.undeclare()
        handle.undeclare()
        a.publish(JOINT_STATE, _state(2), module=3)
        assert wait_for(lambda: len(control.items) == 2)
        assert len(gone.items) == 1

    def test_publish_from_inside_a_callback_keeps_causal_order(self, make):
        coordinator, joint = make(1), make(4)
        seen = Inbox()

        def obey(msg, key):
            joint.publish(JOINT_STATE, pb.JointState(target_rad=msg.angle_rad), module=4)

        joint.subscribe(JOINT_COMMAND, obey, JOINT_COMMAND.keyexpr(ROBOT, module=4))
        joint.subscribe(JOINT_COMMAND, seen, JOINT_COMMAND.keyexpr(ROBOT, module=4))
        joint.subscribe(JOINT_STATE, seen)
        for i in range(10):
            coordinator.publish(JOINT_COMMAND, pb.JointCommand(target_module=4, epoch=1,
                                                               angle_rad=i * 0.01), module=4)
        assert wait_for(lambda: len(seen.items) >= 20)
        order = [(k.split("/")[3], round(getattr(m, "angle_rad", 0) * 100)
                  + round(getattr(m, "target_rad", 0) * 100)) for k, m in seen.items]
        for i in range(10):   # each command before the state it caused
            assert order.index(("joint_cmd", i)) < order.index(("joint_state", i)), order

    def test_tokens_and_other_planes_stay_off_can(self, make):
        a = make(3)
        with pytest.raises(TransportError, match="liveliness"):
            a.transport.declare_token(f"polybot/{ROBOT}/live/module/3")
        with pytest.raises(TransportError, match="only robot-bus"):
            a.transport.publish(f"polybot/{ROBOT}/hw/senses", b"")
        with pytest.raises(TransportError, match="names sender 4"):
            a.publish(JOINT_STATE, _state(1), src=4)   # module 3 cannot speak for 4

    def test_closed_transport_raises_and_close_twice_is_harmless(self, make):
        a = make(3)
        a.close()
        a.close()
        with pytest.raises(TransportError, match="closed"):
            a.publish(JOINT_STATE, _state(1), module=3)
        with pytest.raises(TransportError, match="closed"):
            a.transport.subscribe("polybot/t/bus/**", lambda k, p: None)

    def test_raw_frames_reach_the_recorder_key(self, make):
        a, b = make(3), make(1)
        raw = []
        b.subscribe(CAN_FRAME, lambda m, k: raw.append(m))
        a.publish(JOINT_STATE, _state(5), module=3)
        assert wait_for(lambda: raw)
        assert FrameId.unpack(raw[0].arbitration_id) == FrameId(JOINT_STATE.can.code, 3)
        assert raw[0].extended and raw[0].rx and len(raw[0].data) == 8


# ------------------------------------------------------------------ faults
def test_bad_frames_are_counted_and_dropped_never_a_crash():
    channel = uuid.uuid4().hex
    node = Node(CanTransport(ROBOT, CanSettings("virtual", channel), name="victim"), ROBOT, 1)
    vandal = can.Bus(interface="virtual", channel=channel)
    try:
        inbox = Inbox()
        node.subscribe(LATCH_COMMAND, inbox)
        good = FrameId(LATCH_COMMAND.can.code, 2, 1).pack()
        payload = bytes([1, 0, 1, 1, 0, 0])   # epoch 1, face 1, open, seq 0
        for msg in (
            can.Message(arbitration_id=FrameId(0xEE, 2).pack(), data=payload),   # unknown id
            can.Message(arbitration_id=good, data=payload[:4]),                 # wrong length
            can.Message(arbitration_id=good, data=bytes([1, 0, 1, 9, 0, 0])),   # bad action
            can.Message(arbitration_id=0x123, is_extended_id=False, data=b"x"),
            can.Message(is_error_frame=True),
            can.Message(arbitration_id=good, data=payload),                     # and a good one
        ):
            vandal.send(msg)
        assert wait_for(lambda: inbox.items)
        dropped = node.transport.dropped
        assert dropped[("can", "unknown")] == 2
        assert dropped[("latch_cmd", "wrong")] == 1 and dropped[("latch_cmd", "out-of-range")] == 1
        assert node.transport.counters["error_frames"] == 1
        assert inbox.items[0][1].action == pb.LATCH_ACTION_OPEN
    finally:
        vandal.shutdown()
        node.close()


# ---------------------------------------------------------------- lockstep
def _tick(tick: int, period_ns: int, sent: dict[int, int]) -> pb.CanTick:
    msg = pb.CanTick(tick=tick, offered_ns=tick * period_ns,
                     sent=[pb.CanSent(module=m, frames=n) for m, n in sorted(sent.items())])
    msg.header.stamp_ns = (tick + 1) * period_ns
    return msg


@pytest.mark.parametrize("interface", ["virtual", "remote"])
def test_lockstep_hands_on_a_tick_in_arbitration_order_at_the_next_tick(interface, request):
    channel = (request.getfixturevalue("remote_server") if interface == "remote"
               else uuid.uuid4().hex)
    settings = CanSettings(interface, channel)
    nodes = [Node(CanTransport(ROBOT, settings, lockstep=True, name=f"n{i}"), ROBOT, i)
             for i in (1, 2, 3)]
    try:
        seen = Inbox()
        nodes[2].transport.subscribe(f"polybot/{ROBOT}/bus/**", lambda k, p: seen.items.append(
            (k, p)))
        nodes[1].publish(JOINT_STATE, _state(1), module=2)
        nodes[0].publish(MISSION, pb.MissionStatus(epoch=1, state=pb.MISSION_RUNNING))
        nodes[0].publish(SLOT_SYNC, pb.SlotSync(epoch=1, phase_us=5))
        nodes[0].publish(JOINT_COMMAND, pb.JointCommand(target_module=2, epoch=1), module=2)
        time.sleep(0.2)
        assert seen.items == [], "nothing before the tick's count says it is all in"
        nodes[2].transport.on_tick(_tick(0, 20_000_000, {1: 3, 2: 1}))
        keys = [k.split("/", 3)[3] for k, _ in seen.items]
        assert keys == ["slot_sync/1", "joint_cmd/1/2", "mission/1", "joint_state/2"]
        stamps = [JOINT_STATE.message.FromString(p).header.stamp_ns for _, p in seen.items]
        assert stamps[0] == 0 and stamps == sorted(stamps) and stamps[-1] < 1_000_000
    finally:
        for node in nodes:
            node.close()


def test_a_saturated_bus_hands_frames_on_at_later_ticks():
    settings = CanSettings("virtual", uuid.uuid4().hex, bitrate=125_000)
    tx, rx = (Node(CanTransport(ROBOT, settings, lockstep=True, name=n), ROBOT, i)
              for i, n in ((3, "tx"), (1, "rx")))
    try:
        seen = Inbox()
        rx.subscribe(JOINT_STATE, seen)
        for i in range(30):   # 30 frames of ~1.1 ms each: more than one 20 ms tick holds
            tx.publish(JOINT_STATE, _state(i), module=3)
        period = 20_000_000
        rx.transport.on_tick(_tick(0, period, {3: 30}))
        first = len(seen.items)
        rx.transport.on_tick(_tick(1, period, {}))
        assert 10 < first < 30 and len(seen.items) == 30
        # stamped when each was on the bus: the first late one began in tick 0, ended after it
        late = [m.header.stamp_ns for _, m in seen.items[first:]]
        assert late[0] < period <= late[1] and late == sorted(late)
        assert rx.transport.report().load["max_latency_ms"] > 20
    finally:
        tx.close()
        rx.close()


# Alone: the emulated bus keeps wall-clock bit time, and the arbitration order needs the
# four sends queued within the first frame's 1.1 ms; with another test loading both cores
# the sender was once preempted longer (1 parallel make test in 7).
@pytest.mark.serial
def test_emulated_bus_delivers_no_earlier_than_the_bits_take():
    channel = uuid.uuid4().hex
    bitrate = 125_000
    tx = can.Bus(interface="emulated", channel=channel, bitrate=bitrate)
    rx = can.Bus(interface="emulated", channel=channel, bitrate=bitrate)
    try:
        ids = [FrameId(0x48, s).pack() for s in (9, 3, 7, 1)]
        t0 = time.monotonic()
        for ident in ids:
            tx.send(can.Message(arbitration_id=ident, data=bytes(8)))
        got = [rx.recv(timeout=2) for _ in ids]
        elapsed = time.monotonic() - t0
        one = frame_bits(ids[0], bytes(8)).actual / bitrate
        assert elapsed >= 4 * one * 0.95
        # the first frame was alone on the bus; then the others by arbitration
        assert [m.arbitration_id for m in got] == [ids[0], ids[3], ids[1], ids[2]]
        assert all(b.timestamp - a.timestamp >= one * 0.99 for a, b in zip(got, got[1:]))
    finally:
        tx.shutdown()
        rx.shutdown()


class _BusOff(can.BusABC):
    """A controller that has gone bus-off: every send fails, its state says so."""

    def __init__(self) -> None:
        super().__init__(channel="off")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("controller is bus-off")

    def _recv_internal(self, timeout):
        time.sleep(timeout or 0)
        return None, False

    @property
    def state(self) -> can.BusState:
        return can.BusState.ERROR


def test_a_bus_off_controller_is_counted_not_a_crash():
    node = Node(CanTransport(ROBOT, CanSettings("virtual", "unused"), bus=_BusOff(), name="off"),
                ROBOT, 3)
    try:
        node.publish(JOINT_STATE, _state(1), module=3)
        node.publish(JOINT_STATE, _state(2), module=3)
        report = node.transport.report()
        assert report.counters["send_errors"] == 2 and report.counters["bus_off"] == 2
        assert node.transport.frames_sent() == 0    # lockstep counts only frames that left
    finally:
        node.close()


def test_python_cans_own_configuration_picks_the_bus(monkeypatch):
    from bus.can.settings import configured
    from deploy.can_run import plan_bus

    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    assert configured() == CanSettings("virtual", "from-env")
    plan = plan_bus(CanSettings(bitrate=500_000), multiprocess=False)
    assert plan.settings == CanSettings("virtual", "from-env", 500_000)
    assert plan.server_interface is None
    monkeypatch.setenv("CAN_INTERFACE", "udp_multicast")
    with pytest.raises(TransportError, match="leaves loopback"):
        configured()
