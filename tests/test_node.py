"""Node (typed pub/sub, dropping), RobotBusPort (per-tick receive) and SegmentFirmware."""

from __future__ import annotations

import logging
import math
import uuid
from collections.abc import Iterator

import pytest

from bus.backends.local import LocalTransport
from bus.catalogue import JOINT_COMMAND, JOINT_STATE, MISSION, SCHEMA_VERSION
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from bus.flash import FirmwareConfig, Task
from modules.firmware import SegmentFirmware
from modules.hardware import Clock, Joint, SegmentHardware
from bus.port import RobotBusPort

ROBOT = "grow"
GARBAGE = b"\xff" * 11


@pytest.fixture
def transport() -> Iterator[LocalTransport]:
    t = LocalTransport(channel=f"test-{uuid.uuid4()}")
    yield t
    t.close()


def _state(angle: float = 0.1) -> pb.JointState:
    return pb.JointState(angle_rad=angle, velocity_rad_s=0.0, target_rad=angle, flags=0)


# --------------------------------------------------------------------- Node
class TestNode:
    def test_garbage_is_counted_logged_once_and_the_node_keeps_working(self, transport, caplog):
        node = Node(transport, ROBOT, src=0, name="listener")
        sender = Node(transport, ROBOT, src=3)
        got: list[tuple[float, str]] = []
        node.subscribe(JOINT_STATE, lambda msg, key: got.append((msg.angle_rad, key)))
        key = JOINT_STATE.key(ROBOT, src=3)

        with caplog.at_level(logging.WARNING, logger="polybot.bus"):
            for _ in range(5):
                transport.publish(key, GARBAGE)
            sender.publish(JOINT_STATE, _state(0.5), module=3)

        assert node.dropped[("joint_state", "undecodable")] == 5
        assert sum(node.dropped.values()) == 5
        logged = [r for r in caplog.records if r.name == "polybot.bus"]
        assert len(logged) == 1
        assert logged[0].levelno == logging.WARNING
        assert "listener" in logged[0].getMessage() and key in logged[0].getMessage()
        assert got == [(0.5, key)]  # the valid message still got through

    def test_another_participant_on_own_key_is_impersonation_own_traffic_is_not(self):
        channel = f"test-{uuid.uuid4()}"
        owner = Node(LocalTransport(channel=channel), ROBOT, src=3, name="owner")
        rogue = Node(LocalTransport(channel=channel), ROBOT, src=3, name="rogue")
        got: list[float] = []
        owner.guard_own(JOINT_STATE.keyexpr(ROBOT, src=3))
        owner.subscribe(JOINT_STATE, lambda msg, key: got.append(msg.angle_rad))
        for i in range(600):    # more than a node remembers of its own
            owner.publish(JOINT_STATE, _state(i * 1e-3))
        rogue.publish(JOINT_STATE, _state(2.5))
        rogue.close()
        owner.close()

        assert owner.dropped == {("joint_state", "impersonated"): 1}
        assert len(got) == 600 and 2.5 not in got

    def test_each_kind_of_drop_is_logged_once(self, transport, caplog):
        node = Node(transport, ROBOT, src=0)
        got = []
        node.subscribe(JOINT_STATE, lambda msg, key: got.append(msg))
        key = JOINT_STATE.key(ROBOT, src=2)
        stale = _state()
        stale.header.schema = SCHEMA_VERSION + 1
        nan = _state(math.nan)
        nan.header.schema = SCHEMA_VERSION

        with caplog.at_level(logging.WARNING, logger="polybot.bus"):
            for payload in (GARBAGE, stale.SerializeToString(), nan.SerializeToString()) * 3:
                transport.publish(key, payload)

        assert node.dropped == {("joint_state", "undecodable"): 3,
                                ("joint_state", "schema"): 3,
                                ("joint_state", "non-finite"): 3}
        assert len([r for r in caplog.records if r.name == "polybot.bus"]) == 3
        assert got == []

    def test_drops_are_counted_per_node(self, transport):
        a, b = Node(transport, ROBOT, src=1), Node(transport, ROBOT, src=2)
        a.subscribe(JOINT_STATE, lambda msg, key: None)
        b.subscribe(MISSION, lambda msg, key: None)
        transport.publish(JOINT_STATE.key(ROBOT, src=1), GARBAGE)
        assert sum(a.dropped.values()) == 1
        assert sum(b.dropped.values()) == 0

    def test_subscription_is_narrowed_by_keyexpr(self, transport):
        node = Node(transport, ROBOT, src=0)
        got = []
        node.subscribe(JOINT_STATE, lambda msg, key: got.append(key),
                       keyexpr=JOINT_STATE.key(ROBOT, src=4))
        Node(transport, ROBOT, src=4).publish(JOINT_STATE, _state())
        Node(transport, ROBOT, src=5).publish(JOINT_STATE, _state())
        Node(transport, "other", src=4).publish(JOINT_STATE, _state())
        assert got == [JOINT_STATE.key(ROBOT, src=4)]

    def test_a_header_that_claims_another_sender_than_its_key_is_dropped(self, transport):
        node, got = Node(transport, ROBOT, src=0), []
        node.subscribe(JOINT_COMMAND, lambda msg, key: got.append(msg.header.src))
        forged = pb.JointCommand(target_module=2, epoch=1, angle_rad=0.1)
        forged.header.schema, forged.header.src = SCHEMA_VERSION, 1       # claims the coordinator
        transport.publish(JOINT_COMMAND.key(ROBOT, src=3, module=2), forged.SerializeToString())
        Node(transport, ROBOT, src=1).publish(JOINT_COMMAND, pb.JointCommand(target_module=2),
                                              module=2)
        assert got == [1]
        assert node.dropped[("joint_cmd", "forged")] == 1

    def test_queued_mode_runs_handlers_only_in_spin_once(self, transport):
        node = Node(transport, ROBOT, src=0, inline=False)
        sender = Node(transport, ROBOT, src=3)
        got, raw, tokens = [], [], []
        node.subscribe(JOINT_STATE, lambda msg, key: got.append(msg.header.seq))
        node.subscribe_raw(MISSION.key(ROBOT, src=0), lambda key, payload: raw.append(payload))
        node.watch(f"polybot/{ROBOT}/live/**", lambda key, alive: tokens.append((key, alive)))

        sender.publish(JOINT_STATE, _state(), module=3)
        sender.publish(JOINT_STATE, _state(), module=3)
        transport.publish(MISSION.key(ROBOT, src=0), b"raw bytes")
        sender.token(f"polybot/{ROBOT}/live/module/3")
        assert got == [] and raw == [] and tokens == []  # nothing ran on delivery

        assert node.spin_once(timeout=0.1) is True
        assert got == [0] and raw == []
        for _ in range(3):
            assert node.spin_once(timeout=0.1) is True
        assert got == [0, 1]
        assert raw == [b"raw bytes"]
        assert tokens == [(f"polybot/{ROBOT}/live/module/3", True)]
        assert node.spin_once(timeout=0.01) is False

    def test_queued_mode_still_drops_malformed_at_once(self, transport):
        node = Node(transport, ROBOT, src=0, inline=False)
        got = []
        node.subscribe(JOINT_STATE, lambda msg, key: got.append(msg))
        transport.publish(JOINT_STATE.key(ROBOT, src=3), GARBAGE)
        assert sum(node.dropped.values()) == 1
        assert node.spin_once(timeout=0.01) is False
        assert got == []

    def test_inline_mode_runs_handlers_on_delivery(self, transport):
        node = Node(transport, ROBOT, src=0)
        got = []
        node.subscribe(JOINT_STATE, lambda msg, key: got.append(msg.angle_rad))
        Node(transport, ROBOT, src=3).publish(JOINT_STATE, _state(0.25), module=3)
        assert got == [0.25]
        assert node.spin_once(timeout=0.01) is False


# ------------------------------------------------------------- RobotBusPort
def _raw(transport: LocalTransport, topic, msg, stamp_ns: int, src: int, seq: int,
         **ids: int) -> None:
    """Publish ``msg`` with a hand-made header, to control arrival order exactly."""
    msg.header.schema = SCHEMA_VERSION
    msg.header.stamp_ns, msg.header.src, msg.header.seq = stamp_ns, src, seq
    transport.publish(topic.key(ROBOT, **{"src": src, **ids}), msg.SerializeToString())


def _who(batch) -> list[tuple[int, int, str, int]]:
    return [(m.header.stamp_ns, m.header.src, t.name, m.header.seq) for t, m in batch]


class TestRobotBusPort:
    def _port(self, transport, lockstep: bool) -> RobotBusPort:
        port = RobotBusPort(Node(transport, ROBOT, src=9), lockstep=lockstep)
        port.listen(JOINT_STATE)
        port.listen(JOINT_COMMAND)
        return port

    def _scrambled(self, transport) -> None:
        """Arrival order deliberately unlike (stamp, src, topic, seq)."""
        _raw(transport, JOINT_STATE, _state(), 30, 1, 0, module=1)
        _raw(transport, JOINT_STATE, _state(), 20, 3, 0, module=3)
        _raw(transport, JOINT_STATE, _state(), 10, 2, 0, module=2)
        _raw(transport, JOINT_STATE, _state(), 10, 1, 1, module=1)
        _raw(transport, JOINT_STATE, _state(), 25, 4, 0, module=4)  # stamped exactly at now
        _raw(transport, JOINT_STATE, _state(), 10, 1, 0, module=1)
        _raw(transport, JOINT_COMMAND, pb.JointCommand(target_module=1), 10, 1, 0, module=1)

    def test_lockstep_takes_only_messages_stamped_before_now_in_order(self, transport):
        port = self._port(transport, lockstep=True)
        self._scrambled(transport)

        assert _who(port.receive(25)) == [
            (10, 1, "joint_cmd", 0),
            (10, 1, "joint_state", 0),
            (10, 1, "joint_state", 1),
            (10, 2, "joint_state", 0),
            (20, 3, "joint_state", 0),
        ]
        assert port.receive(25) == []  # taken once
        assert _who(port.receive(45)) == [(25, 4, "joint_state", 0), (30, 1, "joint_state", 0)]
        assert port.receive(1_000) == []

    def test_lockstep_order_does_not_depend_on_arrival_order(self, transport):
        other = LocalTransport(channel=f"test-{uuid.uuid4()}")
        try:
            a = self._port(transport, lockstep=True)
            b = self._port(other, lockstep=True)
            self._scrambled(transport)
            _raw(other, JOINT_STATE, _state(), 30, 1, 0, module=1)
            _raw(other, JOINT_COMMAND, pb.JointCommand(target_module=1), 10, 1, 0, module=1)
            _raw(other, JOINT_STATE, _state(), 10, 1, 0, module=1)
            _raw(other, JOINT_STATE, _state(), 25, 4, 0, module=4)
            _raw(other, JOINT_STATE, _state(), 10, 1, 1, module=1)
            _raw(other, JOINT_STATE, _state(), 10, 2, 0, module=2)
            _raw(other, JOINT_STATE, _state(), 20, 3, 0, module=3)
            for now in (25, 45):
                assert _who(a.receive(now)) == _who(b.receive(now))
        finally:
            other.close()

    def test_free_running_takes_everything_sorted(self, transport):
        port = self._port(transport, lockstep=False)
        self._scrambled(transport)
        got = _who(port.receive(0))
        assert len(got) == 7
        assert got == sorted(got)
        assert port.receive(10**12) == []

    def test_send_and_refuse_go_through_the_node(self, transport):
        port = self._port(transport, lockstep=True)
        seen = []
        transport.subscribe(MISSION.keyexpr(ROBOT), lambda k, p: seen.append(k))
        port.send(MISSION, pb.MissionStatus(state=pb.MISSION_RUNNING))
        port.refuse(JOINT_COMMAND, "stale epoch 1 < 2")
        assert seen == [MISSION.key(ROBOT, src=port.node.src)]
        assert port.node.dropped[("joint_cmd", "stale")] == 1


# --------------------------------------------------------------- firmware
class FakeJoint(Joint):
    """A perfect servo: the encoder reads the last setpoint, quantised."""

    def __init__(self, counts_per_rev: int) -> None:
        self._cpr = counts_per_rev
        self.counts = 0
        self.setpoints: list[float] = []
        self.torques: list[float] = []

    @property
    def counts_per_rev(self) -> int:
        return self._cpr

    def read_encoder(self) -> int:
        return self.counts

    def drive(self, setpoint_rad: float, torque_limit_nm: float) -> None:
        self.setpoints.append(setpoint_rad)
        self.torques.append(torque_limit_nm)
        self.counts = round(setpoint_rad * self._cpr / (2 * math.pi))


class FakeClock(Clock):
    def __init__(self, offset_s: float = 12.5) -> None:
        self.t = offset_s  # the module's own time, unrelated to sim time

    def now(self) -> float:
        return self.t


class FakeSegment(SegmentHardware):
    def __init__(self, counts_per_rev: int) -> None:
        self.joint = FakeJoint(counts_per_rev)
        self.clock = FakeClock()


MODULE = 2
PERIOD_NS = 20_000_000
LIMIT = math.radians(90)
DEFAULT_SPEED = 0.8
REJECTED = pb.JOINT_REJECTED_COMMAND


def _firmware_config(state_every_ticks: int) -> FirmwareConfig:
    extra = {}
    if "state_every_ticks" in FirmwareConfig.__dataclass_fields__:
        extra["state_every_ticks"] = state_every_ticks
    return FirmwareConfig(
        robot=ROBOT, module_id=MODULE, generation="G2", encoder_counts_per_rev=4096,
        joint_limit_rad=LIMIT, torque_limit_nm=2.0,
        task=Task(max_speed_deg_s=math.degrees(DEFAULT_SPEED)),
        settle_band_rad=math.radians(0.5), robot_module_ids=(1, MODULE, 3), **extra)


class Rig:
    """One segment's firmware on a local bus, a coordinator node and a JointState tap."""

    def __init__(self, transport: LocalTransport, state_every_ticks: int = 1) -> None:
        self.config = _firmware_config(state_every_ticks)
        self.hw = FakeSegment(4096)
        self.node = Node(transport, ROBOT, src=MODULE)
        self.port = RobotBusPort(self.node, lockstep=True)
        self.port.listen(JOINT_COMMAND)  # every module's commands: firmware must filter
        self.fw = SegmentFirmware(self.config, self.hw, self.port)
        self.coordinator = Node(transport, ROBOT, src=1, name="coordinator")
        self.states: list[pb.JointState] = []
        Node(transport, ROBOT, src=0).subscribe(
            JOINT_STATE, lambda msg, key: self.states.append(msg),
            keyexpr=JOINT_STATE.key(ROBOT, src=MODULE))
        self.now_ns = 0

    def command(self, angle: float, epoch: int = 1, speed: float = 0.0,
                target: int = MODULE) -> None:
        self.coordinator.stamp_ns = self.now_ns
        self.coordinator.publish(JOINT_COMMAND, pb.JointCommand(
            target_module=target, epoch=epoch, angle_rad=angle, max_speed_rad_s=speed),
            module=target)

    def tick(self) -> list[pb.JointState]:
        """One control tick; the joint states it published."""
        before = len(self.states)
        self.now_ns += PERIOD_NS
        self.hw.clock.t += PERIOD_NS / 1e9
        self.node.stamp_ns = self.now_ns
        self.fw.tick(self.port.receive(self.now_ns))
        return self.states[before:]

    def next_state(self, max_ticks: int = 50) -> pb.JointState:
        """Tick until the firmware reports its joint; that report."""
        for _ in range(max_ticks):
            published = self.tick()
            if published:
                assert len(published) == 1
                return published[0]
        raise AssertionError(f"no JointState in {max_ticks} ticks")


@pytest.fixture(params=[1, 5], ids=["state-every-tick", "state-every-5-ticks"])
def rig(transport, request) -> Rig:
    r = Rig(transport, state_every_ticks=request.param)
    first = r.next_state()  # power-up: hold where the joint is
    assert first.target_rad == 0.0 and not first.flags & REJECTED
    return r


class TestSegmentFirmware:
    @pytest.mark.parametrize("angle", [math.radians(100), -math.radians(91), 3.0])
    def test_refuses_a_command_beyond_its_joint_limits(self, rig, angle):
        rig.command(angle)
        state = rig.next_state()
        assert state.flags & REJECTED
        assert state.target_rad == 0.0
        assert rig.node.dropped[("joint_cmd", "out-of-range")] == 1
        assert sum(rig.node.dropped.values()) == 1
        for _ in range(5):
            rig.tick()
        assert all(abs(s) <= LIMIT for s in rig.hw.joint.setpoints)
        assert rig.hw.joint.setpoints[-1] == pytest.approx(0.0, abs=1e-3)

    def test_refuses_an_older_epoch(self, rig):
        rig.command(0.2, epoch=5)
        state = rig.next_state()
        assert not state.flags & REJECTED
        assert state.target_rad == pytest.approx(0.2)

        rig.command(-0.2, epoch=4)
        state = rig.next_state()
        assert not state.flags & REJECTED, "only this term's coordinator hears of refusals"
        assert state.target_rad == pytest.approx(0.2)  # the older term's command is ignored
        assert rig.node.dropped[("joint_cmd", "stale")] == 1
        assert sum(rig.node.dropped.values()) == 1

        rig.command(0.1, epoch=5)  # the same term again is fine, and clears the flag
        state = rig.next_state()
        assert not state.flags & REJECTED
        assert state.target_rad == pytest.approx(0.1)
        assert sum(rig.node.dropped.values()) == 1

    def test_a_newer_epoch_is_accepted_and_then_older_ones_refused(self, rig):
        rig.command(0.1, epoch=1)
        rig.tick()
        rig.command(0.3, epoch=2)
        assert rig.next_state().target_rad == pytest.approx(0.3)
        rig.command(0.0, epoch=1)
        state = rig.next_state()
        assert not state.flags & REJECTED
        assert state.target_rad == pytest.approx(0.3)
        assert rig.node.dropped[("joint_cmd", "stale")] == 1

    def test_acts_on_each_command_once_a_copy_is_refused(self, rig):
        rig.command(0.2)
        assert rig.next_state().target_rad == pytest.approx(0.2)
        copy = pb.JointCommand(target_module=MODULE, epoch=1, angle_rad=-0.3)
        copy.header.schema, copy.header.src, copy.header.seq = SCHEMA_VERSION, 1, 0
        rig.node.transport.publish(JOINT_COMMAND.key(ROBOT, src=1, module=MODULE),
                                   copy.SerializeToString())
        assert rig.next_state().target_rad == pytest.approx(0.2)
        assert rig.node.dropped[("joint_cmd", "replay")] == 1
        assert rig.fw.accepted == {1: 1}

    def test_refuses_a_command_from_a_module_that_does_not_coordinate(self, rig):
        rig.fw.epoch, rig.fw.leader = 1, 1     # term 1, coordinated by module 1
        usurper = Node(rig.node.transport, ROBOT, src=3, name="usurper")
        usurper.publish(JOINT_COMMAND, pb.JointCommand(target_module=MODULE, epoch=1,
                                                       angle_rad=0.4), module=MODULE)
        state = rig.next_state()
        assert state.target_rad == 0.0 and not state.flags & REJECTED
        assert rig.node.dropped[("joint_cmd", "usurper")] == 1
        rig.command(0.2)
        assert rig.next_state().target_rad == pytest.approx(0.2)
        assert rig.fw.accepted == {1: 1}

    def test_ignores_commands_for_other_modules(self, rig):
        rig.command(0.5, target=3)
        state = rig.next_state()
        assert state.target_rad == 0.0
        assert not state.flags & REJECTED
        assert sum(rig.node.dropped.values()) == 0

    @pytest.mark.parametrize("speed", [0.5, 2.0])
    def test_moves_towards_the_target_no_faster_than_commanded(self, rig, speed):
        target = 0.6
        rig.command(target, speed=speed)
        dt = PERIOD_NS / 1e9
        ticks = math.ceil(target / (speed * dt)) + 10
        states = [s for _ in range(ticks) for s in rig.tick()]

        setpoints = rig.hw.joint.setpoints
        steps = [b - a for a, b in zip(setpoints, setpoints[1:])]
        assert max(steps) <= speed * dt + 1e-9
        assert max(steps) == pytest.approx(speed * dt, rel=1e-6)  # and not slower
        assert min(steps) >= -1e-4  # no overshoot back and forth
        assert setpoints[-1] == pytest.approx(target, abs=1e-3)
        assert states and all(s.target_rad == pytest.approx(target) for s in states)
        assert states[-1].flags & pb.JOINT_AT_TARGET
        assert not states[-1].flags & pb.JOINT_MOVING
        assert any(s.flags & pb.JOINT_MOVING for s in states[:2])
        assert set(rig.hw.joint.torques) == {2.0}

    def test_speed_zero_means_the_default_speed(self, rig):
        rig.command(-0.5, speed=0.0)
        for _ in range(5):
            rig.tick()
        setpoints = rig.hw.joint.setpoints
        steps = [a - b for a, b in zip(setpoints, setpoints[1:])]
        assert max(steps) == pytest.approx(DEFAULT_SPEED * PERIOD_NS / 1e9, rel=1e-6)

    def test_reports_the_encoder_angle_and_velocity(self, rig):
        rig.command(0.4, speed=1.0)
        for _ in range(3):
            rig.tick()
        state = rig.next_state()
        # the state reports the encoder as read at the start of its tick,
        # i.e. the setpoint driven the tick before, quantised by the encoder
        counts_per_rad = 4096 / (2 * math.pi)
        read = round(rig.hw.joint.setpoints[-2] * counts_per_rad) / counts_per_rad
        assert state.angle_rad == pytest.approx(read, abs=1e-6)
        assert state.velocity_rad_s == pytest.approx(1.0, abs=0.1)
        assert state.flags & pb.JOINT_MOVING
        assert state.header.src == MODULE

    def test_accepts_a_command_exactly_at_the_joint_limit(self, rig):
        rig.command(LIMIT)
        state = rig.next_state()
        assert not state.flags & REJECTED
        assert sum(rig.node.dropped.values()) == 0


def test_joint_state_rate_follows_the_config(transport):
    if "state_every_ticks" not in FirmwareConfig.__dataclass_fields__:
        pytest.skip("FirmwareConfig has no state_every_ticks")
    rig = Rig(transport, state_every_ticks=5)
    published = [len(rig.tick()) for _ in range(16)]
    assert published == [1, 0, 0, 0, 0] * 3 + [1]
