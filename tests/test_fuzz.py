"""Fuzzing (hypothesis): every message type's decode and receive checks, and CAN frames.

Random bytes, truncated and oversized payloads, other schema versions, NaN and
infinity anywhere, out-of-range ids, faces, enums and epochs: every bad
message is counted and dropped, never a crash, and nothing a receiver acts on
fails a check.
"""

from __future__ import annotations

import math
import random
import time
import uuid
from collections import Counter
from collections.abc import Iterator

import can
import pytest
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import Message
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus.backends.can import CanTransport
from bus.backends.local import LocalTransport
from bus.can.codec import BUS_TOPICS, FrameDecoder, frame_length
from bus.can.identifier import FrameId
from bus.can.settings import CanSettings
from bus.catalogue import (ELECTION, IR_SAMPLES, JOINT_COMMAND, LATCH_COMMAND, MAX_BYTES,
                           MAX_OTHER_BYTES, MISSION, PHASE, SCHEMA_VERSION, SLOT_ASSIGN, SLOT_SYNC,
                           TOPICS, TOPOLOGY, Topic)
from bus.decoding import decode, decode_whole
from bus.checks import all_finite, defined_enums
from bus.errors import MalformedMessage
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from coordinator.election import Election, Elector
from deploy.terms import TermBook
from modules.fencing import election_problem
from modules.ir import IrDriver
from modules.latch_driver import LatchDriver
from bus.port import RobotBusPort
from tests.test_node import LIMIT, MODULE, ROBOT, Rig

FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
F = FieldDescriptor


# --------------------------------------------------------------- strategies
def _scalar(f: FieldDescriptor) -> st.SearchStrategy:
    """Values of one field, often at the edges that checks guard."""
    if f.enum_type is not None:      # proto3 enums are open: any int32 parses
        defined = st.sampled_from([v.number for v in f.enum_type.values])
        return st.one_of(defined, defined, defined, st.integers(-3, 40))
    if f.cpp_type == F.CPPTYPE_BOOL:
        return st.booleans()
    if f.cpp_type == F.CPPTYPE_STRING:
        return st.binary(max_size=6) if f.type == F.TYPE_BYTES else st.text(max_size=12)
    if f.cpp_type in (F.CPPTYPE_FLOAT, F.CPPTYPE_DOUBLE):
        return st.one_of(st.sampled_from([math.nan, math.inf, -math.inf]),
                         st.floats(allow_nan=True, allow_infinity=True,
                                   width=32 if f.cpp_type == F.CPPTYPE_FLOAT else 64))
    unsigned = f.cpp_type in (F.CPPTYPE_UINT32, F.CPPTYPE_UINT64)
    bits = 64 if f.cpp_type in (F.CPPTYPE_INT64, F.CPPTYPE_UINT64) else 32
    low, high = (0, 2**bits - 1) if unsigned else (-2**(bits - 1), 2**(bits - 1) - 1)
    return st.one_of(st.integers(max(low, -2), 6), st.integers(low, high))


def messages(descriptor: Descriptor, depth: int = 0) -> st.SearchStrategy[Message]:
    """Any message of ``descriptor``'s type: each field left out or set to a fuzzed value."""
    fields = {}
    for f in descriptor.fields:
        if f.name == "header":
            continue
        if f.cpp_type == F.CPPTYPE_MESSAGE:
            if depth >= 2:
                continue
            inner = messages(f.message_type, depth + 1)
            value = st.lists(inner, max_size=4) if f.is_repeated else inner
        else:
            value = (st.lists(_scalar(f), max_size=20) if f.is_repeated else _scalar(f))
        fields[f.name] = st.one_of(st.none(), value)
    cls = pb.__dict__.get(descriptor.name) or getattr(pb, descriptor.full_name.split(".")[-1])

    def build(values: dict) -> Message:
        msg = cls()
        for name, value in values.items():
            if value is None:
                continue
            target = getattr(msg, name)
            f = descriptor.fields_by_name[name]
            if f.cpp_type == F.CPPTYPE_MESSAGE:
                for item in (value if f.is_repeated else [value]):
                    (target.add() if f.is_repeated else target).CopyFrom(item)
            elif f.is_repeated:
                target.extend(value)
            else:
                setattr(msg, name, value)
        return msg

    return st.fixed_dictionaries(fields).map(build)


def with_header(msg: Message, schema: int = SCHEMA_VERSION, src: int = 1, seq: int = 0) -> Message:
    msg.header.schema, msg.header.src, msg.header.seq = schema, src, seq
    msg.header.stamp_ns = 1_000_000
    return msg


def _passes(topic: Topic, msg: Message) -> bool:
    """What every delivered message must satisfy."""
    return (msg.header.schema == SCHEMA_VERSION and defined_enums(msg) is None
            and all_finite(msg) is None and (topic.validate is None or topic.validate(msg) is None))


def _non_finite(msg: Message) -> bool:
    for f, value in msg.ListFields():
        items = value if f.is_repeated else [value]
        if f.cpp_type in (F.CPPTYPE_FLOAT, F.CPPTYPE_DOUBLE):
            if any(not math.isfinite(v) for v in items):
                return True
        elif f.cpp_type == F.CPPTYPE_MESSAGE and any(_non_finite(v) for v in items):
            return True
    return False


def _decoded_or_dropped(topic: Topic, payload: bytes) -> Message | None:
    """decode's only two outcomes: a message that passes every check, or MalformedMessage
    (a frame's parts are checked by the receiver that takes one: all of them here)."""
    try:
        msg = decode_whole(topic, payload)
    except MalformedMessage as err:
        assert err.topic == topic.name and err.reason
        return None
    assert _passes(topic, msg)
    return msg


# ----------------------------------------------------------------- decoding
@pytest.mark.parametrize("topic", TOPICS, ids=lambda t: t.name)
def test_random_bytes_decode_to_a_checked_message_or_are_dropped(topic: Topic) -> None:
    @FUZZ
    @given(st.binary(max_size=200))
    def check(payload: bytes) -> None:
        _decoded_or_dropped(topic, payload)

    check()


@pytest.mark.parametrize("topic", TOPICS, ids=lambda t: t.name)
def test_fuzzed_fields_never_pass_a_non_finite_number_a_bad_enum_or_another_schema(
        topic: Topic) -> None:
    @FUZZ
    @given(messages(topic.message.DESCRIPTOR), st.sampled_from([SCHEMA_VERSION] * 6 + [0, 2, 99]))
    def check(msg: Message, schema: int) -> None:
        got = _decoded_or_dropped(topic, with_header(msg, schema).SerializeToString())
        if got is None:
            return
        assert schema == SCHEMA_VERSION
        assert not _non_finite(got), "a NaN or an infinity got through"
        assert got == with_header(msg, schema)

    check()


@pytest.mark.parametrize("topic", TOPICS, ids=lambda t: t.name)
def test_truncated_and_oversized_payloads_are_dropped_or_still_checked(topic: Topic) -> None:
    limit = MAX_BYTES.get(topic.plane.value, MAX_OTHER_BYTES)

    @FUZZ
    @given(messages(topic.message.DESCRIPTOR), st.data())
    def check(msg: Message, data: st.DataObject) -> None:
        payload = with_header(msg).SerializeToString()
        cut = data.draw(st.integers(0, len(payload)))
        _decoded_or_dropped(topic, payload[:cut])
        padding = data.draw(st.binary(min_size=1, max_size=16))
        _decoded_or_dropped(topic, payload + padding)
        with pytest.raises(MalformedMessage, match="oversized"):
            decode(topic, payload + bytes(limit + 1 - len(payload)))

    check()


@pytest.mark.parametrize("topic,field", [(IR_SAMPLES, "face"), (LATCH_COMMAND, "face"),
                                         (SLOT_ASSIGN, "face"), (TOPOLOGY, "face_a"),
                                         (TOPOLOGY, "orientation")])
def test_faces_and_turns_out_of_range_are_dropped(topic: Topic, field: str) -> None:
    limit = 3 if field == "orientation" else 1

    @FUZZ
    @given(st.integers(limit + 1, 2**32 - 1))
    def check(value: int) -> None:
        msg = topic.message()
        for name, v in {"n_detectors": 4, "n_slots": 2, "slot_us": 8000,
                        "action": pb.LATCH_ACTION_OPEN}.items():
            if name in msg.DESCRIPTOR.fields_by_name:
                setattr(msg, name, v)
        if topic is IR_SAMPLES:
            msg.values.extend([5] * 16)
        setattr(msg, field, value)
        with pytest.raises(MalformedMessage, match=f"out-of-range {field}"):
            decode(topic, with_header(msg).SerializeToString())
        setattr(msg, field, limit)
        assert decode(topic, with_header(msg).SerializeToString())

    check()


# ------------------------------------------------------------------ a node
@pytest.fixture
def transport() -> Iterator[LocalTransport]:
    t = LocalTransport(channel=f"fuzz-{uuid.uuid4()}")
    yield t
    t.close()


ROBOT_BUS = [t for t in TOPICS if t.plane.value == "bus"]


def test_a_node_delivers_only_checked_messages_whose_key_agrees_and_counts_the_rest(
        transport: LocalTransport) -> None:
    """Random keys (sender and target chunks), headers and fields on every robot-bus topic:
    each message is delivered or counted, once."""
    node = Node(transport, ROBOT, src=0, name="fuzzed")
    got: Counter[str] = Counter()
    for topic in ROBOT_BUS:
        node.subscribe(topic, lambda msg, key, t=topic: got.__setitem__(t.name, got[t.name] + 1))
    sent: Counter[str] = Counter()

    @FUZZ
    @given(st.sampled_from(ROBOT_BUS), st.data())
    def check(topic: Topic, data: st.DataObject) -> None:
        msg = data.draw(messages(topic.message.DESCRIPTOR))
        src = data.draw(st.integers(0, 300))
        with_header(msg, src=src, seq=data.draw(st.integers(0, 2**32 - 1)))
        chunk = data.draw(st.one_of(st.just(str(src)), st.integers(0, 300).map(str),
                                    st.sampled_from(["x", "-1", "1e3"])))
        target = data.draw(st.one_of(st.integers(0, 300).map(str), st.just("z")))
        key = topic.key(ROBOT, src=chunk, module=target)
        payload = data.draw(st.one_of(st.just(msg.SerializeToString()), st.binary(max_size=40)))
        before = sum(got.values()) + sum(node.dropped.values())
        transport.publish(key, payload)
        sent[topic.name] += 1
        assert sum(got.values()) + sum(node.dropped.values()) == before + 1, \
            "a message was neither delivered nor counted, or counted twice"

    check()
    assert sum(got.values()) + sum(node.dropped.values()) == sum(sent.values())
    assert node.dropped, "the fuzzer never produced a bad message"


def test_a_delivered_message_names_its_sender_and_its_target(transport: LocalTransport) -> None:
    node = Node(transport, ROBOT, src=0)
    seen: list[tuple[Message, str]] = []
    for topic in (JOINT_COMMAND, LATCH_COMMAND, SLOT_ASSIGN, MISSION):
        node.subscribe(topic, lambda msg, key: seen.append((msg, key)))

    @FUZZ
    @given(st.sampled_from([JOINT_COMMAND, LATCH_COMMAND, SLOT_ASSIGN, MISSION]),
           st.integers(0, 9), st.integers(0, 9), st.integers(0, 9), st.integers(0, 9))
    def check(topic: Topic, key_src: int, header_src: int, key_target: int, target: int) -> None:
        msg = topic.message()
        if "target_module" in msg.DESCRIPTOR.fields_by_name:
            msg.target_module = target
        if topic is LATCH_COMMAND:
            msg.action = pb.LATCH_ACTION_CLOSE
        if topic is SLOT_ASSIGN:
            msg.n_slots, msg.slot_us = 2, 8000
        seen.clear()
        transport.publish(topic.key(ROBOT, src=key_src, module=key_target),
                          with_header(msg, src=header_src).SerializeToString())
        agrees = key_src == header_src and (topic is MISSION or key_target == target)
        assert bool(seen) == agrees
        if seen:
            assert topic.sender_of(seen[0][1]) == seen[0][0].header.src

    check()


# ------------------------------------------------------------ firmware checks
@FUZZ
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 4), st.integers(0, 40),
                          st.floats(-4.0, 4.0), st.sampled_from([MODULE, 3])),
                min_size=1, max_size=25))
def test_firmware_acts_only_on_fresh_in_range_commands_of_its_terms_coordinator(commands) -> None:
    """(epoch, sender, sequence, angle, target) at random: the firmware moves only on those
    of term 1's coordinator (module 1), numbered above the last it took, within its limits."""
    t = LocalTransport(channel=f"fuzz-{uuid.uuid4()}")
    try:
        rig = Rig(t)
        rig.fw.epoch, rig.fw.leader = 1, 1
        newest = -1
        accepted = 0
        target = None
        for epoch, src, seq, angle, to in commands:
            msg = pb.JointCommand(target_module=to, epoch=epoch, angle_rad=angle)
            t.publish(JOINT_COMMAND.key(ROBOT, src=src, module=to),
                      with_header(msg, src=src, seq=seq).SerializeToString())
            ok = (to == MODULE and epoch == 1 and src == 1 and seq > newest
                  and abs(angle) <= LIMIT + 1e-6)
            if ok:
                newest, accepted, target = seq, accepted + 1, msg.angle_rad
            rig.tick()
        assert sum(rig.fw.accepted.values()) == accepted
        if target is not None:
            assert rig.fw.target == pytest.approx(target)
        assert all(abs(s) <= LIMIT + 1e-6 for s in rig.hw.joint.setpoints)
    finally:
        t.close()


class _Port(RobotBusPort):
    def __init__(self) -> None:
        self.refused: list[str] = []

    def refuse(self, topic: Topic, reason: str) -> None:
        self.refused.append(reason)

    def send(self, topic: Topic, msg: Message, **ids: int | str) -> None:
        pass


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 4), st.integers(0, 3),
                          st.integers(-1, 4), st.integers(0, 3)), max_size=20))
def test_latch_driver_opens_only_on_its_terms_coordinators_valid_commands(commands) -> None:
    port = _Port()
    driver = LatchDriver(MODULE, port)
    driver.epoch, driver.leader = 1, 1
    opening = {0: False, 1: False}
    for epoch, src, face, action, target in commands:
        msg = with_header(pb.LatchCommand(epoch=epoch, target_module=target, face=face,
                                          action=action), src=src)
        driver.handle(LATCH_COMMAND, msg)
        if (target == MODULE and epoch == 1 and src == 1 and face <= 1
                and action in (pb.LATCH_ACTION_OPEN, pb.LATCH_ACTION_CLOSE)):
            opening[face] = action == pb.LATCH_ACTION_OPEN
    assert driver.opening == opening


@FUZZ
@given(st.lists(st.tuples(st.sampled_from([SLOT_ASSIGN, SLOT_SYNC]), st.integers(0, 3),
                          st.integers(0, 4), st.integers(0, 5), st.integers(0, 5),
                          st.integers(0, 20000), st.integers(0, 3)), max_size=25))
def test_ir_driver_never_takes_a_schedule_outside_its_term_or_an_impossible_slot(events) -> None:
    port = _Port()
    ir = IrDriver(MODULE, "G3", port)
    ir.epoch, ir.leader = 1, 1
    for topic, epoch, src, slot, n_slots, slot_us, face in events:
        if topic is SLOT_ASSIGN:
            msg = pb.SlotAssign(epoch=epoch, target_module=MODULE, face=face, slot=slot,
                                n_slots=n_slots, slot_us=slot_us)
        else:
            msg = pb.SlotSync(epoch=epoch, phase_us=slot_us)
        ir.handle(topic, with_header(msg, src=src), rx_local_ns=10**9)
        assert ir.epoch == 1
        assert all(s < ir.n_slots for s in ir.owners) or not ir.owners
        assert ir.cycle_ns >= 0 and all(f <= 1 for _, f in ir.owners.values())


# ------------------------------------------------------------------ elections
@FUZZ
@given(st.lists(st.tuples(st.integers(0, 6), st.integers(0, 9), st.integers(0, 9)), max_size=30))
def test_fake_elections_never_unseat_the_term_a_module_knows(announcements) -> None:
    """Stale, conflicting, misattributed or unknown-leader announcements change nothing; the
    only ones taken are newer terms announced by a module of the robot as its own."""
    configured = (1, 2, 3, 4)
    elector = Elector(configured)
    for epoch, src, leader in announcements:
        msg = with_header(pb.Election(epoch=epoch, leader=leader), src=src)
        before = elector.term
        problem = election_problem(msg, before.epoch, before.leader, elector.configured)
        changed = problem is None and elector.observe(Election(leader, epoch))
        if changed:
            assert epoch > before.epoch and leader == src and leader in configured
        else:
            assert elector.term == before
        assert (problem is not None) == (leader != src or leader not in configured
                                         or epoch < before.epoch
                                         or (epoch == before.epoch and leader != before.leader))


@FUZZ
@given(st.lists(st.tuples(st.sampled_from([ELECTION, MISSION, PHASE, TOPOLOGY, JOINT_COMMAND]),
                          st.integers(0, 4), st.integers(0, 6)), max_size=30))
def test_the_supervisor_counts_only_the_newest_terms_coordinator(events) -> None:
    book = TermBook((1, 2, 3))
    for topic, epoch, src in events:
        if topic is ELECTION:
            before = (book.epoch, book.leader)
            problem = book.election(with_header(pb.Election(epoch=epoch, leader=src), src=src))
            assert (problem is None) == (src in (1, 2, 3) and (
                epoch > before[0] or (epoch, src) == before))
            continue
        msg = topic.message(epoch=epoch)
        problem = book.fence(topic, with_header(msg, src=src))
        assert (problem is None) == (epoch == book.epoch and src == book.leader)


# --------------------------------------------------------------- CAN frames
def _frame_data(length: int, rng: random.Random) -> bytes:
    return bytes(rng.randrange(256) for _ in range(length))


@FUZZ
@given(st.lists(st.tuples(st.one_of(st.integers(0, 2**30), st.sampled_from(
    [FrameId(t.can.code, s, d).pack() for t in BUS_TOPICS for s in (1, 7) for d in (0, 3)])),
                          st.binary(max_size=12), st.booleans()), max_size=40))
def test_can_frames_of_any_identifier_length_and_data_decode_or_are_dropped(frames) -> None:
    decoder = FrameDecoder()
    for arbitration_id, data, fd in frames:
        try:
            decoded = decoder.feed(arbitration_id, data, fd)
        except MalformedMessage as err:
            assert err.reason
            continue
        if decoded is None:
            continue
        fid = FrameId.unpack(arbitration_id)
        assert fid is not None and decoded.message.header.src == fid.src
        assert decoded.topic.can is not None and decoded.topic.can.code == fid.code
        _decoded_or_dropped(decoded.topic, decoded.message.SerializeToString())


def test_a_can_controller_counts_every_bad_frame_and_delivers_only_checked_messages() -> None:
    """A stream of random frames on a CAN bus (any identifier, length, data; our topics' own
    identifiers with random data): for every one-frame topic each frame is delivered, or
    counted by the controller or by the node, exactly once; nothing crashes."""
    channel = uuid.uuid4().hex
    node = Node(CanTransport(ROBOT, CanSettings("virtual", channel), name="fuzzed"), ROBOT, 9)
    vandal = can.Bus(interface="virtual", channel=channel)
    rng = random.Random(16)
    got: Counter[str] = Counter()
    single = [t for t in BUS_TOPICS if t.can.repeated is None]
    try:
        for topic in BUS_TOPICS:
            node.subscribe(topic, lambda msg, key, t=topic: got.__setitem__(t.name, got[t.name] + 1),
                           keyexpr=topic.keyexpr(ROBOT))
        sent: Counter[str] = Counter()
        for i in range(1500):
            kind = i % 3
            if kind == 0:
                arbitration_id, length = rng.randrange(2**29), rng.randrange(9)
            else:
                topic = rng.choice(single if kind == 1 else BUS_TOPICS)
                arbitration_id = FrameId(topic.can.code, rng.randrange(1, 6),
                                         rng.randrange(6)).pack()
                right = frame_length(topic.can, False)
                length = right if rng.random() < 0.8 else rng.randrange(9)
            fid = FrameId.unpack(arbitration_id)
            t = next((t for t in single if fid and t.can.code == fid.code), None)
            sent[t.name if t else "other"] += 1
            vandal.send(can.Message(arbitration_id=arbitration_id, is_extended_id=True,
                                    data=_frame_data(length, rng)))

        def accounted(name: str) -> int:
            """Delivered, or dropped by the controller (frame) or the node (message)."""
            return (got[name] + sum(n for (t, _), n in node.transport.dropped.items() if t == name)
                    + sum(n for (t, _), n in node.dropped.items() if t == name))

        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and any(accounted(t.name) < sent[t.name]
                                                  for t in single):
            time.sleep(0.05)
        for t in single:
            assert accounted(t.name) == sent[t.name], (t.name, got, node.transport.dropped)
        assert sum(got.values()) > 0 and sum(node.transport.dropped.values()) > 0
    finally:
        vandal.shutdown()
        node.close()
