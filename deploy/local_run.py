"""A whole run in one process over the ``local`` transport, for fast evaluation.

The same components as the multi-process run (physics server, one
ModuleRuntime per segment, recorder, supervisor), each on its own
LocalTransport of one private channel, with handlers run inline.
"""

from __future__ import annotations

import os
import signal
from dataclasses import replace
import time
import uuid
from pathlib import Path

from bus.can.settings import CanSettings
from bus.node import Node
from bus.recorder import RecorderRuntime
from bus.report import BusReport, bus_summary
from bus.transport import Transport, open_transport
from deploy.flash import module_configs
from deploy.log_meta import describe_run
from deploy.progress import Progress
from deploy.summary import ProcessInfo, RunResult, build_summary, write_summary
from deploy.supervisor import Supervisor
from modules.runtime import ModuleRuntime
from physics.scenario import Scenario
from physics.server import PhysicsServer


def run_local(scenario: Scenario, mode: str, out_dir: Path, progress: Progress | None = None,
              record: bool = True, can: CanSettings | None = None,
              wall_epoch: bool = False) -> RunResult:
    """The run in this process; with ``can``, the robot bus on that CAN bus (python-can's
    in-process ``virtual`` by default, each participant a bus of its own)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    progress = progress or Progress(enabled=False)
    channel = f"run-{uuid.uuid4().hex}"
    nodes: list[Node] = []
    plan = None
    if can is not None:
        from deploy.can_run import plan_bus

        plan = plan_bus(can, multiprocess=False)
        if plan.settings.interface in ("virtual", "emulated") and plan.settings.channel is None:
            plan = replace(plan, settings=replace(plan.settings, channel=channel))

    def transport(name: str) -> Transport:
        local = open_transport("local", channel=channel)
        if plan is None or name == "physics":    # the world is not on the robot's bus
            return local
        from bus.can.routing import robot_bus_on_can

        return robot_bus_on_can(local, scenario.robot, plan.settings,
                                lockstep=mode == "lockstep", name=name, clock=sim_clock)

    def node(src: int, name: str) -> Node:
        n = Node(transport(name), scenario.robot, src, inline=True, name=name)
        nodes.append(n)
        return n

    physics: PhysicsServer | None = None

    def sim_clock() -> int:      # realtime CAN: one process, one sim clock to stamp arrivals
        return physics.tick * physics.period_ns if physics is not None else 0

    wall0 = time.monotonic()
    configs = module_configs(scenario, lockstep=mode == "lockstep")
    supervisor = Supervisor(node(0, "supervisor"), scenario, progress)
    recorder = (RecorderRuntime(node(0, "recorder"), out_dir / "log.mcap",
                                describe_run(scenario, "local", mode, configs, wall_epoch,
                                             "can" if can is not None else "local"))
                if record else None)
    modules = [ModuleRuntime(node(c.firmware.module_id, f"module {c.firmware.module_id}"), c)
               for c in configs]
    physics = PhysicsServer(node(0, "physics"), scenario, mode, expect_recorder=record,
                            expect_supervisor=True, can_ticks=plan is not None)

    previous = signal.getsignal(signal.SIGINT)
    interrupted = []

    def on_sigint(signum: int, frame: object) -> None:
        interrupted.append(True)
        physics.abort.set()

    in_main = _in_main_thread()
    if in_main:
        signal.signal(signal.SIGINT, on_sigint)
    try:
        physics.run()
    finally:
        if in_main:
            signal.signal(signal.SIGINT, previous)
        for n in reversed(nodes):
            n.close()
        if recorder is not None:
            recorder.close()
    progress.done()
    wall = time.monotonic() - wall0
    evaluation = supervisor.evaluate("interrupted (Ctrl-C)" if interrupted else "")
    pid = os.getpid()
    processes = ([ProcessInfo("physics", None, pid)] +
                 [ProcessInfo("module", m.module_id, pid) for m in modules] +
                 ([ProcessInfo("recorder", None, pid)] if record else []))
    summary = build_summary(scenario, "local", mode, wall, supervisor, evaluation, processes)
    summary["bus"] = bus_summary(
        BusReport.of(n, recorder.log.malformed if recorder is not None and n is recorder.node
                     else None) for n in nodes)
    if plan is not None:
        from deploy.can_run import can_summary

        reports = [n.transport.can.report() for n in nodes[1:] if n.name != "physics"]
        bus = nodes[0].transport.can.report(int(summary["sim_time_s"] * 1e9))
        summary["robot_bus"] = "can"
        summary["can"] = can_summary(plan, plan.settings, bus, reports, summary["sim_time_s"])
    write_summary(out_dir, summary)
    return RunResult(out_dir, summary, evaluation, processes, supervisor.face_track)


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
