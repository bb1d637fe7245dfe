"""The robot bus as a DBC file, generated from the catalogue with cantools.

One DBC message per robot-bus topic, its frame id the topic code in the
identifier's top byte with source and destination 0 (``bus/can/identifier.py``):
a tool reads our frames by masking the identifier with ``CODE_MASK``
(``cantools.database.load_file(path, frame_id_mask=0x1FE00000)``; SavvyCAN
and Vector tools: the same mask). Signals are the layout's data fields,
little-endian from bit 0, with their scale, sign and accepted range; a
repeated field is ``values_0`` .. ``values_{n-1}``, the items of the frame
its ``frame`` signal numbers. ``polybot can dbc`` writes it;
``tests/test_can_protocol.py`` fails when the checked-in file is stale.
"""

from __future__ import annotations

from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Signal
from cantools.database.conversion import BaseConversion

from bus.can.codec import BUS_TOPICS, accepted_range, frame_length, per_frame
from bus.can.identifier import CODE_MASK, dbc_frame_id
from bus.catalogue import CanField, Topic

DBC_PATH = Path(__file__).with_name("polybot.dbc")
FD_DBC_PATH = Path(__file__).with_name("polybot_fd.dbc")
NODE = "module"


def _signal(topic: Topic, f: CanField, start: int, name: str | None = None) -> Signal:
    low, high = accepted_range(topic, f)
    return Signal(name or f.name, start, f.bits, "little_endian", f.signed,
                  conversion=BaseConversion.factory(scale=f.lsb, offset=0),
                  minimum=low, maximum=high, receivers=[NODE])


def message_of(topic: Topic, fd: bool) -> Message:
    layout = topic.can
    assert layout is not None
    signals, offset = [], 0
    for f in layout.data:
        signals.append(_signal(topic, f, offset))
        offset += f.bits
    if layout.repeated is not None:
        for i in range(per_frame(layout, fd)):
            signals.append(_signal(topic, layout.repeated, offset, f"{layout.repeated.name}_{i}"))
            offset += layout.repeated.bits
    ids = ", ".join(layout.id_fields)
    comment = (f"{topic.message.DESCRIPTOR.full_name} on polybot/<robot>/bus/{topic.path}; "
               f"identifier: code 0x{layout.code:02X} << 21 | src << 13 | dst << 5 ({ids})")
    return Message(dbc_frame_id(layout.code), topic.name, frame_length(layout, fd), signals,
                   comment=comment, senders=[NODE], is_extended_frame=True, is_fd=fd,
                   strict=True)


def database(fd: bool = False) -> Database:
    return Database(messages=[message_of(t, fd) for t in BUS_TOPICS], frame_id_mask=CODE_MASK)


def dbc_text(fd: bool = False) -> str:
    return database(fd).as_dbc_string()


def write_dbc(path: Path, fd: bool = False) -> Path:
    path.write_text(dbc_text(fd))
    return path


def load_dbc(path: Path = DBC_PATH) -> Database:
    """The DBC as a CAN tool reads it: with the mask that leaves the topic code."""
    return cantools.database.load_file(str(path), frame_id_mask=CODE_MASK)
