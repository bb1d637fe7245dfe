"""The recorder: every message of every plane into ``log.mcap``, with what made the run.

Each key becomes an MCAP channel whose schema is the catalogue's message
type, stored as a FileDescriptorSet, so Foxglove and the ``mcap`` tools decode
the log without this project. The log time is the sim time of the
message's header stamp (plus an optional wall-clock epoch offset, so that
Foxglove shows real dates); publish time is the wall clock on arrival.
The log describes itself: MCAP metadata ``polybot`` (version, commit,
command line, scenario, seed, trial, transport, mode, schema version, the
log time's offset) and attachments (the resolved scenario, the flash
images). Foxglove's 3-D messages are derived as the truth and the debug
channel arrive (``bus.log.scene``). Writing and reading live in ``bus.log``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from google.protobuf.message import Message

from bus.catalogue import (SCHEMA_VERSION, SENSES, SIM_STATUS, TRUTH, Topic, file_descriptor_set,
                           liveliness_key, topic_of_key)
from bus.decoding import decode_whole
from bus.errors import LogError, MalformedMessage, PolybotError
from bus.log.reader import ChannelInfo, LogInfo, LogReader, open_polybot_log
from bus.log.scene import SceneDeriver, protobuf_schema
from bus.log.writer import CHUNK_SIZE, REORDER_WINDOW_NS, Attachment, LogWriter, SchemaRef
from bus.node import Node
from bus.proto import polybot_pb2 as pb

__all__ = ["ChannelInfo", "LogDescription", "LogInfo", "McapLog", "RecorderRuntime",
           "inspect_log"]

log = logging.getLogger("polybot.recorder")

RAW_ENCODING = "application/octet-stream"
METADATA_NAME = "polybot"
MAX_UNKNOWN_KEYS = 256   # raw channels (keys outside the catalogue, malformed); then counted
MAX_CHANNELS = 8192      # the catalogue's keys: a flood of made-up module ids is counted
QUEUE_MESSAGES = 4096    # received, not yet written: past it, the receive thread waits
BATCH, BATCH_WAIT_S = 64, 0.01    # the writer thread takes what came in batches
MALFORMED_SUFFIX = "/malformed"
CLOCKS = (SENSES, TRUTH, SIM_STATUS)   # the physics server's: their stamps are the sim clock
LOG_DESCRIPTION = "logs/recorder-description.json"
"""Where a run folder keeps the recorder's ``--describe`` file."""


DERIVED = {"plane": "viz", "derived": "true"}


@dataclass(frozen=True)
class _Route:
    """How one key of the catalogue is logged (worked out once, on its first message)."""

    topic: Topic
    schema: SchemaRef
    metadata: dict[str, str]
    clock: bool          # the physics server's: its stamps move the clock
    derives: bool        # the 3-D scene is derived from it


@dataclass
class LogDescription:
    """What a log says about itself: ``metadata`` values and attached files.

    ``metadata["plate_m"]`` sizes the 3-D scene's plates (absent: no scene);
    ``metadata["log_time_offset_ns"]`` is added to every log time.
    """

    metadata: dict[str, str] = field(default_factory=dict)
    attachments: list[Attachment] = field(default_factory=list)

    @property
    def offset_ns(self) -> int:
        return int(self.metadata.get("log_time_offset_ns", "0"))

    def to_json(self) -> str:
        """As the recorder process reads it (``--describe``); attachments are UTF-8 text."""
        return json.dumps({"metadata": self.metadata,
                           "attachments": [{"name": a.name, "media_type": a.media_type,
                                            "text": a.data.decode()} for a in self.attachments]},
                          indent=1)

    @classmethod
    def read(cls, path: Path) -> LogDescription:
        try:
            raw = json.loads(path.read_text())
            return cls({str(k): str(v) for k, v in raw["metadata"].items()},
                       [Attachment(a["name"], a["media_type"], a["text"].encode())
                        for a in raw["attachments"]])
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise LogError(f"{path}: not a log description ({err}); let `polybot run` write "
                           "it") from None


def _is_clock(topic: Topic) -> bool:
    return any(topic is c for c in CLOCKS)


class McapLog:
    """Writes polybot messages, and the 3-D scene derived from them, into one MCAP file."""

    def __init__(self, path: Path, robot: str, description: LogDescription | None = None,
                 chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(path)
        self.robot = robot
        desc = description or LogDescription()
        meta = {"schema_version": str(SCHEMA_VERSION), "robot": robot,
                "log_time": "sim time of the header stamp, ns, plus log_time_offset_ns",
                "log_time_offset_ns": str(desc.offset_ns), **desc.metadata}
        self.offset_ns = desc.offset_ns
        self._writer = LogWriter(self.path, metadata={METADATA_NAME: meta},
                                 attachments=desc.attachments, chunk_size=chunk_size)
        self._polybot = SchemaRef("", "protobuf", file_descriptor_set())
        self._derived: dict[type[Message], SchemaRef] = {}
        plate = float(meta.get("plate_m", "0") or 0)
        self._scene = SceneDeriver(robot, plate, self.offset_ns) if plate > 0 else None
        self._lock = threading.Lock()
        # What arrived malformed (kept in the log as sent: it is evidence), by topic and reason.
        self.malformed: Counter[tuple[str, str]] = Counter()
        self._unknown: set[str] = set()    # raw channels: keys outside the catalogue, malformed
        self._routes: dict[str, _Route] = {}   # the catalogue's keys given a channel
        self._newest = 0
        self._clock = 0                    # the physics server's newest stamp: its clock

    @property
    def counts(self) -> Counter[str]:
        return self._writer.counts

    @property
    def late(self) -> int:
        return self._writer.late

    @property
    def closed(self) -> bool:
        return self._writer.closed

    @property
    def error(self) -> str:
        """Why the file could not be written (empty: it could)."""
        return self._writer.error

    def write(self, key: str, payload: bytes, decoded: Message | None = None) -> Message | None:
        """Log one message at its header stamp; the decoded message, if it was logged as one.

        ``decoded`` is the payload as :func:`~bus.decoding.decode_whole` gave it, if the
        caller has it already (it is not decoded twice).

        A message that fails the catalogue's checks is kept as evidence, on its
        key's ``/malformed`` channel (raw bytes, no schema, at the newest stamp
        so far), so that every reader of the key's own channel can decode what it
        finds there; so is one stamped beyond the reorder window past the
        physics server's clock (its newest sense, truth or status). Keys outside
        the catalogue get a raw channel each, up to :data:`MAX_UNKNOWN_KEYS`; a
        flood of channels is counted, not logged.
        """
        route = self._routes.get(key)
        if route is None:
            topic = topic_of_key(key)
            if topic is None:
                self._write_raw(key, payload, ("unknown", "unlogged"))
                return None
        else:
            topic = route.topic
        try:
            msg = decoded if decoded is not None else decode_whole(topic, payload)
        except MalformedMessage as err:
            with self._lock:
                self.malformed[(err.topic, err.reason.split(" ", 1)[0])] += 1
            self._write_raw(key + MALFORMED_SUFFIX, payload, (topic.name, "unlogged"))
            return None
        stamp = msg.header.stamp_ns
        if stamp > self._clock + REORDER_WINDOW_NS:
            # Stamped far past the physics server's clock: forged or broken. Logged at its
            # own time it would push every later message out of order.
            with self._lock:
                self.malformed[(topic.name, "future")] += 1
            self._write_raw(key + MALFORMED_SUFFIX, payload, (topic.name, "unlogged"))
            return None
        with self._lock:
            if stamp > self._newest:
                self._newest = stamp
            if (route.clock if route else _is_clock(topic)) and stamp > self._clock:
                self._clock = stamp
            if route is None:
                if len(self._routes) >= MAX_CHANNELS:
                    self.malformed[(topic.name, "unlogged")] += 1
                    return None
                route = self._routes[key] = self._route(topic)
        self._writer.write(key, stamp + self.offset_ns, payload, "protobuf", route.schema,
                           route.metadata)
        if route.derives:
            with self._lock:                    # the deriver keeps state (the mission's)
                derived = self._scene.derive(topic, msg)  # type: ignore[union-attr]
            for dkey, dmsg in derived:
                cls = type(dmsg)
                ref = self._derived.get(cls) or self._derived.setdefault(cls, protobuf_schema(cls))
                self._writer.write(dkey, stamp + self.offset_ns, dmsg.SerializeToString(),
                                   "protobuf", ref, DERIVED)
        return msg

    def _route(self, topic: Topic) -> _Route:
        return _Route(topic, SchemaRef(topic.schema_name, "protobuf", self._polybot.data),
                      {"plane": topic.plane.value, "topic": topic.name},
                      _is_clock(topic),
                      self._scene is not None and any(topic is t for t in SceneDeriver.INPUTS))

    def _write_raw(self, key: str, payload: bytes, unlogged: tuple[str, str]) -> None:
        with self._lock:
            if key not in self._unknown and len(self._unknown) >= MAX_UNKNOWN_KEYS:
                self.malformed[unlogged] += 1
                return None
            self._unknown.add(key)
            stamp = self._newest
        self._writer.write(key, stamp + self.offset_ns, payload, RAW_ENCODING)

    def close(self) -> None:
        self._writer.close()


class _Inbox:
    """What the receive thread hands the writer thread: bounded, taken in batches.

    The writer is woken by a full batch (:data:`BATCH`) or looks every
    :data:`BATCH_WAIT_S`, not woken for every message: a wake-up costs more
    than the message.
    """

    def __init__(self, limit: int) -> None:
        self._items: deque[tuple[str, bytes, Message | None]] = deque()
        self._ready = threading.Condition()
        self._limit = limit
        self._closed = False

    def put(self, key: str, payload: bytes, decoded: Message | None) -> None:
        """Queue one sample (and its message, if decoded); waits while the queue is full
        (the link waits with it)."""
        with self._ready:
            while len(self._items) >= self._limit and not self._closed:
                self._ready.wait()
            self._items.append((key, payload, decoded))
            if len(self._items) == BATCH:
                self._ready.notify_all()

    def take(self) -> list[tuple[str, bytes, Message | None]]:
        """Everything queued, once there is something; empty once closed and drained."""
        with self._ready:
            while not self._items and not self._closed:
                self._ready.wait(BATCH_WAIT_S)
            batch = list(self._items)
            self._items.clear()
            self._ready.notify_all()
            return batch

    def close(self) -> None:
        with self._ready:
            self._closed = True
            self._ready.notify_all()


class RecorderRuntime:
    """Subscribes to everything under ``polybot/<robot>/`` and writes it down.

    One wildcard subscription of raw samples; the receive thread only queues
    them (at most :data:`QUEUE_MESSAGES`), so that the link is not held while
    the log is written: a writer thread of its own decodes, logs and derives
    the scene in arrival order. ``on_truth(stamp_ns)`` is called on the
    receive thread for every ground truth (a following clock's mark). What
    is queued when the recorder is killed is lost like what it had not yet
    read from its socket.
    """

    def __init__(self, node: Node, path: Path, description: LogDescription | None = None,
                 on_truth: Callable[[int], None] | None = None) -> None:
        self.node = node
        self.log = McapLog(path, node.robot, description)
        self.finished = threading.Event()
        self.failed = threading.Event()
        """The log could not be written (a full disk): the recorder gives up, saying why."""
        self.last_message = time.monotonic()
        self._truth_key = TRUTH.key(node.robot)
        self._on_truth = on_truth
        self._inbox = _Inbox(QUEUE_MESSAGES)
        self._writer = threading.Thread(target=self._write_all, name="recorder-writer",
                                        daemon=True)
        self._writer.start()
        node.subscribe_raw(f"polybot/{node.robot}/**", self._on_sample)
        self.token = node.token(liveliness_key(node.robot, "recorder", 0))

    def _on_sample(self, key: str, payload: bytes) -> None:
        self.last_message = time.monotonic()
        msg = None
        if self._on_truth is not None and key == self._truth_key:
            try:
                msg = decode_whole(TRUTH, payload)    # handed to the writer with the bytes
            except MalformedMessage:
                pass                        # the writer keeps it as evidence and counts it
            else:
                self._on_truth(msg.header.stamp_ns)
        self._inbox.put(key, payload, msg)

    def _write_all(self) -> None:
        while batch := self._inbox.take():
            for key, payload, decoded in batch:
                try:
                    msg = self.log.write(key, payload, decoded)
                except LogError as err:         # once: later ones are counted unwritten
                    log.error("%s: the log ends here", err)
                    self.failed.set()
                    continue
                if isinstance(msg, pb.SimStatus) and msg.state == pb.SIM_FINISHED:
                    self.finished.set()

    @property
    def error(self) -> str:
        return self.log.error

    def close(self) -> None:
        """Write what is queued, then close the log (call after the node is closed)."""
        self._inbox.close()
        self._writer.join()
        try:
            self.log.close()
        except LogError as err:
            log.error("%s: the log is torn", err)
            self.failed.set()


def inspect_log(path: str | Path) -> LogInfo:
    """Channels, message counts and time span of a log, even a torn one."""
    return LogReader(path).info()


def read_polybot_log(path: str | Path) -> LogReader:
    """A polybot log of this catalogue's schema version; one clear error otherwise."""
    return open_polybot_log(path, SCHEMA_VERSION)


# ------------------------------------------------------------------ process
def main(argv: list[str] | None = None) -> int:
    """``python -m bus.recorder``: the recorder as its own process."""
    from bus.can.clock import FollowingClock
    from bus.child import (add_zenoh_args, exit_on_signals, open_child_transport, watch_parent,
                           write_bus_report, write_can_report)

    parser = argparse.ArgumentParser(prog="polybot-recorder", description=main.__doc__)
    parser.add_argument("--robot", required=True)
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="how the run is paced (for the robot bus on CAN)")
    parser.add_argument("--describe", type=Path, default=None, metavar="JSON",
                        help="what the log says about its run (metadata, attachments)")
    add_zenoh_args(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    stop = exit_on_signals()
    clock = FollowingClock()
    try:
        description = LogDescription.read(args.describe) if args.describe else None
        transport = open_child_transport(args, args.robot, lockstep=args.mode == "lockstep",
                                         name="recorder", clock=clock)
    except PolybotError as err:
        print(f"polybot-recorder: {err}", file=sys.stderr)
        return 2
    node = Node(transport, args.robot, 0, inline=True, name="recorder")
    try:
        recorder = RecorderRuntime(node, args.out, description, on_truth=clock.mark)
    except LogError as err:
        node.close()
        print(f"polybot-recorder: {err}", file=sys.stderr)
        return 1
    try:
        gone = watch_parent(node, liveliness_key(args.robot, "supervisor", "*"))
        while not (stop.is_set() or gone.is_set() or recorder.failed.is_set()):
            if recorder.finished.is_set() and time.monotonic() - recorder.last_message > 0.3:
                break
            time.sleep(0.05)
    finally:
        node.close()       # no more callbacks after this
        recorder.close()
        try:
            write_can_report(transport, args)
            write_bus_report(node, args, recorder.log.malformed)
        except OSError as err:      # a full disk: the launcher counts this one unreported
            log.error("cannot write the bus report: %s", err.strerror or err)
    if recorder.failed.is_set():
        print(f"polybot-recorder: {recorder.error}", file=sys.stderr)
        return 1
    total = sum(recorder.log.counts.values())
    log.info("wrote %d messages on %d channels to %s (%d arrived after the reorder window)",
             total, len(recorder.log.counts), args.out, recorder.log.late)
    return 0


if __name__ == "__main__":
    sys.exit(main())
