"""A whole run in one process over the ``local`` transport, for fast evaluation.

The same components as the multi-process run (physics server, one
ModuleRuntime per segment, recorder, supervisor), each on its own
LocalTransport of one private channel, with handlers run inline.
"""

from __future__ import annotations

import os
import signal
import time
import uuid
from pathlib import Path

from bus.node import Node
from bus.recorder import RecorderRuntime
from bus.transport import open_transport
from deploy.flash import module_configs
from deploy.progress import Progress
from deploy.summary import ProcessInfo, RunResult, build_summary, write_summary
from deploy.supervisor import Supervisor
from modules.runtime import ModuleRuntime
from physics.scenario import Scenario
from physics.server import PhysicsServer


def run_local(scenario: Scenario, mode: str, out_dir: Path, progress: Progress | None = None,
              record: bool = True) -> RunResult:
    out_dir.mkdir(parents=True, exist_ok=True)
    progress = progress or Progress(enabled=False)
    channel = f"run-{uuid.uuid4().hex}"
    nodes: list[Node] = []

    def node(src: int, name: str) -> Node:
        n = Node(open_transport("local", channel=channel), scenario.robot, src, inline=True,
                 name=name)
        nodes.append(n)
        return n

    wall0 = time.monotonic()
    supervisor = Supervisor(node(0, "supervisor"), scenario, progress)
    recorder = RecorderRuntime(node(0, "recorder"), out_dir / "log.mcap") if record else None
    modules = [ModuleRuntime(node(c.firmware.module_id, f"module {c.firmware.module_id}"), c)
               for c in module_configs(scenario, lockstep=mode == "lockstep")]
    physics = PhysicsServer(node(0, "physics"), scenario, mode, expect_recorder=record,
                            expect_supervisor=True)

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
    write_summary(out_dir, summary)
    return RunResult(out_dir, summary, evaluation, processes)


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
