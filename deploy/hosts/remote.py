"""The launcher's side of the hosts: its router (the hub), the agents, their processes.

:class:`Hub` opens the launcher's router: on 127.0.0.1 for the processes of
its own host and, with a manifest, connected to every agent's router (a
star, so that every message between hosts passes one router: the causal
order that lockstep needs, docs/architecture.md "Time"). Before any process
starts it checks every agent: that it answers, that it is the host it should
be, and that it presents the certificate made for that host.
:class:`RemoteHost` starts, watches and stops one agent's share of a run.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus.errors import PolybotError
from bus.report import report_path
from bus.zenoh_config import LOOPBACK, TlsFiles, ZenohSettings, free_port
from deploy import processes
from deploy.hosts import certs as certs_mod
from deploy.hosts import protocol as proto
from deploy.hosts.access import agent_key, hub_access_control
from deploy.hosts.agent import zenoh_lease
from deploy.hosts.manifest import Host, HostsError, Manifest, is_ip
from deploy.hosts.placement import Placement
from deploy.processes import ProcessSpec

log = logging.getLogger("polybot.hosts")

HELLO_TIMEOUT_S = 5.0
CALL_TIMEOUT_S = 2.0
POLL_S = 0.25
LOST_AFTER_S = 1.5      # no status answer for this long: the host is gone
LOST = -1000            # exit status of a process lost with its host


class AgentError(PolybotError):
    """An agent refused a request or did not answer."""


class NoAnswer(AgentError):
    """Nobody answered for that host within the time given."""


@dataclass
class RemoteChild:
    """A process an agent started for this run (the same face as ``processes.Child``)."""

    spec: ProcessSpec
    host: str
    pid: int
    exit_status: int | None = None
    lost: bool = False
    log_path: Path | None = None

    @property
    def role(self) -> str:
        return self.spec.role

    @property
    def module_id(self) -> int | None:
        return self.spec.module_id

    @property
    def label(self) -> str:
        return f"{self.spec.label} on {self.host}"

    def poll(self) -> int | None:
        return LOST if self.lost else self.exit_status

    @property
    def returncode(self) -> int | None:
        return self.poll()

    def tail(self, lines: int = 5) -> str:
        if self.log_path is None or not self.log_path.exists():
            return f"    (its log stays on {self.host} until the run ends)"
        text = self.log_path.read_text(errors="replace").strip().splitlines()
        return "\n".join("    " + line for line in text[-lines:])


class RemoteHost:
    """One agent's share of a run: start, a status poller, stop, fetch."""

    def __init__(self, session: Any, host: Host, run_id: str) -> None:
        self.session, self.host, self.run_id = session, host, run_id
        self.children: list[RemoteChild] = []
        self.lost_reason = ""
        self._last_answer = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def name(self) -> str:
        return self.host.name

    def call(self, verb: str, msg: Any, timeout: float = CALL_TIMEOUT_S) -> bytes:
        return call(self.session, self.host, verb, msg, timeout)

    def start(self, spec: ProcessSpec) -> RemoteChild:
        status = proto.decode(proto.ProcessStatus,
                              self.call("start", proto.StartRequest(self.run_id, spec)))
        child = RemoteChild(spec, self.name, status.pid)
        self.children.append(child)
        return child

    def watch(self) -> None:
        """Poll the agent in the background; a host that stops answering is lost."""
        self._thread = threading.Thread(target=self._poll, name=f"watch-{self.name}", daemon=True)
        self._thread.start()

    def _poll(self) -> None:
        while not self._stop.wait(POLL_S):
            try:
                reply = proto.decode(proto.StatusReply,
                                     self.call("status", proto.RunRequest(self.run_id),
                                               timeout=LOST_AFTER_S))
            except AgentError as err:
                if time.monotonic() - self._last_answer >= LOST_AFTER_S:
                    self.lost_reason = str(err)
                    for c in self.children:
                        if c.exit_status is None:
                            c.lost = True
                    return
                continue
            self._last_answer = time.monotonic()
            self._apply(reply)

    def _apply(self, reply: proto.StatusReply) -> None:
        by_name = {p.name: p for p in reply.processes}
        for c in self.children:
            p = by_name.get(c.spec.name)
            if p is not None and p.exit_status is not None:
                c.exit_status = p.exit_status

    def stop(self, grace_s: float) -> None:
        """Stop this run's processes on the host (the agent waits, then TERM, then KILL)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=LOST_AFTER_S + 0.5)
        if self.lost_reason:
            return
        try:
            self._apply(proto.decode(proto.StatusReply, self.call(
                "stop", proto.StopRequest(self.run_id, grace_s), timeout=grace_s + 3.0)))
        except AgentError as err:
            self.lost_reason = str(err)
            for c in self.children:
                if c.exit_status is None:
                    c.lost = True

    def fetch(self, out_dir: Path) -> list[str]:
        """Copy each process's log (and a recorder's log.mcap) into ``out_dir``; what failed."""
        failed = []
        wanted = [f"logs/{c.spec.name}.log" for c in self.children]
        wanted += ["log.mcap" for c in self.children if c.role == "recorder"]
        for rel in wanted:
            try:
                data = self.call("fetch", proto.FetchRequest(self.run_id, rel), timeout=30.0)
            except AgentError as err:
                failed.append(f"{rel} from {self.name} ({err})")
                continue
            path = out_dir / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        for c in self.children:
            c.log_path = out_dir / f"logs/{c.spec.name}.log"
            if c.role in processes.REPORTING:   # a killed process leaves none: not a failure
                rel = str(report_path(Path("logs"), c.spec.name))
                try:
                    data = self.call("fetch", proto.FetchRequest(self.run_id, rel), timeout=10.0)
                except AgentError:
                    continue
                (out_dir / rel).write_bytes(data)
        return failed


def call(session: Any, host: Host, verb: str, msg: Any, timeout: float) -> bytes:
    """One request to ``host``'s agent; its reply's bytes, or :class:`AgentError`."""
    replies = session.get(agent_key(host.name, verb), payload=proto.encode(msg), timeout=timeout)
    for reply in replies:
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        raise AgentError(f"agent {host.name}: {reply.err.payload.to_bytes().decode(errors='replace')}")
    raise NoAnswer(f"no agent answers for host {host.name} at {host.router} "
                   f"within {timeout:g} s")


@dataclass
class Hub:
    """The launcher's router and what it knows of the hosts (module doc)."""

    router: Any
    local: str                                   # endpoint of this host's own processes
    certs: Path | None
    host: str
    manifest_path: str = ""
    agents: list[RemoteHost] = field(default_factory=list)

    @classmethod
    def open(cls, robot: str, placement: Placement, manifest: Manifest | None,
             run_id: str) -> Hub:
        from bus.transport import open_transport

        if manifest is None:
            local = f"tcp/{LOOPBACK}:{free_port()}"
            router = open_transport("zenoh", settings=ZenohSettings(mode="router", listen=(local,)))
            return cls(router, local, None, "")
        check_certificates(manifest, placement)
        tls = None
        extra: dict[str, object] = dict(zenoh_lease())
        if manifest.certs is not None:
            me = certs_mod.host_identity(manifest.supervisor)
            tls = TlsFiles(str(manifest.certs / f"{certs_mod.CA_NAME}.pem"),
                           str(manifest.certs / f"{me}.pem"), str(manifest.certs / f"{me}.key"))
            extra["access_control"] = hub_access_control(placement, robot,
                                                         [h.name for h in manifest.agents])
        local = f"{'tls' if tls else 'tcp'}/{LOOPBACK}:{free_port()}"
        settings = ZenohSettings(mode="router", listen=(local,), tls=tls, extra=extra,
                                 connect=tuple(str(h.router) for h in manifest.agents))
        router = open_transport("zenoh", settings=settings)
        hub = cls(router, local, manifest.certs, manifest.supervisor, manifest.path)
        try:
            for host in manifest.agents:
                hub.agents.append(hub._greet(host, run_id))
        except PolybotError:
            router.close()
            raise
        return hub

    def _greet(self, host: Host, run_id: str) -> RemoteHost:
        deadline = time.monotonic() + HELLO_TIMEOUT_S
        while True:   # the router links come up in the background; ask until one answers
            try:
                raw = call(self.router.session, host, "hello", proto.Hello(), timeout=1.0)
                break
            except AgentError as err:
                if not isinstance(err, NoAnswer) or time.monotonic() > deadline:
                    problem = (f"host cannot be reached: no agent answers at {host.router} "
                               f"within {HELLO_TIMEOUT_S:g} s" if isinstance(err, NoAnswer)
                               else str(err))
                    raise HostsError(
                        self.manifest_path, f"hosts.{host.name}", problem,
                        f"run `polybot agent --name {host.name} --listen {host.router}"
                        f"{' --certs DIR' if self.certs else ''}` there, and check the address"
                    ) from None
        hello = proto.decode(proto.HelloReply, raw)
        if hello.host != host.name:
            raise HostsError(self.manifest_path, f"hosts.{host.name}", f"the agent at {host.router} is {hello.host!r}",
                             "fix the manifest's router or the agent's --name")
        if self.certs is not None:
            expected = certs_mod.read_cert(self.certs / f"{certs_mod.host_identity(host.name)}.pem")
            if hello.certificate != expected.fingerprint:
                raise certs_mod.CertError(
                    f"the agent on {host.name} presents another certificate than "
                    f"{expected.path}; copy that certificate (and its key) to {host.name}")
        return RemoteHost(self.router.session, host, run_id)

    def client(self, identity: str) -> ZenohSettings:
        """How a process of this host joins: a client of this router, with its own identity."""
        if self.certs is None:
            return ZenohSettings(mode="client", connect=(self.local,))
        files = TlsFiles(str(self.certs / f"{certs_mod.CA_NAME}.pem"),
                         str(self.certs / f"{identity}.pem"), str(self.certs / f"{identity}.key"))
        return ZenohSettings(mode="client", connect=(self.local,), tls=files, extra=zenoh_lease())

    def agent(self, name: str) -> RemoteHost:
        return next(a for a in self.agents if a.name == name)

    def close(self) -> None:
        self.router.close()


def check_certificates(manifest: Manifest, placement: Placement) -> None:
    """Every host's certificate matches its host; every process here has its own."""
    if manifest.certs is None:
        return
    if not manifest.certs.is_dir():
        raise certs_mod.CertError(f"{manifest.certs}: no such folder; make it with "
                                  f"`polybot certs --hosts {manifest.path} --scenario S`")
    for host in manifest.hosts.values():
        address = None
        if host.router is not None:
            address = host.router.bare_address if is_ip(host.router.address) else host.router.address
        certs_mod.check_host(manifest.certs, host.name, address)
    for spec in placement.on(placement.here):
        certs_mod.check_signed(manifest.certs, spec.identity)
    certs_mod.check_signed(manifest.certs, "supervisor")

