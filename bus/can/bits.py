"""How many bits a frame takes on the wire: fields, stuffing, interframe space.

Classic extended data frame (ISO 11898-1)::

    SOF 1 | ID 11 | SRR 1 | IDE 1 | ID 18 | RTR 1 | r1 r0 2 | DLC 4 | data 8n | CRC 15
    | CRC delimiter 1 | ACK 2 | EOF 7 | interframe space 3

Bit stuffing (a complementary bit after five equal ones) covers SOF to the
end of the CRC: at worst one stuff bit per four bits after the first,
``(54 + 8n - 1) // 4``; the *actual* count comes from the frame's own bits
with its real CRC-15. A classic 8-byte extended frame is 131 bits without
stuffing and 160 at worst.

CAN FD (extended, ISO 11898-1:2015): the arbitration fields, FDF, res, BRS,
ESI, DLC and data are stuffed dynamically (counted from the frame's bits);
the stuff count and CRC (17 bits up to 16 data bytes, 21 above) carry
fixed stuff bits, one per four bits plus one. The CRC's own bits are
counted, not computed (they do not change the fixed stuffing). With a bit
rate switch, ESI to the CRC run at the data bit rate.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

TAIL_BITS = 13          # CRC delimiter, ACK slot and delimiter, EOF, interframe space
CRC15_POLY = 0x4599


@dataclass(frozen=True)
class FrameBits:
    """A frame's length on the wire, in bits, with its own and with worst-case stuffing."""

    actual: int
    worst: int
    data_phase: int = 0        # bits of ``actual`` sent at the data bit rate (CAN FD with BRS)
    data_phase_worst: int = 0

    def duration_ns(self, bitrate: int, data_bitrate: int | None = None,
                    worst: bool = False) -> int:
        total = self.worst if worst else self.actual
        fast = (self.data_phase_worst if worst else self.data_phase) if data_bitrate else 0
        slow = total - fast
        ns = slow * 1e9 / bitrate + (fast * 1e9 / data_bitrate if fast else 0.0)
        return int(round(ns))


def _bits(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def crc15(bits: list[int]) -> int:
    crc = 0
    for bit in bits:
        nxt = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= CRC15_POLY
    return crc


def stuff_bits(bits: list[int]) -> int:
    """Stuff bits a transmitter inserts into ``bits``."""
    count, run, last = 0, 0, None
    for bit in bits:
        if bit == last:
            run += 1
        else:
            run, last = 1, bit
        if run == 5:
            count += 1
            last, run = 1 - bit, 1   # the stuff bit starts the next run
    return count


def _dlc(n_bytes: int) -> int:
    if n_bytes <= 8:
        return n_bytes
    return {12: 9, 16: 10, 20: 11, 24: 12, 32: 13, 48: 14, 64: 15}[n_bytes]


def _head(arbitration_id: int, extended: bool) -> list[int]:
    if extended:
        return ([0] + _bits(arbitration_id >> 18, 11) + [1, 1]
                + _bits(arbitration_id & 0x3FFFF, 18))
    return [0] + _bits(arbitration_id, 11)


@functools.lru_cache(maxsize=1 << 16)     # every receiver counts every frame: many repeat
def frame_bits(arbitration_id: int, data: bytes, fd: bool = False, extended: bool = True,
               bitrate_switch: bool = False) -> FrameBits:
    """Bits of one data frame on the wire, stuffing and interframe space included."""
    payload = [b for byte in data for b in _bits(byte, 8)]
    dlc = _bits(_dlc(len(data)), 4)
    if not fd:
        # extended: RTR, r1, r0; standard: RTR, IDE, r0
        control = [0, 0, 0]
        body = _head(arbitration_id, extended) + control + dlc + payload
        crc = _bits(crc15(body), 15)
        stuffed = body + crc
        base = len(stuffed) + TAIL_BITS
        return FrameBits(base + stuff_bits(stuffed), base + (len(stuffed) - 1) // 4)
    # RRS, FDF, res, BRS, ESI
    control = [0, 1, 0, 1 if bitrate_switch else 0, 0]
    body = _head(arbitration_id, extended) + control + dlc + payload
    crc_len = 17 if len(data) <= 16 else 21
    fixed = 4 + crc_len + (4 + crc_len + 3) // 4          # stuff count, CRC, fixed stuff bits
    dynamic = stuff_bits(body)
    worst_dynamic = (len(body) - 1) // 4
    base = len(body) + fixed + TAIL_BITS
    # The data phase: from ESI (the last control bit) through the CRC.
    arbitration = len(_head(arbitration_id, extended)) + 4
    fast = (len(body) - arbitration + fixed) if bitrate_switch else 0
    share = (len(body) - arbitration) / len(body)
    fast_stuff = round(dynamic * share) if bitrate_switch else 0
    fast_worst = round(worst_dynamic * share) if bitrate_switch else 0
    return FrameBits(base + dynamic, base + worst_dynamic, fast + fast_stuff, fast + fast_worst)
