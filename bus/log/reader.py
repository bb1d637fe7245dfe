"""The MCAP reader: metadata, attachments and messages, from a whole log or a torn one.

One sequential pass over the records serves both: a killed run leaves no
summary, and its last chunk may be cut short, so everything before the tear
is read and :attr:`LogReader.torn` says the rest is missing. Like the
writer it knows no message encoding; :func:`open_polybot_log` adds the
checks that a log was written by polybot with this catalogue's schema.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from bus.errors import LogError

MAGIC = b"\x89MCAP0\r\n"
METADATA_NAME = "polybot"
# What a record cut off by a killed run raises in the mcap library.
TORN = (McapError, ValueError, EOFError, KeyError, AssertionError, struct.error)


@dataclass(frozen=True)
class LogMessage:
    """One logged message: its channel's topic and schema name, log time and bytes."""

    topic: str
    schema: str
    log_time: int
    data: bytes
    sequence: int
    channel_metadata: dict[str, str] = field(default_factory=dict, compare=False)
    encoding: str = field(default="", compare=False)        # the channel's message encoding
    schema_encoding: str = field(default="", compare=False)
    schema_data: bytes = field(default=b"", compare=False, repr=False)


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


def log_path(path: str | Path) -> Path:
    """The log of a run folder, or the file itself."""
    path = Path(path)
    return path / "log.mcap" if path.is_dir() else path


class LogReader:
    """Sequential reader of one MCAP file; reads what precedes a torn end."""

    def __init__(self, path: str | Path) -> None:
        self.path = log_path(path)
        if not self.path.is_file():
            raise LogError(f"{self.path}: no such log file; pass a run folder or the log.mcap "
                           "inside one")
        with open(self.path, "rb") as fh:
            if fh.read(8) != MAGIC:
                raise LogError(f"{self.path}: not an MCAP file (bad magic); pass a log.mcap "
                               "written by polybot")
        self.library = ""
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, Attachment] = {}
        self.complete = False
        self.torn = False
        with open(self.path, "rb") as fh:
            try:
                for record in StreamReader(fh, emit_chunks=True).records:
                    if isinstance(record, Header):
                        self.library = record.library
                    elif isinstance(record, Metadata):
                        self.metadata[record.name] = dict(record.metadata)
                    elif isinstance(record, Attachment):
                        self.attachments[record.name] = record
                    elif isinstance(record, (DataEnd, Footer)):
                        self.complete = True
            except TORN:
                self.torn = True

    def messages(self, topics: str | Callable[[str], bool] | None = None, start_ns: int = 0,
                 end_ns: int | None = None) -> Iterator[LogMessage]:
        """Messages in file order (log-time order for polybot logs), filtered by a topic regex."""
        want: Callable[[str], bool]
        if topics is None:
            want = lambda topic: True  # noqa: E731
        elif isinstance(topics, str):
            pattern = re.compile(topics)
            want = lambda topic: pattern.search(topic) is not None  # noqa: E731
        else:
            want = topics
        schemas: dict[int, Schema] = {}
        channels: dict[int, tuple[Channel, bool]] = {}
        with open(self.path, "rb") as fh:
            try:
                for record in StreamReader(fh).records:
                    if isinstance(record, Message):
                        channel, wanted = channels[record.channel_id]
                        if not wanted or record.log_time < start_ns:
                            continue
                        if end_ns is not None and record.log_time > end_ns:
                            continue
                        schema = schemas.get(channel.schema_id)
                        yield LogMessage(channel.topic, schema.name if schema else "",
                                         record.log_time, record.data, record.sequence,
                                         channel.metadata, channel.message_encoding,
                                         schema.encoding if schema else "",
                                         schema.data if schema else b"")
                    elif isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = (record, want(record.topic))
            except TORN:
                self.torn = True

    def info(self) -> LogInfo:
        """Channels, message counts and time span, counted by reading every message."""
        info = LogInfo(str(self.path), complete=self.complete)
        by_topic: dict[str, ChannelInfo] = {}
        first, last = None, 0
        for m in self.messages():
            ci = by_topic.get(m.topic)
            if ci is None:
                ci = by_topic[m.topic] = ChannelInfo(m.topic, m.schema or "-", "")
            ci.count += 1
            first = m.log_time if first is None else min(first, m.log_time)
            last = max(last, m.log_time)
        info.channels = list(by_topic.values())
        info.start_ns, info.end_ns = first or 0, last
        info.complete = self.complete and not self.torn
        return info


def open_polybot_log(path: str | Path, schema_version: int) -> LogReader:
    """A log written by polybot with ``schema_version``; one clear error otherwise."""
    reader = LogReader(path)
    if not reader.library.startswith("polybot"):
        writer = reader.library or "an unnamed library"
        raise LogError(f"{reader.path}: not a polybot log (written by {writer!r}); pass a "
                       "log.mcap written by `polybot run`")
    meta = reader.metadata.get(METADATA_NAME, {})
    version = meta.get("schema_version")
    if version is not None and version != str(schema_version):
        raise LogError(f"{reader.path}: written with message schema version {version}, this "
                       f"polybot reads version {schema_version}; use the polybot that wrote it "
                       f"(commit {meta.get('git_commit') or 'unknown'})")
    return reader
