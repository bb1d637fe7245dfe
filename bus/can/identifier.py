"""The 29-bit extended identifier of a robot-bus frame.

::

    bit 28 ........ 21 | 20 ....... 13 | 12 ........ 5 | 4 .. 0
        topic code       source module   destination     reserved (0)
        (priority)                       (0: broadcast)

CAN arbitration lets the lowest identifier win, bit by bit from the top, so
the topic code is the frame's priority (``CanLayout.code`` in
``bus/catalogue.py``, where each code is set once); between two frames of
one topic the lower source module wins. The destination is the commanded
module for commands (``target_module``) and 0 otherwise. A frame with a
reserved bit set is not one of ours and is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

CODE_SHIFT, SRC_SHIFT, DST_SHIFT = 21, 13, 5
FIELD_MASK = 0xFF
RESERVED_MASK = (1 << DST_SHIFT) - 1
CODE_MASK = FIELD_MASK << CODE_SHIFT
"""Masks an identifier down to its topic code: what a DBC message's frame id is."""

MAX_ID = (1 << 29) - 1


@dataclass(frozen=True)
class FrameId:
    code: int
    src: int
    dst: int = 0

    def pack(self) -> int:
        for name in ("code", "src", "dst"):
            value = getattr(self, name)
            if not 0 <= value <= FIELD_MASK:
                raise ValueError(f"{name} {value} does not fit the 8 bits of a CAN identifier")
        return (self.code << CODE_SHIFT) | (self.src << SRC_SHIFT) | (self.dst << DST_SHIFT)

    @classmethod
    def unpack(cls, arbitration_id: int) -> FrameId | None:
        """The fields of an identifier, or None if it cannot be a robot-bus frame."""
        if not 0 <= arbitration_id <= MAX_ID or arbitration_id & RESERVED_MASK:
            return None
        return cls((arbitration_id >> CODE_SHIFT) & FIELD_MASK,
                   (arbitration_id >> SRC_SHIFT) & FIELD_MASK,
                   (arbitration_id >> DST_SHIFT) & FIELD_MASK)


def dbc_frame_id(code: int) -> int:
    """The frame id a DBC lists for a topic (source and destination 0; load with ``CODE_MASK``)."""
    return FrameId(code, 0, 0).pack()
