"""The agent's control protocol: Zenoh queries to ``polybot-agent/<host>/<verb>``.

Requests and replies are JSON of the dataclasses below (typed both ways);
a refused request is answered with an error reply of one line. ``fetch``
answers with the raw bytes of one file of the run folder.

========  =====================  =====================================================
verb      request                reply
========  =====================  =====================================================
hello     ``Hello``              ``HelloReply``: who answers, with which certificate
start     ``StartRequest``       ``ProcessStatus`` of the started process
status    ``RunRequest``         ``StatusReply``: every process of the run
stop      ``StopRequest``        ``StatusReply`` once all are gone
fetch     ``FetchRequest``       the file's bytes
========  =====================  =====================================================
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, fields
from typing import Any, TypeVar

from bus.errors import PolybotError
from deploy.processes import ProcessSpec

VERBS = ("hello", "start", "status", "stop", "fetch")
RUN_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
PROTOCOL_VERSION = 1

T = TypeVar("T")


class ProtocolError(PolybotError):
    """A request or reply that does not parse as the protocol's types."""


def encode(msg: Any) -> bytes:
    return json.dumps(asdict(msg)).encode()


def decode(cls: type[T], payload: bytes) -> T:
    """Parse ``payload`` as ``cls``: every field present, no other."""
    try:
        raw = json.loads(payload.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ProtocolError(f"{cls.__name__}: not JSON ({err})") from None
    names = {f.name for f in fields(cls)}  # type: ignore[arg-type]
    if not isinstance(raw, dict) or set(raw) != names:
        raise ProtocolError(f"{cls.__name__}: expected the fields {sorted(names)}")
    if "spec" in raw:
        raw["spec"] = ProcessSpec.from_json(raw["spec"])
    if "processes" in raw:
        raw["processes"] = [ProcessStatus(**p) for p in raw["processes"]]
    try:
        return cls(**raw)
    except TypeError as err:
        raise ProtocolError(f"{cls.__name__}: {err}") from None


def check_run_id(run_id: str) -> str:
    if not RUN_ID.match(run_id):
        raise ProtocolError(f"run id {run_id!r}: letters, digits, '.', '_' and '-' only")
    return run_id


@dataclass(frozen=True)
class Hello:
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class HelloReply:
    host: str
    version: int
    pid: int
    certificate: str        # SHA-256 of its host certificate, "" without TLS
    listen: str


@dataclass(frozen=True)
class StartRequest:
    run_id: str
    spec: ProcessSpec


@dataclass(frozen=True)
class ProcessStatus:
    name: str
    pid: int
    exit_status: int | None


@dataclass(frozen=True)
class RunRequest:
    run_id: str


@dataclass(frozen=True)
class StatusReply:
    processes: list[ProcessStatus]


@dataclass(frozen=True)
class StopRequest:
    run_id: str
    grace_s: float


@dataclass(frozen=True)
class FetchRequest:
    run_id: str
    path: str
