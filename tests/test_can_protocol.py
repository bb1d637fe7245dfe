"""The robot bus's CAN protocol: identifiers, frames, bits on the wire, the DBC."""

from __future__ import annotations

import math

import pytest
from google.protobuf.message import Message
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus.can.arbitration import ArbitratedBus
from bus.can.bits import crc15, frame_bits, stuff_bits
from bus.can.codec import (BUS_TOPICS, FrameDecoder, FrameEncoder, accepted_range, frame_length,
                           raw_range)
from bus.can.dbc import DBC_PATH, FD_DBC_PATH, dbc_text, load_dbc
from bus.can.identifier import CODE_MASK, FrameId
from bus.can.load import LoadMeter
from bus.catalogue import (IR_SAMPLES, JOINT_COMMAND, JOINT_STATE, LATCH_COMMAND, PHASE,
                           SLOT_SYNC, CanField, Topic)
from bus.errors import MalformedMessage
from bus.proto import polybot_pb2 as pb


# ---------------------------------------------------------------- identifier
def test_identifier_layout_round_trips_and_refuses_reserved_bits():
    fid = FrameId(0x14, 1, 3)
    assert fid.pack() == (0x14 << 21) | (1 << 13) | (3 << 5)
    assert FrameId.unpack(fid.pack()) == fid
    assert fid.pack() & CODE_MASK == 0x14 << 21
    assert FrameId.unpack(fid.pack() | 1) is None          # a reserved bit: not one of ours
    assert FrameId.unpack(1 << 29) is None                 # beyond 29 bits
    with pytest.raises(ValueError):
        FrameId(0x14, 256).pack()


def test_safety_traffic_wins_arbitration():
    """Latches and joint commands, then elections, then state, then IR (lowest id wins)."""
    code = {t.name: t.can.code for t in BUS_TOPICS}
    assert code["slot_sync"] < code["latch_cmd"] < code["joint_cmd"] < code["election"]
    assert code["election"] < min(code[n] for n in ("slot_assign", "mission", "phase", "topology"))
    assert max(code[n] for n in ("slot_assign", "mission", "phase", "topology")) \
        < code["latch"] < code["joint_state"] < code["ir"]
    assert code["ir"] == max(code.values())


# ----------------------------------------------------------------- bits
def test_bit_counts_of_extended_and_standard_frames():
    # 8 data bytes: 131 bits unstuffed (with the 3-bit interframe space), 160 at worst
    worst_ext = frame_bits(0x1ABCDE01 & 0x1FFFFFE0, bytes(range(8)))
    assert worst_ext.worst == 160
    assert 131 <= worst_ext.actual <= 160
    std = frame_bits(0x123, bytes(8), extended=False)
    assert std.worst == 135 and 111 <= std.actual <= 135
    assert frame_bits(0, b"").worst == 67 + (54 - 1) // 4


def test_stuffing_counts_what_a_transmitter_inserts():
    assert stuff_bits([0] * 4) == 0
    assert stuff_bits([0] * 5) == 1
    assert stuff_bits([0] * 10) == 2            # the stuff bit breaks the run, a new one starts
    assert stuff_bits([0, 0, 0, 0, 0, 1, 1, 1, 1]) == 2   # stuffed 1 joins the four 1s
    assert stuff_bits([0, 1] * 20) == 0
    assert crc15([]) == 0 and 0 < crc15([1, 0, 1]) < 1 << 15


def test_fd_frame_is_longer_but_carries_a_whole_ir_set():
    classic = frame_bits(0x0C000000, bytes(8))
    fd = frame_bits(0x0C000000, bytes(32), fd=True)
    assert fd.actual > classic.actual
    assert fd.actual < 4 * classic.actual          # one FD frame beats four classic ones
    brs = frame_bits(0x0C000000, bytes(32), fd=True, bitrate_switch=True)
    assert brs.duration_ns(1_000_000, 4_000_000) < fd.duration_ns(1_000_000)


# ------------------------------------------------------------ codec and DBC
def _field_values(topic: Topic):
    """A strategy of messages with every CAN-carried field inside its accepted range."""
    layout = topic.can

    def value(f: CanField):
        low, high = accepted_range(topic, f)
        lo, hi = math.ceil(low / f.lsb), math.floor(high / f.lsb)
        return st.integers(lo, hi).map(lambda raw: raw * f.lsb if f.lsb != 1 else raw)

    fields = {f.name: value(f) for f in layout.data if f.name != "frame"}
    ids = {"src": st.integers(0, 255)}
    if "target_module" in layout.id_fields:
        ids["target_module"] = st.integers(0, 255)
    strategy = st.fixed_dictionaries({**fields, **ids})
    if layout.repeated is None:
        return strategy.map(lambda d: (d, []))
    count_field, scale = layout.items_per

    def with_items(d: dict):
        n = int(d[count_field]) * scale
        return st.tuples(st.just(d), st.lists(value(layout.repeated), min_size=n, max_size=n))

    return strategy.flatmap(with_items)


def _message(topic: Topic, values: dict, items: list) -> Message:
    msg = topic.message()
    msg.header.src, msg.header.seq = values["src"], values.get("seq", 0)
    descriptor = topic.message.DESCRIPTOR.fields_by_name
    for name, v in values.items():
        if name in ("src", "seq"):
            continue
        if descriptor[name].cpp_type == descriptor[name].CPPTYPE_BOOL:
            v = bool(v)
        setattr(msg, name, v)
    if items:
        getattr(msg, topic.can.repeated.name).extend(int(v) for v in items)
    return msg


def _same(topic: Topic, ours: Message, theirs: dict, index: int, per: int) -> None:
    for f in topic.can.data:
        got = theirs[f.name]
        if f.name == "frame":
            assert got == index
        elif f.name == "seq":
            assert got == ours.header.seq
        else:
            assert got == pytest.approx(float(getattr(ours, f.name)), abs=f.lsb / 2 + 1e-9), f.name
    if topic.can.repeated is not None:
        values = list(getattr(ours, topic.can.repeated.name))
        chunk = values[index * per:(index + 1) * per]
        for i, v in enumerate(chunk):
            assert theirs[f"{topic.can.repeated.name}_{i}"] == v


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
@pytest.mark.parametrize("topic", BUS_TOPICS, ids=lambda t: t.name)
def test_cantools_decodes_what_the_backend_sends_as_the_project_does(topic: Topic, fd: bool):
    db = load_dbc(FD_DBC_PATH if fd else DBC_PATH)

    @settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(_field_values(topic))
    def check(case):
        values, items = case
        msg = _message(topic, values, items)
        frames = FrameEncoder(fd).encode(topic, msg)
        decoder = FrameDecoder()
        per = (topic.can.per_fd_frame if fd else topic.can.per_frame) or 1
        decoded = None
        for index, frame in enumerate(frames):
            assert len(frame.data) == frame_length(topic.can, fd)
            dbc_message = db.get_message_by_frame_id(frame.arbitration_id)
            assert dbc_message.name == topic.name
            _same(topic, msg, dbc_message.decode(frame.data, decode_choices=False), index, per)
            decoded = decoder.feed(frame.arbitration_id, frame.data, fd)
        assert decoded is not None and decoded.topic is topic
        ours = decoded.message
        assert ours.header.src == msg.header.src
        for f in topic.can.data:
            if f.name not in ("frame", "seq"):
                assert float(getattr(ours, f.name)) == pytest.approx(
                    float(getattr(msg, f.name)), abs=f.lsb / 2 + 1e-6)
        if topic.can.repeated is not None:
            assert list(getattr(ours, topic.can.repeated.name)) == items

    check()


def test_checked_in_dbc_follows_the_catalogue():
    """`polybot can dbc` (and `--fd`) regenerates these; a catalogue change needs only that."""
    for path, fd in ((DBC_PATH, False), (FD_DBC_PATH, True)):
        fix = "polybot can dbc" + (" --fd" if fd else "")
        assert path.read_bytes() == dbc_text(fd).encode(), f"{path.name} is stale: run `{fix}`"


def test_an_ir_set_takes_four_classic_frames_or_one_fd_frame():
    msg = pb.IrSampleSet(face=1, slot=3, cycle=7, n_detectors=4, values=list(range(0, 1600, 100)))
    msg.header.src = 7
    assert len(FrameEncoder(False).encode(IR_SAMPLES, msg)) == 4
    (fd,) = FrameEncoder(True).encode(IR_SAMPLES, msg)
    assert len(fd.data) == 32
    g2 = pb.IrSampleSet(n_detectors=2, values=list(range(8)))
    assert len(FrameEncoder(False).encode(IR_SAMPLES, g2)) == 2


def test_values_beyond_a_field_saturate_and_are_counted():
    enc = FrameEncoder()
    msg = pb.JointState(angle_rad=0.1, velocity_rad_s=99.0, target_rad=float("nan"))
    (frame,) = enc.encode(JOINT_STATE, msg)
    assert enc.saturated == 2
    out = FrameDecoder().feed(frame.arbitration_id, frame.data).message
    assert out.velocity_rad_s == pytest.approx(raw_range(JOINT_STATE.can.data[1])[1] * 1e-3)
    assert out.target_rad == 0.0


@pytest.mark.parametrize("case,reason", [
    ("unknown id", "unknown identifier"),
    ("reserved bit", "unknown identifier"),
    ("short", "wrong length"),
    ("bad enum", "out-of-range phase"),
    ("bad face", "out-of-range face"),
    ("out of sequence", "out of sequence"),
])
def test_frames_that_cannot_be_placed_are_refused_with_a_reason(case: str, reason: str):
    cmd = pb.LatchCommand(target_module=3, epoch=1, face=1, action=pb.LATCH_ACTION_OPEN)
    (latch,) = FrameEncoder().encode(LATCH_COMMAND, cmd)
    (ph,) = FrameEncoder().encode(PHASE, pb.PhaseReport(epoch=1, phase=pb.LONG_RANGE))
    assert [f.name for f in PHASE.can.data[:2]] == ["epoch", "phase"] and PHASE.can.data[0].bits == 8
    ir = FrameEncoder().encode(IR_SAMPLES, pb.IrSampleSet(n_detectors=4, values=[1] * 16))
    frames = {
        "unknown id": (FrameId(0xEE, 1).pack(), latch.data),
        "reserved bit": (latch.arbitration_id | 2, latch.data),
        "short": (latch.arbitration_id, latch.data[:3]),
        "bad enum": (ph.arbitration_id, ph.data[:1] + bytes([ph.data[1] | 0x07]) + ph.data[2:]),
        "bad face": (latch.arbitration_id, latch.data[:2] + bytes([5]) + latch.data[3:]),
        "out of sequence": (ir[2].arbitration_id, ir[2].data),
    }
    decoder = FrameDecoder()
    with pytest.raises(MalformedMessage, match=reason):
        decoder.feed(*frames[case])
    assert decoder.feed(latch.arbitration_id, latch.data).message.face == 1   # and goes on


def test_commands_carry_their_destination_in_the_identifier():
    cmd = pb.JointCommand(target_module=5, epoch=2, angle_rad=-0.25, max_speed_rad_s=0.3)
    cmd.header.src = 1
    (frame,) = FrameEncoder().encode(JOINT_COMMAND, cmd)
    assert FrameId.unpack(frame.arbitration_id) == FrameId(JOINT_COMMAND.can.code, 1, 5)
    decoded = FrameDecoder().feed(frame.arbitration_id, frame.data)
    assert decoded.module == 5 and decoded.message.target_module == 5
    assert decoded.message.angle_rad == pytest.approx(-0.25, abs=1e-4)


# ------------------------------------------------------- arbitration, load
def test_lowest_identifier_goes_first_and_a_busy_bus_delays():
    bus = ArbitratedBus()
    for ident in (0x300, 0x100, 0x200):
        bus.offer(0, ident, 1000, ident)
    bus.offer(500, 0x050, 1000, 0x050)                     # arrives while 0x100 transmits
    out = bus.run_until(10_000)
    assert [t.item for t in out] == [0x100, 0x050, 0x200, 0x300]
    assert [t.sof_ns for t in out] == [0, 1000, 2000, 3000]
    bus.offer(10_000, 0x1, 1000, "late")
    assert bus.run_until(10_500) == []                     # its last bit is not on yet
    assert [t.item for t in bus.run_until(11_000)] == ["late"]


def test_bus_load_counts_busy_time_per_window_and_topic():
    meter = LoadMeter(1_000_000)
    bits = frame_bits(SLOT_SYNC.can.code << 21, bytes(8))
    for i in range(10):
        meter.add(i * 10_000_000, "slot_sync", bits)       # ten frames in the first 100 ms
    s = meter.summary(duration_ns=1_000_000_000)
    assert s["frames"] == 10 and s["frames_per_s"] == 10.0
    assert s["load"]["peak_100ms"] == pytest.approx(10 * bits.actual / 1e5, abs=1e-4)
    assert s["load"]["mean"] == pytest.approx(10 * bits.actual / 1e6, abs=1e-4)
    assert s["load_worst_case_stuffing"]["mean"] >= s["load"]["mean"]
    assert set(s["topics"]) == {"slot_sync"}
