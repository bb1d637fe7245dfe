"""The multi-process run over Zenoh: one OS process per part, supervised.

The launcher process is its host's Zenoh router (listening on 127.0.0.1 at
a free port, multicast scouting off) and the supervisor. Where each process
runs is the placement's business (``deploy/hosts/placement.py``): without
a manifest all run here; with one (``--hosts``), the router also connects
to every other host's agent, which starts that host's share
(``deploy/hosts/remote.py``). Here this module only supervises: it starts
this host's processes (``deploy/processes.py``), watches every process on
every host, and ends the run. A process that dies before the end, or a lost
host, is reported (which process, on which host) and the run ends cleanly;
Ctrl-C or the end of the scenario stops everything within 5 s.
"""

from __future__ import annotations

import signal
import threading
import time
import uuid
from pathlib import Path
from typing import Protocol

from bus.can.settings import CanSettings
from bus.errors import LogError, PolybotError, RunError
from bus.log.reader import LogReader
from bus.node import Node
from bus.report import BusReport, bus_summary, report_path
from bus.transport import Transport, open_transport
from bus.zenoh_config import ZenohSettings
from deploy import processes
from deploy.hosts.manifest import Manifest
from deploy.hosts.placement import place, process_specs
from deploy.hosts.remote import Hub, RemoteChild
from deploy.progress import Progress
from deploy.summary import ProcessInfo, RunResult, build_summary, write_summary
from deploy.supervisor import Supervisor
from physics.scenario import Scenario

GRACE_S = 3.0   # after the physics server ends: time for the others to close their sessions
DEAD_WORLD_GRACE_S = 0.5   # after it died: nothing more will come, stop the rest at once
POLL_S = 0.05


class Supervised(Protocol):
    """A process of the run, here (``processes.Child``) or on another host (``RemoteChild``)."""

    spec: processes.ProcessSpec
    role: str
    module_id: int | None
    host: str

    @property
    def label(self) -> str: ...
    @property
    def pid(self) -> int: ...
    def poll(self) -> int | None: ...
    @property
    def returncode(self) -> int | None: ...
    def tail(self, lines: int = 5) -> str: ...


def _wait_ready(child: processes.Child, port: int | None, timeout_s: float = 15.0) -> None:
    """A CAN server listens on its port; a bridge has said it is bridging."""
    if port is not None:
        from deploy.can_run import wait_listening

        wait_listening(port, lambda: child.poll() is None)
        return
    deadline = time.monotonic() + timeout_s
    while "bridging robot" not in child.log_path.read_text(errors="replace"):
        if child.poll() is not None or time.monotonic() > deadline:
            raise RunError(f"{child.label} did not start. Its last output:\n{child.tail()}")
        time.sleep(POLL_S)


def _can_summary(summary: dict, plan: object, bus: CanSettings, transport: Transport,
                 out_dir: Path, can_modules: tuple[int, ...]) -> None:
    """``summary.json``'s ``can``: the bus as the supervisor (or the bridge) saw it."""
    from bus.can.routing import RobotBusOnCan
    from deploy.can_run import can_summary, read_reports

    reports = read_reports(out_dir / "can")
    if can_modules:
        summary["robot_bus"] = f"zenoh, modules {list(can_modules)} on CAN through a bridge"
        seen = next((r for r in reports if r.participant == "bridge"), None)
        reports = [r for r in reports if r.participant != "bridge"]
    else:
        summary["robot_bus"] = "can"
        assert isinstance(transport, RobotBusOnCan)
        seen = transport.can.report(int(summary["sim_time_s"] * 1e9))
    if seen is not None:
        summary["can"] = can_summary(plan, bus, seen, reports, summary["sim_time_s"])


def _bus_summary(children: list[Supervised], supervisor: Node, out_dir: Path) -> dict:
    """``summary.json``'s ``bus``: what every process dropped and missed (bus/report.py)."""
    reports, unreported = [BusReport.of(supervisor)], []
    for c in children:
        if c.role not in processes.REPORTING:
            continue
        report = BusReport.read(report_path(out_dir / "logs", c.spec.name))
        if report is None:
            unreported.append(c.label)
        else:
            reports.append(report)
    return bus_summary(reports, unreported)


def _log_summary(out_dir: Path, recorder: Supervised) -> dict:
    """``summary.json``'s ``log``: whether the recorder closed it, and what a torn one holds."""
    path = out_dir / "log.mcap"
    if recorder.returncode == 0:
        return {"path": "log.mcap", "complete": True}
    try:
        info = LogReader(path).info()
    except LogError as err:
        return {"path": "log.mcap", "complete": False, "messages": 0, "detail": str(err)}
    until = (info.end_ns - info.start_ns) / 1e9 if info.message_count else 0.0
    return {"path": "log.mcap", "complete": info.complete, "messages": info.message_count,
            "until_s": round(until, 3),
            "detail": f"{info.message_count} messages recovered, up to sim {until:.2f} s "
                      "(what the recorder still held was lost)"}


def _ended(c: Supervised) -> str:
    if isinstance(c, RemoteChild) and c.lost:
        return f"{c.label} (pid {c.pid}) was lost with its host"
    return f"{c.label} (pid {c.pid}) exited with status {c.returncode}"


def _stop_all(children: list[Supervised], hub: Hub, grace_s: float) -> None:
    """Stop this host's processes and every agent's share at once."""
    local = [c for c in children if isinstance(c, processes.Child)]
    threads = [threading.Thread(target=a.stop, args=(grace_s,)) for a in hub.agents]
    for t in threads:
        t.start()
    processes.stop(local, grace_s)
    for t in threads:
        t.join()


def _supervisor_transport(client: ZenohSettings, scenario: Scenario, lockstep: bool,
                          can: CanSettings | None) -> Transport:
    """A Zenoh client like everyone else's, the robot bus on CAN when asked."""
    zenoh = open_transport("zenoh", settings=client)
    if can is None:
        return zenoh
    from bus.can.clock import FollowingClock
    from bus.can.routing import robot_bus_on_can
    from bus.catalogue import TRUTH

    clock = FollowingClock()
    transport = robot_bus_on_can(zenoh, scenario.robot, can, lockstep=lockstep,
                                 name="supervisor", clock=clock)
    transport.subscribe(TRUTH.key(scenario.robot),
                        lambda key, payload: clock.mark(TRUTH.message.FromString(payload)
                                                        .header.stamp_ns))
    return transport


def run_zenoh(scenario: Scenario, mode: str, out_dir: Path, progress: Progress | None = None,
              scenario_path: str | None = None, record: bool = True,
              manifest: Manifest | None = None, banner: str = "",
              can: CanSettings | None = None, can_modules: tuple[int, ...] = (),
              wall_epoch: bool = False) -> RunResult:
    """Run ``scenario`` as one process per part, placed by ``manifest`` (None: all here).

    ``banner`` is said once the input has passed every check (bad input is one line).
    With ``can`` the robot bus goes on that CAN bus (``deploy/can_run.py``);
    ``can_modules`` (realtime only) puts just those modules on it, bridged to
    the others on Zenoh, as a real board would join (hardware in the loop).
    ``wall_epoch``: the log's times start at the wall clock (``polybot run --wall-epoch``).
    """
    progress = progress or Progress(enabled=False)
    specs = process_specs(scenario, mode, record, scenario_path, wall_epoch,
                          robot_bus="can" if can is not None or can_modules else "zenoh")
    plan = bus = held_port = None
    first: list[processes.ProcessSpec] = []     # started before the rest, in this order
    if can_modules:
        missing = sorted(set(can_modules) - set(scenario.module_ids))
        if missing or mode != "realtime":
            raise PolybotError(f"--can-modules {list(can_modules)}: "
                               + (f"no module {missing} in the scenario" if missing else
                                  "a bridged bus runs in realtime only; add --mode realtime"))
        can = can or CanSettings()
    if can is not None:
        from deploy import can_run

        if manifest is not None:
            raise PolybotError("the robot bus on CAN runs on one host for now; leave out --hosts")
        plan = can_run.plan_bus(can, multiprocess=True)
        bus = plan.settings
        if plan.server_interface is not None:
            server, bus, held_port = can_run.server_spec(plan, scenario.robot)
            first.append(server)
        specs = can_run.with_can(specs, bus, mode, can_modules)
        if can_modules:
            first.append(can_run.bridge_spec(scenario.robot, bus))
    # Bad input ends here, before any process starts: placement, certificates, hosts.
    try:
        placement = place(specs, manifest)
        run_id = f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:6]}"
        hub = Hub.open(scenario.robot, placement, manifest, run_id)
    except BaseException:
        if held_port is not None:
            held_port.close()
        raise
    out_dir.mkdir(parents=True, exist_ok=True)
    if banner:
        progress.say(banner)
    here = manifest.supervisor if manifest is not None else ""
    # The supervisor joins as a client like everyone else: all it hears then
    # comes over one FIFO link, in causal order (docs/architecture.md, Time).
    started: list[processes.Child] = []
    try:
        for spec in first:      # the CAN server, then the bridge: up before anyone talks
            child = processes.start(spec, out_dir, hub.client(spec.identity), here)
            started.append(child)
            _wait_ready(child, int(spec.args[1]) if spec.role == "can-server" else None)
        sup_can = None if can_modules else bus
        node = Node(_supervisor_transport(hub.client("supervisor"), scenario,
                                          mode == "lockstep", sup_can),
                    scenario.robot, 0, inline=True, name="supervisor")
    except BaseException:
        processes.stop(started, 0.0)
        hub.close()
        raise
    finally:   # the CAN server listens (or the run ends): its port needs holding no longer
        if held_port is not None:
            held_port.close()
    supervisor = Supervisor(node, scenario, progress)

    interrupted = threading.Event()
    previous = signal.getsignal(signal.SIGINT)
    in_main = threading.current_thread() is threading.main_thread()
    if in_main:
        signal.signal(signal.SIGINT, lambda s, f: interrupted.set())

    children: list[Supervised] = list(started)
    physics: Supervised | None = None
    failure = ""
    fetch_failed: list[str] = []
    wall0 = time.monotonic()
    try:
        for host, spec in placement.processes:
            if host == placement.here:
                children.append(processes.start(spec, out_dir, hub.client(spec.identity), here))
            else:
                children.append(hub.agent(host).start(spec))
        for agent in hub.agents:
            agent.watch()
        physics = next(c for c in children if c.role == "physics")
        where = "" if manifest is None else f" on {len(placement.hosts)} hosts"
        progress.say(f"started {len(children)} processes{where}: physics (pid {physics.pid}), "
                     f"{len(scenario.module_ids)} modules{', recorder' if record else ''}"
                     f"{''.join(', ' + c.role for c in started)}; router at {hub.local}"
                     + (f"; robot bus on CAN: {bus.describe()}" if bus else ""))
        stopping = False
        reported: list[Supervised] = []
        while physics.poll() is None:
            if interrupted.is_set() and not stopping:
                stopping, failure = True, "interrupted (Ctrl-C)"
                supervisor.request_stop("interrupted")
                progress.say("interrupted: stopping every process")
                break
            lost = [a for a in hub.agents if a.lost_reason]
            if lost and not stopping:
                a = lost[0]
                names = ", ".join(c.spec.label for c in a.children) or "no process"
                failure = f"host {a.name} was lost ({a.lost_reason}); its processes: {names}"
                stopping = True
                progress.say(f"{failure}; ending the run")
                supervisor.request_stop(failure)
                break
            dead = [c for c in children if c is not physics and c.poll() is not None
                    and c not in reported]
            survivable = [c for c in dead if c.role == "module"
                          and scenario.task.on_module_loss == "continue"]
            for c in survivable:
                reported.append(c)
                progress.say(f"{_ended(c)}; the robot goes on without it "
                             "(on_module_loss = \"continue\")")
            dead = [c for c in dead if c not in survivable]
            if dead and not stopping and not supervisor.finished.is_set():
                c = dead[0]
                stopping = True
                failure = _ended(c)
                progress.say(f"{failure}; ending the run. Its last output:\n{c.tail()}")
                supervisor.request_stop(failure)
                break
            time.sleep(POLL_S)
        if physics.returncode not in (0, None) and not failure:
            failure = _ended(physics)
            progress.say(f"{failure}. Its last output:\n{physics.tail()}")
    finally:
        servers = [c for c in children if c.role == "can-server"]
        # A dead physics server sends no end of the run: nobody is finishing anything.
        physics_died = physics is not None and physics.returncode not in (0, None)
        _stop_all([c for c in children if c not in servers], hub,
                  DEAD_WORLD_GRACE_S if physics_died else GRACE_S)
        for agent in hub.agents:
            fetch_failed += agent.fetch(out_dir)
        if in_main:
            signal.signal(signal.SIGINT, previous)
        progress.done()
        node.close()
        hub.close()
        processes.stop(servers, 0.0)     # last: the others close their buses on it first
    wall = time.monotonic() - wall0
    leaked = [c for c in children if c.poll() is None]
    if leaked:
        raise RunError(f"could not stop {', '.join(c.label for c in leaked)}")
    evaluation = supervisor.evaluate(failure)
    infos = [ProcessInfo(c.role, c.module_id, c.pid,
                         None if isinstance(c, RemoteChild) and c.lost else c.returncode,
                         c.host or None) for c in children]
    summary = build_summary(scenario, "zenoh" if can is None or can_modules else "can", mode,
                            wall, supervisor, evaluation, infos)
    summary["router"] = hub.local
    summary["bus"] = _bus_summary(children, node, out_dir)
    recorder = next((c for c in children if c.role == "recorder"), None)
    if recorder is not None:
        summary["log"] = _log_summary(out_dir, recorder)
        if not summary["log"]["complete"]:
            progress.say(f"the log is torn ({_ended(recorder)}): {summary['log']['detail']}")
    if plan is not None and bus is not None:
        _can_summary(summary, plan, bus, node.transport, out_dir, can_modules)
    if manifest is not None:
        summary["hosts"] = {"manifest": str(manifest.path), "launcher": manifest.supervisor,
                            "secure": manifest.secure,
                            "agents": {h.name: str(h.router) for h in manifest.agents},
                            "fetch_failed": fetch_failed}
    write_summary(out_dir, summary)
    return RunResult(out_dir, summary, evaluation, infos, supervisor.face_track)
