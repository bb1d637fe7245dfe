"""The MCAP writer: channels with schemas, metadata, attachments, strict log-time order.

It knows no message encoding: callers hand it bytes, a schema (name,
encoding, data) and the log time. Messages from many processes reach the
recorder slightly out of order (a supervisor's ACK of tick *k* arrives after
tick *k + 1*'s traffic), so they wait in a small reorder window (2 s of
log time, 16 KiB at most) and leave sorted; a message later than the window
is written at the last written time (counted in :attr:`LogWriter.late`), so
the file is always in strict log-time order. Chunks are small
(:data:`CHUNK_SIZE`), so a killed recorder loses at most
:data:`LOSS_BUDGET` bytes of messages: its open chunk and its window.
Metadata and attachments go first, before any message, so that a torn log
still describes itself.
"""

from __future__ import annotations

import bisect
import threading
import time
from collections import Counter, deque
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, IndexType, Writer

from bus.errors import LogError

LOSS_BUDGET = 64 * 1024
"""What a killed recorder may lose at most, in message bytes: its open chunk and what its
reorder window holds (``tests/test_faults.py`` measures it)."""
HELD_BYTES = 16 * 1024          # the reorder window never holds more than this
CHUNK_SIZE = LOSS_BUDGET - HELD_BYTES
INDEXES = IndexType.ATTACHMENT | IndexType.CHUNK | IndexType.METADATA
"""No per-channel message indexes: the writer keeps one dict of them per chunk until it
closes, so a long run's recorder grew without bound (readers seek by chunk instead)."""
REORDER_WINDOW_NS = 2_000_000_000
"""Log time a message may lag the newest one and still be sorted in (lockstep lags <= settle_s)."""
MAX_HELD = 10_000               # never hold more messages than this, whatever their times


@dataclass(frozen=True)
class SchemaRef:
    """A schema as MCAP stores it: ``name``, ``encoding`` (e.g. protobuf) and its bytes."""

    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class Attachment:
    """A file stored in the log (the resolved scenario, a flash image)."""

    name: str
    media_type: str
    data: bytes


# A held message: (log_time, channel_id, data, publish_time, sequence).
_Held = tuple[int, int, bytes, int, int]


def _log_time(m: _Held) -> int:
    return m[0]


class LogWriter:
    """One MCAP file, written in strict log-time order; thread-safe."""

    def __init__(self, path: Path, *, metadata: dict[str, dict[str, str]] | None = None,
                 attachments: Iterable[Attachment] = (), chunk_size: int = CHUNK_SIZE,
                 window_ns: int = REORDER_WINDOW_NS, held_bytes: int = HELD_BYTES,
                 library: str = "polybot") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Buffered (mcap would wrap a raw file in a buffer of its own, which close never
        # flushes), and flushed after every message: messages gather in the open chunk in
        # memory, so only a finished chunk reaches the file, at once.
        try:
            self._fh: IO[bytes] = open(self.path, "wb")
            self._writer = Writer(self._fh, chunk_size=chunk_size,
                                  compression=CompressionType.ZSTD, index_types=INDEXES)
            self._writer.start(profile="", library=library)
            for name, values in (metadata or {}).items():
                self._writer.add_metadata(name, dict(values))
            for a in attachments:
                self._writer.add_attachment(create_time=time.time_ns(), log_time=0, name=a.name,
                                            media_type=a.media_type, data=a.data)
            self._fh.flush()
        except OSError as err:
            raise LogError(f"cannot write {self.path}: {err.strerror or err}") from err
        self.window_ns = window_ns
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._held: deque[_Held] = deque()     # sorted by log time, then arrival
        self._held_bytes = 0
        self.held_bytes = held_bytes
        self._newest = 0
        self._last_written = 0
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        self.late = 0
        self.closed = False
        self.error = ""
        """Why the file could not be written (a full disk): the log stays torn, nothing more
        is written, and :attr:`unwritten` counts what came after."""
        self.unwritten = 0

    def channel(self, topic: str, message_encoding: str, schema: SchemaRef | None = None,
                metadata: dict[str, str] | None = None) -> int:
        """The channel id of ``topic``, registered (with its schema) on first use."""
        with self._lock:
            return self._channel(topic, message_encoding, schema, metadata)

    def _channel(self, topic: str, message_encoding: str, schema: SchemaRef | None,
                 metadata: dict[str, str] | None) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        sid = 0
        if schema is not None:
            sid = self._schemas.get(schema.name, 0)
            if not sid:
                sid = self._writer.register_schema(schema.name, schema.encoding, schema.data)
                self._schemas[schema.name] = sid
        cid = self._writer.register_channel(topic, message_encoding, sid, metadata or {})
        self._channels[topic] = cid
        return cid

    def write(self, topic: str, log_time: int, data: bytes, message_encoding: str,
              schema: SchemaRef | None = None, metadata: dict[str, str] | None = None) -> None:
        """Log ``data`` on ``topic`` at ``log_time`` (ns); it leaves the window in time order."""
        with self._lock:
            if self.closed:
                return
            if self.error:
                self.unwritten += 1
                return
            try:
                self._hold(topic, log_time, data, message_encoding, schema, metadata)
            except OSError as err:
                raise self._failed(err) from err

    def _hold(self, topic: str, log_time: int, data: bytes, message_encoding: str,
              schema: SchemaRef | None, metadata: dict[str, str] | None) -> None:
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._channel(topic, message_encoding, schema, metadata)
        counts = self.counts
        seq = counts[topic]
        counts[topic] = seq + 1
        held = self._held
        item = (log_time, cid, data, time.time_ns(), seq)
        if not held or log_time >= held[-1][0]:
            held.append(item)                 # in order: the usual case, no search
        else:                                 # late: after every held one of its time
            held.insert(bisect.bisect_right(held, log_time, key=_log_time), item)
        self._held_bytes += len(data)
        if log_time > self._newest:
            self._newest = log_time
        horizon = self._newest - self.window_ns
        while held and (held[0][0] <= horizon or len(held) > MAX_HELD
                        or self._held_bytes > self.held_bytes):
            self._emit(held.popleft())

    def _emit(self, m: _Held) -> None:
        log_time, cid, data, publish_time, seq = m
        self._held_bytes -= len(data)
        if log_time < self._last_written:
            self.late += 1
            log_time = self._last_written
        self._last_written = log_time
        self._writer.add_message(cid, log_time=log_time, data=data,
                                 publish_time=publish_time, sequence=seq)
        self._fh.flush()

    def close(self) -> None:
        """Write what the window holds, then the summary. Idempotent."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            try:
                if not self.error:
                    while self._held:
                        self._emit(self._held.popleft())
                    self._writer.finish()
            except OSError as err:
                raise self._failed(err) from err
            finally:
                try:
                    self._fh.close()
                except OSError:
                    pass        # a full disk: what the buffer held is lost with the tail

    def _failed(self, err: OSError) -> LogError:
        self.error = f"cannot write {self.path}: {err.strerror or err}"
        return LogError(self.error)
