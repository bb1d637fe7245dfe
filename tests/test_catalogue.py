"""The message catalogue: keys, round trips, validation and CAN layouts."""

from __future__ import annotations

import math
import uuid

import pytest
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message

from bus.backends.local import LocalTransport
from bus.catalogue import (DRIVE, SENSES, JOINT_COMMAND, JOINT_STATE, SCHEMA_VERSION, TOPICS,
                           TRUTH, CanField, Plane, Topic, file_descriptor_set, module_of_key,
                           topic_of_key)
from bus.decoding import check_part, decode, decode_whole
from bus.errors import MalformedMessage
from bus.node import Node
from bus.proto import polybot_pb2 as pb

ROBOT = "grow"
BUS_TOPICS = [t for t in TOPICS if t.plane is Plane.BUS]

# The physical range each robot-bus data field must carry over CAN.
ANGLE = (-math.pi, math.pi)            # joint limits are at most 180 degrees
JOINT_SPEED = 10.0                     # rad/s, well above any commanded speed
FINEST_ENCODER_RAD = 2 * math.pi / 8192  # G3's encoder: CAN must not lose resolution


# Integer fields the catalogue bounds (plate faces, quarter turns, slots, IR sets), and
# their valid non-default values.
VALID = {"face": 1, "face_a": 1, "face_b": 1, "peer_face": 1, "orientation": 3,
         "n_detectors": 2, "slot": 1, "n_slots": 2, "action": 2}


def _fill(msg: Message, salt: int = 0) -> Message:
    """Give every non-header field a non-default value valid for the catalogue's checks."""
    for i, f in enumerate(msg.DESCRIPTOR.fields):
        if f.name == "header":
            continue
        if f.name in VALID and not f.is_repeated and msg.DESCRIPTOR.name != "Sense":
            setattr(msg, f.name, VALID[f.name])
            continue
        if msg.DESCRIPTOR.name == "IrSampleSet" and f.name == "values":
            getattr(msg, f.name).extend(range(3 + salt, 11 + salt))   # 4 emitters x 2 detectors
            continue
        n = i + salt
        if f.message_type is not None:
            if f.is_repeated:
                for j in range(2):
                    _fill(getattr(msg, f.name).add(), n + j)
            else:
                _fill(getattr(msg, f.name), n)
            continue
        if f.enum_type is not None:
            value: object = f.enum_type.values[-1].number
        elif f.type == FieldDescriptor.TYPE_BOOL:
            value = True
        elif f.type == FieldDescriptor.TYPE_STRING:
            value = f"text {n}"
        elif f.type == FieldDescriptor.TYPE_BYTES:
            value = bytes([n % 256])
        elif f.type in (FieldDescriptor.TYPE_FLOAT, FieldDescriptor.TYPE_DOUBLE):
            value = 0.25 + 0.125 * (n % 8)  # exact in float32, inside +-pi, positive
        elif f.type in (FieldDescriptor.TYPE_SINT32, FieldDescriptor.TYPE_SINT64,
                        FieldDescriptor.TYPE_INT32, FieldDescriptor.TYPE_INT64,
                        FieldDescriptor.TYPE_SFIXED32, FieldDescriptor.TYPE_SFIXED64):
            value = -(3 + n)
        else:
            value = 3 + n
        if f.is_repeated:
            getattr(msg, f.name).append(value)
        else:
            setattr(msg, f.name, value)
    return msg


def _encoded(msg: Message, **header: int) -> bytes:
    """``msg`` with a header (valid unless overridden), serialized."""
    msg.header.schema = header.get("schema", SCHEMA_VERSION)
    msg.header.src = header.get("src", 1)
    msg.header.stamp_ns = header.get("stamp_ns", 1000)
    return msg.SerializeToString()


# ------------------------------------------------------------- round trips
@pytest.mark.parametrize("topic", TOPICS, ids=lambda t: t.name)
def test_every_topic_round_trips_through_node_publish_and_decode(topic: Topic):
    transport = LocalTransport(channel=f"test-{uuid.uuid4()}")
    try:
        node = Node(transport, ROBOT, src=5)
        raw: list[tuple[str, bytes]] = []
        transport.subscribe(topic.keyexpr(ROBOT), lambda k, p: raw.append((k, p)))
        sent = []
        for stamp in (20_000_000, 40_000_000):
            node.stamp_ns = stamp
            msg = _fill(topic.message())
            node.publish(topic, msg, module=3)
            sent.append(msg)
    finally:
        transport.close()

    assert [k for k, _ in raw] == [topic.key(ROBOT, src=5, module=3)] * 2
    for seq, ((key, payload), msg) in enumerate(zip(raw, sent)):
        got = decode(topic, payload)
        assert type(got) is topic.message
        assert got == msg
        assert got.header.schema == SCHEMA_VERSION
        assert got.header.src == 5
        assert got.header.seq == seq
        assert got.header.stamp_ns == (seq + 1) * 20_000_000
        assert topic_of_key(key) is topic


def test_sequence_numbers_are_per_key():
    transport = LocalTransport(channel=f"test-{uuid.uuid4()}")
    try:
        node = Node(transport, ROBOT, src=0)
        seen: list[tuple[str, int]] = []
        transport.subscribe(
            JOINT_COMMAND.keyexpr(ROBOT),
            lambda k, p: seen.append((k, decode(JOINT_COMMAND, p).header.seq)))
        for module in (1, 2, 1, 1, 2):
            node.publish(JOINT_COMMAND, pb.JointCommand(target_module=module), module=module)
    finally:
        transport.close()
    k1, k2 = (JOINT_COMMAND.key(ROBOT, src=0, module=m) for m in (1, 2))
    assert seen == [(k1, 0), (k2, 0), (k1, 1), (k1, 2), (k2, 1)]


# ---------------------------------------------------------------- rejection
@pytest.mark.parametrize("topic", TOPICS, ids=lambda t: t.name)
@pytest.mark.parametrize("garbage", [b"\xff" * 11, b"\x0a\x05\x08", b"garbage!!"],
                         ids=["long-varint", "truncated", "text"])
def test_decode_rejects_garbage(topic: Topic, garbage: bytes):
    with pytest.raises(MalformedMessage) as info:
        decode(topic, garbage)
    assert info.value.topic == topic.name
    assert info.value.reason.startswith("undecodable")


@pytest.mark.parametrize("topic", TOPICS, ids=lambda t: t.name)
@pytest.mark.parametrize("schema", [0, SCHEMA_VERSION + 1])
def test_decode_rejects_other_schema_versions(topic: Topic, schema: int):
    payload = _encoded(_fill(topic.message()), schema=schema)
    with pytest.raises(MalformedMessage, match=f"schema version {schema}"):
        decode(topic, payload)


def test_decode_of_the_same_payload_again_gives_the_same_message_or_the_same_refusal():
    payload = _encoded(_fill(DRIVE.message()))
    first = decode(DRIVE, payload)
    assert decode(DRIVE, payload) is first
    assert decode(DRIVE, bytearray(payload)) is not first     # only immutable bytes are shared
    with pytest.raises(MalformedMessage):   # the same bytes read as another topic: read again
        decode(SENSES, payload)
    for _ in range(2):
        with pytest.raises(MalformedMessage, match="schema version 0"):
            decode(DRIVE, b"")


@pytest.mark.parametrize("topic", TOPICS, ids=lambda t: t.name)
def test_decode_rejects_a_missing_header(topic: Topic):
    with pytest.raises(MalformedMessage, match="schema version 0"):
        decode(topic, b"")


@pytest.mark.parametrize(
    ("topic", "field", "value"),
    [
        (JOINT_STATE, "angle_rad", math.nan),
        (JOINT_STATE, "angle_rad", math.inf),
        (JOINT_STATE, "velocity_rad_s", -math.inf),
        (JOINT_STATE, "target_rad", math.nan),
        (JOINT_COMMAND, "angle_rad", math.nan),
        (JOINT_COMMAND, "angle_rad", -math.inf),
        (JOINT_COMMAND, "max_speed_rad_s", math.nan),
        (DRIVE, "setpoint_rad", math.nan),
        (DRIVE, "torque_limit_nm", math.inf),
    ],
)
def test_decode_rejects_non_finite_values(topic: Topic, field: str, value: float):
    msg = _fill(topic.message())
    setattr(msg, field, value)
    with pytest.raises(MalformedMessage) as info:
        decode(topic, _encoded(msg))
    assert info.value.topic == topic.name
    assert field in info.value.reason


@pytest.mark.parametrize("angle", [3.5, -3.5, 2 * math.pi, -100.0])
def test_decode_rejects_out_of_turn_joint_commands(angle: float):
    msg = pb.JointCommand(target_module=2, epoch=1, angle_rad=angle, max_speed_rad_s=0.5)
    with pytest.raises(MalformedMessage, match="outside"):
        decode(JOINT_COMMAND, _encoded(msg))


def test_decode_rejects_negative_command_speed_and_drive_torque():
    cmd = pb.JointCommand(target_module=2, epoch=1, angle_rad=0.1, max_speed_rad_s=-1.0)
    with pytest.raises(MalformedMessage, match="max_speed_rad_s"):
        decode(JOINT_COMMAND, _encoded(cmd))
    drive = pb.Drive(tick=1, setpoint_rad=0.1, torque_limit_nm=-0.5)
    with pytest.raises(MalformedMessage, match="torque_limit_nm"):
        decode(DRIVE, _encoded(drive))


@pytest.mark.parametrize("short", ["pulse_off_local_ns", "pulse_face", "sample_detector",
                                   "sample_id"])
def test_decode_rejects_a_drive_whose_ir_arrays_differ_in_length(short: str):
    """Entry i of each packed array is one pulse (one request): a short array would pair
    the rest's entries with nothing."""
    drive = pb.Drive(tick=1, setpoint_rad=0.1, torque_limit_nm=0.5,
                     pulse_face=[1, 1], pulse_emitter=[0, 1], pulse_on_local_ns=[5, 9],
                     pulse_off_local_ns=[8, 12], sample_id=[1, 2], sample_face=[0, 0],
                     sample_detector=[0, 1], sample_at_local_ns=[6, 6])
    assert decode(DRIVE, _encoded(drive)).sample_id == [1, 2]
    del getattr(drive, short)[-1]
    with pytest.raises(MalformedMessage, match="inconsistent"):
        decode(DRIVE, _encoded(drive))


def test_decode_rejects_a_non_finite_truth_pose():
    truth = _fill(pb.Truth())
    truth.plates[1].qx = math.nan
    with pytest.raises(MalformedMessage, match="pose is not finite"):
        decode(TRUTH, _encoded(truth))


@pytest.mark.parametrize("angle", [0.0, 3.14, -3.14, math.pi / 2])
def test_decode_accepts_joint_commands_within_a_turn(angle: float):
    msg = pb.JointCommand(target_module=2, epoch=1, angle_rad=angle, max_speed_rad_s=0.0)
    assert decode(JOINT_COMMAND, _encoded(msg)).angle_rad == pytest.approx(angle, abs=1e-6)
@pytest.mark.parametrize("angle", [math.pi, -math.pi])
def test_decode_accepts_a_joint_command_at_half_a_turn(angle: float):
    msg = pb.JointCommand(target_module=2, epoch=1, angle_rad=angle, max_speed_rad_s=0.5)
    assert decode(JOINT_COMMAND, _encoded(msg)).angle_rad == pytest.approx(angle, abs=1e-6)


# --------------------------------------------------------------------- keys
@pytest.mark.parametrize("topic", TOPICS, ids=lambda t: t.name)
@pytest.mark.parametrize("robot", ["grow", "other-bot"])
def test_topic_of_key_maps_concrete_keys_back(topic: Topic, robot: str):
    key = topic.key(robot, src=9, module=17)
    assert "{" not in key and "*" not in key
    assert key.startswith(f"polybot/{robot}/{topic.plane.value}/")
    assert topic_of_key(key) is topic
    if "{module}" in topic.path:
        assert module_of_key(key) == 17
    if topic.sender == "src":
        assert topic.sender_of(key) == 9, "a robot-bus key names its sender"
    elif topic.sender == "module":
        assert topic.sender_of(key) == 17


@pytest.mark.parametrize("key", [
    "polybot/grow/bus/unknown/3",
    "polybot/grow/bus/joint_state",
    "polybot/grow/bus/joint_state/3/extra",
    "polybot/grow/bus/mission",
    "polybot/grow/bus/joint_cmd/3",
    "polybot/grow/live/module/3",
    "other/grow/bus/mission",
    "polybot/grow/hw/3/unknown",
])
def test_topic_of_key_returns_none_outside_the_catalogue(key: str):
    assert topic_of_key(key) is None


def test_topic_names_and_keys_are_distinct():
    assert len({t.name for t in TOPICS}) == len(TOPICS)
    assert len({t.key(ROBOT, src=1, module=1) for t in TOPICS}) == len(TOPICS)


def test_keyexpr_covers_every_module_of_a_robot():
    assert JOINT_STATE.keyexpr(ROBOT) == "polybot/grow/bus/joint_state/*"
    assert JOINT_STATE.key(ROBOT, src=3) == "polybot/grow/bus/joint_state/3"
    assert JOINT_COMMAND.keyexpr(ROBOT, module=4) == "polybot/grow/bus/joint_cmd/*/4"
    assert JOINT_COMMAND.key(ROBOT, src=1, module=4) == "polybot/grow/bus/joint_cmd/1/4"


def test_every_robot_bus_key_names_its_sender():
    """Access control lets an identity publish only keys that name it (docs/hosts.md)."""
    for topic in TOPICS:
        if topic.plane.value == "bus":
            assert topic.sender == "src" and topic.path.split("/")[1] == "{src}", topic.name
    assert DRIVE.sender == "module" and SENSES.sender is None


# --------------------------------------------------------------- CAN layouts
def _can_range(f: CanField) -> tuple[float, float]:
    if f.signed:
        return -(2 ** (f.bits - 1)) * f.lsb, (2 ** (f.bits - 1) - 1) * f.lsb
    return 0.0, (2**f.bits - 1) * f.lsb


def _physical_range(topic: Topic, name: str) -> tuple[float, float]:
    """What a data field must carry, from its name and proto type."""
    if name == "seq":
        return 0, 255  # wraps; at least a byte so that gaps are visible
    if name == "frame":
        return 0, 4    # an IR sample set of 16 values takes 4 frames
    if name in ("cycle", "slot"):
        return 0, 15   # wrapping counters: enough to pair sets and name a slot
    if name in ("face", "face_a", "face_b"):
        return 0, 1    # plate A or B
    if name == "orientation":
        return 0, 3    # quarter turns
    if name == "n_detectors":
        return 0, 4
    if name == "values":
        return 0, 1023  # the 10-bit ADC
    if name.endswith("_c"):
        return -40.0, 200.0   # SMA wire temperature, degrees C
    if name == "phase_us":
        return 0, 10_000_000  # a cycle of up to 10 s
    if name == "slot_us":
        return 0, 50_000
    if name in ("value", "limit"):
        return -3000.0, 3000.0   # a failure's figures: mm, degrees, counts, seconds
    field_ = topic.message.DESCRIPTOR.fields_by_name[name]
    if field_.type == FieldDescriptor.TYPE_BOOL:
        return 0, 1
    field = topic.message.DESCRIPTOR.fields_by_name[name]
    if field.enum_type is not None:
        return 0, max(v.number for v in field.enum_type.values)
    if name == "flags":  # a bit set of JointFlags
        bits = 0
        for value in pb.JointFlags.values():
            bits |= value
        return 0, bits
    if name.endswith("_rad_s"):
        return (0.0 if name.startswith("max_") else -JOINT_SPEED), JOINT_SPEED
    if name.endswith("_rad"):
        return ANGLE
    if field.type in (FieldDescriptor.TYPE_UINT32, FieldDescriptor.TYPE_UINT64):
        return 0, 255  # epochs and counters: at least a byte
    raise AssertionError(f"{topic.name}.{name}: no physical range known to this test; add one")


def test_every_robot_bus_topic_has_a_can_layout_with_a_unique_code():
    assert BUS_TOPICS, "the catalogue has no robot-bus topic"
    for topic in BUS_TOPICS:
        assert topic.can is not None, f"{topic.name} has no CanLayout"
    codes = [t.can.code for t in BUS_TOPICS]
    assert len(set(codes)) == len(codes), codes
    assert all(0 < c < 256 for c in codes), codes  # an 8-bit topic code in the CAN id


@pytest.mark.parametrize("topic", BUS_TOPICS, ids=lambda t: t.name)
def test_can_layout_fits_one_classic_frame(topic: Topic):
    layout = topic.can
    assert layout.data_bits <= 64
    rep = layout.repeated.bits * layout.per_frame if layout.repeated else 0
    assert layout.data_bits == sum(f.bits for f in layout.data) + rep
    if layout.repeated:  # streamed over frames numbered by a `frame` field
        assert layout.per_frame > 0 and "frame" in [f.name for f in layout.data]
        assert layout.frames(16) <= 2 ** next(f.bits for f in layout.data if f.name == "frame")
    assert all(f.bits > 0 and f.lsb > 0 for f in layout.data)
    names = [f.name for f in layout.data]
    assert len(set(names)) == len(names), names
    # 29-bit id: 8-bit code, 8-bit source, 8-bit destination
    assert layout.id_fields[0] == "src"
    assert len(layout.id_fields) <= 2
    assert not set(layout.id_fields) & set(names)


@pytest.mark.parametrize("topic", BUS_TOPICS, ids=lambda t: t.name)
def test_can_layout_places_every_field(topic: Topic):
    layout = topic.can
    proto_fields = {f.name for f in topic.message.DESCRIPTOR.fields} - {"header"}
    placed = set(layout.id_fields) | {f.name for f in layout.data}
    if layout.repeated:
        placed.add(layout.repeated.name)
        assert topic.message.DESCRIPTOR.fields_by_name[layout.repeated.name].is_repeated
    missing = proto_fields - placed
    assert not missing, f"{topic.name}: {sorted(missing)} have no place in the CAN frame"
    unknown = placed - proto_fields - {"src", "seq", "frame"}
    assert not unknown, f"{topic.name}: {sorted(unknown)} are not fields of the message"
    assert "src" in layout.id_fields
    assert "src" not in {f.name for f in layout.data}
    assert not {"schema", "stamp_ns"} & placed  # a CAN receiver stamps on arrival
    for name in layout.id_fields:
        if name != "src":  # ids go into 8 bits of the identifier
            field = topic.message.DESCRIPTOR.fields_by_name[name]
            assert field.type == FieldDescriptor.TYPE_UINT32


@pytest.mark.parametrize("topic", BUS_TOPICS, ids=lambda t: t.name)
def test_can_field_ranges_cover_the_physical_ranges(topic: Topic):
    fields = list(topic.can.data) + ([topic.can.repeated] if topic.can.repeated else [])
    for f in fields:
        low, high = _physical_range(topic, f.name)
        can_low, can_high = _can_range(f)
        assert can_low <= low and high <= can_high, (
            f"{topic.name}.{f.name}: CAN carries [{can_low:g}, {can_high:g}], "
            f"needs [{low:g}, {high:g}]")
        if f.name.endswith("_rad"):
            assert f.lsb <= FINEST_ENCODER_RAD, f"{topic.name}.{f.name} loses encoder resolution"
        if f.name not in ("seq", "value", "limit") and not f.name.endswith(("_rad", "_rad_s", "_c")):
            assert f.lsb == 1.0 and not f.signed, f"{topic.name}.{f.name} is an integer field"


def test_can_range_helper():
    assert _can_range(CanField("x", 8)) == (0, 255)
    assert _can_range(CanField("x", 8, signed=True)) == (-128, 127)
    assert _can_range(CanField("x", 16, 1e-4, True)) == pytest.approx((-3.2768, 3.2767))


# -------------------------------------------------------------- descriptors
def test_file_descriptor_set_holds_the_catalogue():
    fds = descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set())
    files = {f.name: f for f in fds.file}
    polybot = [f for name, f in files.items() if name.endswith("polybot.proto")]
    assert len(polybot) == 1, list(files)
    proto = polybot[0]
    assert proto.package == "polybot.v1"
    # self-contained, so that a log reader can decode without other files
    assert all(dep in files for dep in proto.dependency)
    names = {f"{proto.package}.{m.name}" for m in proto.message_type}
    for topic in TOPICS:
        assert topic.schema_name in names


def test_a_frames_parts_are_checked_by_the_receiver_that_takes_one():
    """decode checks the frame; each module checks its own part (check_part), so a bad part
    of another module's does not cost, or stop, this one."""
    frame = pb.SenseFrame(tick=3, period_ns=20_000_000)
    frame.senses.add(module=1, clock_rate=1.0)
    frame.senses.add(module=2, clock_rate=float("nan"))
    frame.header.schema = SCHEMA_VERSION
    msg = decode(SENSES, frame.SerializeToString())
    good, bad = msg.senses
    assert check_part(SENSES, good) is None
    assert check_part(SENSES, bad) == "non-finite clock of module 2 (0.0, nan)"
    with pytest.raises(MalformedMessage, match=r"non-finite clock of module 2 \(0\.0, nan\)"):
        decode_whole(SENSES, frame.SerializeToString())
    bad.clock_rate = 1.0
    bad.photo_id.extend([4, 5])
    bad.photo_counts.append(300)
    assert check_part(SENSES, bad) == "inconsistent photo arrays of module 2: 2 ids, 1 counts"
    bad.photo_counts.append(301)
    assert check_part(SENSES, bad) is None
    bad.latches.add(face=0, temperature_c=float("inf"))
    assert check_part(SENSES, bad).startswith("non-finite")
    frame.senses.add(module=1)
    with pytest.raises(MalformedMessage, match="two parts for module 1"):
        decode(SENSES, frame.SerializeToString())
