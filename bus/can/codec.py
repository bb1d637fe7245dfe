"""Robot-bus messages to CAN frames and back, driven by the catalogue's layouts.

A layout's data fields pack little-endian from bit 0 upward, in the order
the layout lists them (the order the DBC's signals start in). A value is
``round(value / lsb)`` counts; beyond its field's range it saturates on
the way out (counted in :attr:`FrameEncoder.saturated`). A message with a
repeated field (an IR sample set) streams it over frames numbered by their
``frame`` field, ``per_frame`` items each (all in one frame on CAN FD).

The receiver's :class:`FrameDecoder` rebuilds the protobuf message with
``header.src`` and ``header.seq`` from the frame and no stamp (the caller
stamps it on arrival); a frame it cannot place raises
:class:`~bus.errors.MalformedMessage` (unknown identifier, wrong length,
out-of-range value, frame out of sequence): the caller counts and drops it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from google.protobuf.message import Message

from bus.can.identifier import FrameId
from bus.catalogue import SCHEMA_VERSION, TOPICS, CanField, CanLayout, Plane, Topic
from bus.errors import MalformedMessage

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
HEADER_FIELDS = ("seq", "frame")   # data fields that are not fields of the message

BUS_TOPICS: tuple[Topic, ...] = tuple(t for t in TOPICS if t.plane is Plane.BUS and t.can)
_BY_CODE = {t.can.code: t for t in BUS_TOPICS if t.can is not None}


def fd_length(n_bytes: int) -> int:
    """The smallest CAN FD data length that holds ``n_bytes``."""
    for length in FD_LENGTHS:
        if length >= n_bytes:
            return length
    raise ValueError(f"{n_bytes} bytes do not fit one CAN FD frame (64 at most)")


def topic_of_code(code: int) -> Topic | None:
    return _BY_CODE.get(code)


def per_frame(layout: CanLayout, fd: bool) -> int:
    """Items of the repeated field in one frame."""
    return layout.per_fd_frame if fd and layout.per_fd_frame else layout.per_frame


def frame_length(layout: CanLayout, fd: bool) -> int:
    """Data bytes of every frame of this layout (frames are fixed-length, padded with 0)."""
    bits = sum(f.bits for f in layout.data)
    if layout.repeated is not None:
        bits += layout.repeated.bits * per_frame(layout, fd)
    n = -(-bits // 8)
    return fd_length(n) if fd else n


def enum_limit(topic: Topic, name: str) -> int | None:
    """The largest defined value of an enum field, or None for other fields."""
    descriptor = topic.message.DESCRIPTOR.fields_by_name.get(name)
    if descriptor is None or descriptor.enum_type is None:
        return None
    return max(v.number for v in descriptor.enum_type.values)


def raw_range(f: CanField) -> tuple[int, int]:
    if f.signed:
        return -(1 << (f.bits - 1)), (1 << (f.bits - 1)) - 1
    return 0, (1 << f.bits) - 1


def accepted_range(topic: Topic, f: CanField) -> tuple[float, float]:
    """Physical values a receiver accepts for ``f`` (the DBC's minimum and maximum)."""
    low, high = raw_range(f)
    limit = f.limit if f.limit is not None else enum_limit(topic, f.name)
    top = high * f.lsb if limit is None else min(limit, high * f.lsb)
    return low * f.lsb, top


def _to_raw(f: CanField, value: float, wrap: bool) -> tuple[int, bool]:
    """Counts for ``value``; True when it had to saturate."""
    low, high = raw_range(f)
    if not math.isfinite(value):
        return 0, True
    raw = int(round(value / f.lsb))
    if wrap:
        return raw % (1 << f.bits), False
    if raw < low or raw > high:
        return min(max(raw, low), high), True
    return raw, False


def _pack(fields: list[tuple[CanField, int]]) -> int:
    word, offset = 0, 0
    for f, raw in fields:
        word |= (raw & ((1 << f.bits) - 1)) << offset
        offset += f.bits
    return word


def _unpack(fields: tuple[CanField, ...], word: int, offset: int = 0) -> tuple[list[int], int]:
    out = []
    for f in fields:
        raw = (word >> offset) & ((1 << f.bits) - 1)
        if f.signed and raw >= 1 << (f.bits - 1):
            raw -= 1 << f.bits
        out.append(raw)
        offset += f.bits
    return out, offset


@dataclass(frozen=True)
class Frame:
    """One CAN frame as the codec makes it."""

    arbitration_id: int
    data: bytes
    fd: bool = False


class FrameEncoder:
    """Encodes catalogue messages into frames (classic CAN, or CAN FD)."""

    def __init__(self, fd: bool = False) -> None:
        self.fd = fd
        self.saturated = 0   # values beyond their field's range, sent at its edge

    def encode(self, topic: Topic, msg: Message) -> list[Frame]:
        layout = topic.can
        if layout is None:
            raise ValueError(f"{topic.name} has no CAN layout: it does not travel on the robot bus")
        dst = getattr(msg, "target_module") if "target_module" in layout.id_fields else 0
        arbitration_id = FrameId(layout.code, msg.header.src, dst).pack()
        length = frame_length(layout, self.fd)
        items: list[float] = []
        if layout.repeated is not None:
            items = list(getattr(msg, layout.repeated.name))
        n = per_frame(layout, self.fd)
        count = max(1, -(-len(items) // n)) if layout.repeated is not None else 1
        frames = []
        for index in range(count):
            fields = []
            for f in layout.data:
                if f.name == "seq":
                    value: float = msg.header.seq
                elif f.name == "frame":
                    value = index
                else:
                    value = float(getattr(msg, f.name))
                raw, clipped = _to_raw(f, value, wrap=f.name == "seq")
                self.saturated += clipped
                fields.append((f, raw))
            if layout.repeated is not None:
                chunk = items[index * n:(index + 1) * n]
                for value in chunk + [0] * (n - len(chunk)):
                    raw, clipped = _to_raw(layout.repeated, value, wrap=False)
                    self.saturated += clipped
                    fields.append((layout.repeated, raw))
            frames.append(Frame(arbitration_id, _pack(fields).to_bytes(length, "little"), self.fd))
        return frames


@dataclass
class Decoded:
    """A whole message rebuilt from its frames (``header.stamp_ns`` still 0)."""

    topic: Topic
    module: int          # the module the key names: destination for commands, else the source
    message: Message
    frames: int = 1
    stamp_ns: int = 0    # the stamp given with its first frame


@dataclass
class _Partial:
    msg: Message
    expected: int
    stamp_ns: int
    items: list[float] = field(default_factory=list)
    next_frame: int = 1


class FrameDecoder:
    """Rebuilds messages from received frames; one per receiver (it holds partial messages)."""

    def __init__(self) -> None:
        self._partial: dict[tuple[int, int], _Partial] = {}
        self._skipped: set[tuple[int, int]] = set()

    def skip(self, arbitration_id: int) -> None:
        """Pass over a frame nobody here listens to (its stream's next frames may follow)."""
        fid = FrameId.unpack(arbitration_id)
        if fid is not None:
            self._partial.pop((fid.src, fid.code), None)
            self._skipped.add((fid.src, fid.code))

    def feed(self, arbitration_id: int, data: bytes, fd: bool = False,
             stamp_ns: int = 0) -> Decoded | None:
        """The message this frame completes, None while one is incomplete; raise to drop it.

        ``stamp_ns`` is when the frame arrived; a message keeps its first frame's.
        """
        fid = FrameId.unpack(arbitration_id)
        topic = topic_of_code(fid.code) if fid is not None else None
        if fid is None or topic is None or topic.can is None:
            raise MalformedMessage("can", f"unknown identifier 0x{arbitration_id:08X}")
        layout = topic.can
        expected = frame_length(layout, fd)
        if len(data) != expected:
            raise MalformedMessage(topic.name, f"wrong length {len(data)} bytes, expected "
                                   f"{expected} ({'CAN FD' if fd else 'classic CAN'})")
        word = int.from_bytes(data, "little")
        raws, offset = _unpack(layout.data, word)
        values: dict[str, float] = {}
        for f, raw in zip(layout.data, raws):
            value = raw * f.lsb
            low, high = accepted_range(topic, f)
            if f.name not in HEADER_FIELDS and not low - f.lsb / 2 <= value <= high + f.lsb / 2:
                raise MalformedMessage(topic.name, f"out-of-range {f.name} {value:g} "
                                       f"(accepted {low:g}..{high:g})")
            values[f.name] = value
        if layout.repeated is None:
            return Decoded(topic, self._key_module(topic, fid), self._message(topic, fid, values),
                           1, stamp_ns)
        rep = layout.repeated
        items, _ = _unpack((rep,) * per_frame(layout, fd), word, offset)
        key = (fid.src, fid.code)
        index = int(values["frame"])
        if index and key in self._skipped and key not in self._partial:
            return None         # the rest of a message this receiver began to ignore
        self._skipped.discard(key)
        if index == 0:
            count_field, scale = layout.items_per
            total = int(values[count_field]) * scale
            self._partial[key] = _Partial(self._message(topic, fid, values), total, stamp_ns)
        partial = self._partial.get(key)
        if partial is None or (index and index != partial.next_frame):
            self._partial.pop(key, None)
            raise MalformedMessage(topic.name, f"frame {index} out of sequence from module "
                                   f"{fid.src}")
        partial.next_frame = index + 1
        partial.items.extend(v * rep.lsb for v in items)
        if len(partial.items) < partial.expected:
            return None
        del self._partial[key]
        getattr(partial.msg, rep.name).extend(
            int(v) if rep.lsb == 1 else v for v in partial.items[:partial.expected])
        return Decoded(topic, self._key_module(topic, fid), partial.msg, partial.next_frame,
                       partial.stamp_ns)

    @staticmethod
    def _key_module(topic: Topic, fid: FrameId) -> int:
        return fid.dst if "target_module" in topic.can.id_fields else fid.src

    @staticmethod
    def _message(topic: Topic, fid: FrameId, values: dict[str, float]) -> Message:
        msg = topic.message()
        msg.header.schema = SCHEMA_VERSION
        msg.header.src = fid.src
        msg.header.seq = int(values.get("seq", 0))
        if "target_module" in topic.can.id_fields:
            msg.target_module = fid.dst
        descriptor = topic.message.DESCRIPTOR.fields_by_name
        for name, value in values.items():
            if name in HEADER_FIELDS:
                continue
            kind = descriptor[name].cpp_type
            if kind == descriptor[name].CPPTYPE_BOOL:
                setattr(msg, name, bool(value))
            elif kind in (descriptor[name].CPPTYPE_FLOAT, descriptor[name].CPPTYPE_DOUBLE):
                setattr(msg, name, value)
            else:
                setattr(msg, name, int(round(value)))
        return msg
