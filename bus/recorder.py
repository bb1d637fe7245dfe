"""The MCAP recorder: every message of every plane, with protobuf schemas embedded.

Each key becomes an MCAP channel whose schema is the catalogue's message
type, stored as a FileDescriptorSet, so Foxglove and the ``mcap`` tools decode
the log without this project. Messages are logged at their sim-time stamp
(the time of record); publish time is the wall clock on arrival. Chunks are
small so that a killed run loses at most one chunk; :func:`inspect_log`
recovers what precedes a torn end.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from bus.catalogue import SIM_STATUS, decode, file_descriptor_set, liveliness_key, topic_of_key
from bus.errors import LogError, MalformedMessage, PolybotError
from bus.node import Node
from bus.proto import polybot_pb2 as pb

log = logging.getLogger("polybot.recorder")

CHUNK_SIZE = 64 * 1024
RAW_ENCODING = "application/octet-stream"


class McapLog:
    """Writes polybot messages into one MCAP file."""

    def __init__(self, path: Path, robot: str, chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[bytes] = open(self.path, "wb")
        self._writer = Writer(self._fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="polybot")
        self._fds = file_descriptor_set()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        self.malformed = 0
        self.robot = robot
        self.closed = False

    def _channel(self, key: str) -> int:
        cid = self._channels.get(key)
        if cid is not None:
            return cid
        topic = topic_of_key(key)
        if topic is None:
            cid = self._writer.register_channel(key, RAW_ENCODING, 0)
        else:
            sid = self._schemas.get(topic.schema_name)
            if sid is None:
                sid = self._writer.register_schema(topic.schema_name, "protobuf", self._fds)
                self._schemas[topic.schema_name] = sid
            cid = self._writer.register_channel(key, "protobuf", sid,
                                                {"plane": topic.plane.value, "topic": topic.name})
        self._channels[key] = cid
        return cid

    def write(self, key: str, payload: bytes) -> None:
        """Log one message at its header stamp (0 when it cannot be decoded)."""
        topic = topic_of_key(key)
        stamp = 0
        if topic is not None:
            try:
                stamp = decode(topic, payload).header.stamp_ns
            except MalformedMessage:
                self.malformed += 1  # kept in the log as sent: it is evidence
        with self._lock:
            if self.closed:
                return
            cid = self._channel(key)
            seq = self.counts[key]
            self.counts[key] += 1
            self._writer.add_message(cid, log_time=stamp, data=payload,
                                     publish_time=time.time_ns(), sequence=seq)

    def close(self) -> None:
        with self._lock:
            if self.closed:
                return
            self.closed = True
            self._writer.finish()
            self._fh.close()


class RecorderRuntime:
    """Subscribes to everything under ``polybot/<robot>/`` and writes it down."""

    def __init__(self, node: Node, path: Path) -> None:
        self.node = node
        self.log = McapLog(path, node.robot)
        self.finished = threading.Event()
        self.last_message = time.monotonic()
        node.subscribe_raw(f"polybot/{node.robot}/**", self._on_sample)
        node.subscribe(SIM_STATUS, self._on_status)
        self.token = node.token(liveliness_key(node.robot, "recorder", 0))

    def _on_sample(self, key: str, payload: bytes) -> None:
        self.last_message = time.monotonic()
        self.log.write(key, payload)

    def _on_status(self, status: pb.SimStatus, key: str) -> None:
        if status.state == pb.SIM_FINISHED:
            self.finished.set()

    def close(self) -> None:
        self.log.close()


# ------------------------------------------------------------------ reading
@dataclass
class ChannelInfo:
    topic: str
    schema: str
    encoding: str
    count: int = 0


@dataclass
class LogInfo:
    path: str
    channels: list[ChannelInfo] = field(default_factory=list)
    start_ns: int = 0
    end_ns: int = 0
    complete: bool = True   # False: the file has no summary (a killed run); counts recovered

    @property
    def message_count(self) -> int:
        return sum(c.count for c in self.channels)


def inspect_log(path: str | Path) -> LogInfo:
    """Channels, message counts and time span of a log, even a torn one."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such log file; pass the log.mcap inside a run folder")
    info = LogInfo(str(path))
    with open(path, "rb") as fh:
        magic = fh.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise LogError(f"{path}: not an MCAP file (bad magic); pass a log.mcap written by polybot")
        fh.seek(0)
        try:
            summary = make_reader(fh).get_summary()
        except (McapError, ValueError, EOFError):
            summary = None
        if summary is not None and summary.statistics is not None:
            stats = summary.statistics
            for cid, ch in sorted(summary.channels.items()):
                schema = summary.schemas.get(ch.schema_id)
                info.channels.append(ChannelInfo(ch.topic, schema.name if schema else "-",
                                                 ch.message_encoding,
                                                 stats.channel_message_counts.get(cid, 0)))
            info.start_ns, info.end_ns = stats.message_start_time, stats.message_end_time
            return info
        info.complete = False
        fh.seek(0)
        by_id: dict[int, ChannelInfo] = {}
        first, last = None, 0
        try:
            stream = NonSeekingReader(fh, validate_crcs=False)
            for schema, channel, message in stream.iter_messages(log_time_order=False):
                ci = by_id.get(channel.id)
                if ci is None:
                    ci = by_id[channel.id] = ChannelInfo(channel.topic, schema.name if schema else "-",
                                                         channel.message_encoding)
                ci.count += 1
                first = message.log_time if first is None else min(first, message.log_time)
                last = max(last, message.log_time)
        except (McapError, ValueError, EOFError, KeyError):
            pass  # torn tail: keep everything before it
        info.channels = [by_id[k] for k in sorted(by_id)]
        info.start_ns, info.end_ns = first or 0, last
    return info


# ------------------------------------------------------------------ process
def main(argv: list[str] | None = None) -> int:
    """``python -m bus.recorder``: the recorder as its own process."""
    from bus.can.clock import FollowingClock
    from bus.catalogue import TRUTH
    from bus.child import (add_zenoh_args, exit_on_signals, open_child_transport, watch_parent,
                              write_can_report)

    parser = argparse.ArgumentParser(prog="polybot-recorder", description=main.__doc__)
    parser.add_argument("--robot", required=True)
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="how the run is paced (for the robot bus on CAN)")
    add_zenoh_args(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    stop = exit_on_signals()
    clock = FollowingClock()
    try:
        transport = open_child_transport(args, args.robot, lockstep=args.mode == "lockstep",
                                         name="recorder", clock=clock)
    except PolybotError as err:
        print(f"polybot-recorder: {err}", file=sys.stderr)
        return 2
    node = Node(transport, args.robot, 0, inline=True, name="recorder")
    node.subscribe(TRUTH, lambda truth, key: clock.mark(truth.header.stamp_ns))
    recorder = RecorderRuntime(node, args.out)
    try:
        gone = watch_parent(node, liveliness_key(args.robot, "supervisor", "*"))
        while not (stop.is_set() or gone.is_set()):
            if recorder.finished.is_set() and time.monotonic() - recorder.last_message > 0.3:
                break
            time.sleep(0.05)
    finally:
        node.close()       # no more callbacks after this
        recorder.close()
        write_can_report(transport, args)
    total = sum(recorder.log.counts.values())
    log.info("wrote %d messages on %d channels to %s", total, len(recorder.log.counts), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
