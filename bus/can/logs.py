"""CAN logs in the CAN world's formats, and captures from a real bus read back.

:func:`export_frames` turns the raw frames a run recorded (``can/frames``
in ``log.mcap``) into an ``asc`` (Vector), ``blf`` (Vector binary) or
``log`` (candump) file with python-can's writers, so Vector tools,
SavvyCAN and ``cantools decode`` read them. :func:`decode_capture` reads
any capture python-can's ``LogReader`` knows and decodes it with the DBC
(a table) or with the project's own decoder (an MCAP of catalogue
messages beside the raw frames, which Foxglove reads).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import cantools.database.errors
from mcap.exceptions import McapError
from mcap.reader import make_reader

from bus.can.codec import FrameDecoder, topic_of_code
from bus.can.dbc import DBC_PATH, load_dbc
from bus.can.identifier import FrameId
from bus.catalogue import CAN_FRAME, SCHEMA_VERSION
from bus.errors import LogError, MalformedMessage
from bus.proto import polybot_pb2 as pb

FORMATS = ("asc", "blf", "log")


def recorded_frames(log_path: Path) -> Iterator[can.Message]:
    """The raw CAN frames of a run's ``log.mcap``, as python-can messages, in log order."""
    if not log_path.is_file():
        raise LogError(f"{log_path}: no such log; pass a run folder written by "
                       "`polybot run --transport can`")
    with open(log_path, "rb") as fh:
        try:
            for _, channel, message in make_reader(fh).iter_messages(log_time_order=True):
                if not channel.topic.endswith("/" + CAN_FRAME.plane.value + "/" + CAN_FRAME.path):
                    continue
                f = pb.CanFrame.FromString(message.data)
                yield can.Message(timestamp=f.header.stamp_ns / 1e9,
                                  arbitration_id=f.arbitration_id, is_extended_id=f.extended,
                                  is_fd=f.fd, bitrate_switch=f.bitrate_switch,
                                  is_error_frame=f.error_frame, is_remote_frame=f.remote,
                                  is_rx=f.rx, data=bytes(f.data), channel=0)
        except (McapError, ValueError, EOFError) as err:
            raise LogError(f"{log_path}: unreadable MCAP ({err}); pass a log.mcap written by "
                           "polybot") from None


def export_frames(log_path: Path, out: Path) -> int:
    """Write the run's frames to ``out`` (the suffix picks the format); how many."""
    if out.suffix.lstrip(".") not in FORMATS:
        raise LogError(f"{out}: write .asc, .blf or .log")
    count = 0
    with can.Logger(str(out)) as writer:
        for msg in recorded_frames(log_path):
            writer.on_message_received(msg)
            count += 1
    if count == 0:
        out.unlink(missing_ok=True)
        raise LogError(f"{log_path}: no CAN frames in this log; was the run made with "
                       "`--transport can`?")
    return count


@dataclass(frozen=True)
class Row:
    """One frame of a capture, decoded."""

    time_s: float
    arbitration_id: int
    topic: str
    src: int | None
    dst: int | None
    signals: str


def read_capture(path: Path) -> Iterator[can.Message]:
    if not path.is_file():
        raise LogError(f"{path}: no such capture file")
    try:
        reader = can.LogReader(str(path))
    except ValueError as err:
        raise LogError(f"{path}: not a capture python-can reads ({err}); use .asc, .blf, "
                       ".log, .csv, .trc or .mf4") from None
    with reader:
        yield from reader


def decode_table(path: Path, dbc: Path = DBC_PATH) -> Iterator[Row]:
    """Every frame of a capture through the DBC (a frame the DBC does not know: '?')."""
    db = load_dbc(dbc)
    for msg in read_capture(path):
        if msg.is_error_frame:
            yield Row(msg.timestamp, msg.arbitration_id, "error frame", None, None, "")
            continue
        fid = FrameId.unpack(msg.arbitration_id) if msg.is_extended_id else None
        try:
            message = db.get_message_by_frame_id(msg.arbitration_id)
            values = message.decode(bytes(msg.data))
        except (KeyError, ValueError, cantools.database.errors.Error) as err:
            yield Row(msg.timestamp, msg.arbitration_id, "?", fid.src if fid else None,
                      fid.dst if fid else None, f"undecodable: {str(err).splitlines()[0]}")
            continue
        signals = " ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                           for k, v in values.items())
        yield Row(msg.timestamp, msg.arbitration_id, message.name, fid.src if fid else None,
                  fid.dst if fid else None, signals)


def decode_to_mcap(path: Path, out: Path, robot: str) -> tuple[int, int]:
    """A capture as an MCAP: its frames, and the catalogue messages they make up."""
    from bus.recorder import McapLog

    decoder = FrameDecoder()
    log = McapLog(out, robot)
    frames = messages = 0
    try:
        for msg in read_capture(path):
            stamp = int(msg.timestamp * 1e9)
            fid = FrameId.unpack(msg.arbitration_id) if msg.is_extended_id else None
            raw = pb.CanFrame(arbitration_id=msg.arbitration_id, extended=msg.is_extended_id,
                              fd=msg.is_fd, bitrate_switch=msg.bitrate_switch,
                              error_frame=msg.is_error_frame, remote=msg.is_remote_frame,
                              rx=msg.is_rx, data=bytes(msg.data))
            raw.header.schema, raw.header.stamp_ns = SCHEMA_VERSION, stamp
            raw.header.src = fid.src if fid else 0
            log.write(CAN_FRAME.key(robot), raw.SerializeToString())
            frames += 1
            if msg.is_error_frame or fid is None or topic_of_code(fid.code) is None:
                continue
            try:
                decoded = decoder.feed(msg.arbitration_id, bytes(msg.data), msg.is_fd, stamp)
            except MalformedMessage:
                continue
            if decoded is None:
                continue
            topic = decoded.topic
            decoded.message.header.stamp_ns = decoded.stamp_ns
            key = topic.key(robot, src=decoded.message.header.src, module=decoded.module)
            log.write(key, decoded.message.SerializeToString())
            messages += 1
    finally:
        log.close()
    return frames, messages
