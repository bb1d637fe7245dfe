"""``polybot agent --listen tls/ADDR:PORT``: one host's router, and the processes placed on it.

The agent runs this host's Zenoh router (the rmw_zenoh pattern: a router per
host, processes clients of their own host's router). It listens on the
host's own address for the launcher's router, and on 127.0.0.1 for the
processes it starts. It answers the control protocol
(``deploy/hosts/protocol.py``): it starts the processes it is asked to
(fresh interpreters, each in its own process group, logs in its run
folder), reports their pids and exit status, stops them, and hands back
their files. It starts only polybot's own process roles, never a command it
is sent. If the launcher stops asking about a run (its host went away), the
agent stops that run's processes itself.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from bus.errors import PolybotError
from bus.zenoh_config import LOOPBACK, TlsFiles, ZenohSettings, free_port
from deploy import processes
from deploy.hosts import certs as certs_mod
from deploy.hosts import protocol as proto
from deploy.hosts.access import agent_access_control, agent_key
from deploy.hosts.manifest import Endpoint, HOST_NAME, is_ip
from deploy.processes import Child

log = logging.getLogger("polybot.agent")

LEASE_MS = 3000         # a link that goes quiet this long is dead (Zenoh's default is 10 s)
ORPHAN_S = 4.0          # a run nobody asked about for this long has lost its launcher
POLL_S = 0.2
STOP_GRACE_S = 3.0


def zenoh_lease() -> dict[str, object]:
    """Shorter link leases for runs across hosts: a lost host is noticed within seconds."""
    return {"transport/link/tx/lease": LEASE_MS, "transport/link/tx/keep_alive": 4}


@dataclass
class AgentRun:
    run_id: str
    folder: Path
    children: list[Child] = field(default_factory=list)
    last_heard: float = field(default_factory=time.monotonic)


class Agent:
    """A host's router and process keeper (module doc)."""

    def __init__(self, name: str, listen: Endpoint, workdir: Path,
                 certs: Path | None = None) -> None:
        if not HOST_NAME.match(name):
            raise PolybotError(f"--name {name!r}: use lower-case letters, digits, - and _ "
                               "(the host's name in the manifest)")
        self.name, self.listen, self.workdir, self.certs = name, listen, workdir, certs
        self.fingerprint = ""
        tls = None
        if certs is not None:
            if listen.scheme != "tls":
                raise PolybotError(f"--listen {listen}: with --certs the agent listens on "
                                   f"tls/{listen.address}:{listen.port}")
            info = certs_mod.check_host(certs, name, listen.bare_address
                                        if is_ip(listen.address) else listen.address)
            self.fingerprint = info.fingerprint
            identity = certs_mod.host_identity(name)
            tls = TlsFiles(str(certs / f"{certs_mod.CA_NAME}.pem"), str(certs / f"{identity}.pem"),
                           str(certs / f"{identity}.key"))
        elif listen.scheme != "tcp":
            raise PolybotError(f"--listen {listen}: tls/ needs --certs DIR (made by `polybot certs`)")
        scheme = "tls" if tls else "tcp"
        self.local = f"{scheme}/{LOOPBACK}:{free_port()}"
        extra: dict[str, object] = dict(zenoh_lease())
        if certs is not None:
            held = sorted(p.stem for p in certs.glob("*.pem") if p.stem != certs_mod.CA_NAME)
            extra["access_control"] = agent_access_control(name, held)
        self.settings = ZenohSettings(mode="router", listen=(str(listen), self.local), tls=tls,
                                      extra=extra)
        self.runs: dict[str, AgentRun] = {}
        self._lock = threading.Lock()
        self._session: Any = None
        self._queryables: list[Any] = []

    # -- serving ------------------------------------------------------------
    def open(self) -> None:
        from bus.transport import open_transport

        self._transport = open_transport("zenoh", settings=self.settings)
        self._session = self._transport.session  # type: ignore[attr-defined]
        handlers = {"hello": self._hello, "start": self._start, "status": self._status,
                    "stop": self._stop, "fetch": self._fetch}
        for verb, handler in handlers.items():
            key = agent_key(self.name, verb)
            self._queryables.append(self._session.declare_queryable(
                key, lambda q, h=handler, k=key: self._answer(q, h, k)))

    def _answer(self, query: Any, handler: Any, key: str) -> None:
        with query:
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b"{}"
                query.reply(key, handler(payload))
            except PolybotError as err:
                query.reply_err(str(err).encode())
            except Exception as err:  # noqa: BLE001 - one bad request must not end the agent
                log.exception("agent %s: %s failed", self.name, key)
                query.reply_err(f"{type(err).__name__}: {err}".encode())

    def serve(self, stop: threading.Event) -> None:
        """Until ``stop``: stop runs whose launcher went quiet, and reap what exited."""
        while not stop.wait(POLL_S):
            now = time.monotonic()
            with self._lock:
                runs = list(self.runs.values())
            for run in runs:
                alive = [c for c in run.children if c.poll() is None]
                if alive and now - run.last_heard > ORPHAN_S:
                    log.warning("agent %s: nobody asked about run %s for %.0f s; stopping "
                                "its %d processes", self.name, run.run_id, ORPHAN_S, len(alive))
                    processes.stop(run.children, 0.5)

    def close(self) -> None:
        with self._lock:
            runs = list(self.runs.values())
        for run in runs:
            processes.stop(run.children, 0.5)
        for q in self._queryables:
            try:
                q.undeclare()
            except Exception:  # noqa: BLE001 - the session may be closing
                pass
        if self._session is not None:
            self._transport.close()

    # -- verbs --------------------------------------------------------------
    def _run(self, run_id: str, create: bool = False) -> AgentRun:
        proto.check_run_id(run_id)
        with self._lock:
            run = self.runs.get(run_id)
            if run is None:
                if not create:
                    raise PolybotError(f"agent {self.name}: no run {run_id}")
                run = AgentRun(run_id, self.workdir / run_id)
                self.runs[run_id] = run
            run.last_heard = time.monotonic()
            return run

    def _hello(self, payload: bytes) -> bytes:
        hello = proto.decode(proto.Hello, payload)
        if hello.version != proto.PROTOCOL_VERSION:
            raise PolybotError(f"agent {self.name} speaks protocol {proto.PROTOCOL_VERSION}, "
                               f"not {hello.version}; run the same polybot on every host")
        return proto.encode(proto.HelloReply(self.name, proto.PROTOCOL_VERSION, os.getpid(),
                                             self.fingerprint, str(self.listen)))

    def _child_settings(self, identity: str) -> ZenohSettings:
        if self.certs is None:
            return ZenohSettings(mode="client", connect=(self.local,))
        files = [self.certs / f"{identity}.{ext}" for ext in ("pem", "key")]
        missing = [f for f in files if not f.exists()]
        if missing:
            raise PolybotError(f"agent {self.name}: no certificate for {identity} "
                               f"({missing[0]}); copy it from where `polybot certs` made it")
        return ZenohSettings(mode="client", connect=(self.local,), extra=zenoh_lease(),
                             tls=TlsFiles(str(self.certs / f"{certs_mod.CA_NAME}.pem"),
                                          str(files[0]), str(files[1])))

    def _start(self, payload: bytes) -> bytes:
        req = proto.decode(proto.StartRequest, payload)
        run = self._run(req.run_id, create=True)
        settings = self._child_settings(req.spec.identity)
        child = processes.start(req.spec, run.folder, settings, self.name)
        with self._lock:
            run.children.append(child)
        log.info("agent %s: run %s: started %s (pid %d)", self.name, run.run_id,
                 req.spec.label, child.pid)
        return proto.encode(proto.ProcessStatus(req.spec.name, child.pid, None))

    def _statuses(self, run: AgentRun) -> proto.StatusReply:
        return proto.StatusReply([proto.ProcessStatus(c.spec.name, c.pid, c.poll())
                                  for c in run.children])

    def _status(self, payload: bytes) -> bytes:
        return proto.encode(self._statuses(self._run(proto.decode(proto.RunRequest,
                                                                  payload).run_id)))

    def _stop(self, payload: bytes) -> bytes:
        req = proto.decode(proto.StopRequest, payload)
        run = self._run(req.run_id)
        processes.stop(run.children, min(max(req.grace_s, 0.0), STOP_GRACE_S))
        return proto.encode(self._statuses(run))

    def _fetch(self, payload: bytes) -> bytes:
        req = proto.decode(proto.FetchRequest, payload)
        run = self._run(req.run_id)
        rel = PurePosixPath(req.path)
        if rel.is_absolute() or ".." in rel.parts or not rel.parts:
            raise PolybotError(f"agent {self.name}: {req.path!r} is not inside the run folder")
        path = run.folder / rel
        if not path.is_file():
            raise PolybotError(f"agent {self.name}: run {run.run_id} has no {req.path}")
        return path.read_bytes()


def run_agent(name: str, listen: Endpoint, workdir: Path, certs: Path | None,
              say: Any = print) -> int:
    """``polybot agent``: serve until SIGINT or SIGTERM."""
    import signal

    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    agent = Agent(name, listen, workdir, certs)
    agent.open()
    try:
        say(f"polybot agent {name}: router at {listen} (processes join at {agent.local}); "
            f"{'mutual TLS, access control' if certs else 'no TLS: trusted networks only'}; "
            f"runs in {workdir}", flush=True)
        agent.serve(stop)
    finally:
        agent.close()
        for s, h in previous.items():
            signal.signal(s, h)
    return 0
