"""The multi-process run over Zenoh: one OS process per part, supervised.

The launcher process is the run's Zenoh router (listening on 127.0.0.1 at a
free port, multicast scouting off) and its supervisor. It starts the
recorder, one process per segment and the physics server as fresh
interpreters (``python -m ...``, never a fork), each in its own process
group, with its output in ``DIR/logs/``. A child that dies before the end is
reported with its exit status and the run ends cleanly; Ctrl-C or the end of
the scenario stops everything within a few seconds.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from bus.errors import RunError
from bus.node import Node
from bus.transport import open_transport
from bus.zenoh_config import ZenohSettings, free_port, loopback_endpoint
from deploy.flash import module_configs
from deploy.progress import Progress
from deploy.summary import ProcessInfo, RunResult, build_summary, write_summary
from deploy.supervisor import Supervisor
from physics.scenario import Scenario

GRACE_S = 3.0   # after the physics server ends: time for the others to close their sessions
TERM_S = 1.0    # after SIGTERM, before SIGKILL
POLL_S = 0.05


@dataclass
class Child:
    role: str
    module_id: int | None
    popen: subprocess.Popen[bytes]
    log_path: Path

    @property
    def label(self) -> str:
        return self.role if self.module_id is None else f"{self.role} {self.module_id}"

    def tail(self, lines: int = 5) -> str:
        try:
            text = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join("    " + line for line in text[-lines:])


def _spawn(role: str, module_id: int | None, args: list[str], logs: Path) -> Child:
    name = role if module_id is None else f"{role}-{module_id}"
    log_path = logs / f"{name}.log"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(log_path, "wb") as log:
        popen = subprocess.Popen([sys.executable, "-m", *args], stdout=log,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 start_new_session=True, env=env)
    return Child(role, module_id, popen, log_path)


def _stop_children(children: list[Child], grace_s: float) -> None:
    """Wait ``grace_s`` for the children to exit, then SIGTERM, then SIGKILL their groups."""
    deadline = time.monotonic() + grace_s
    for sig, wait_s in ((None, grace_s), (signal.SIGTERM, TERM_S), (signal.SIGKILL, TERM_S)):
        alive = [c for c in children if c.popen.poll() is None]
        if not alive:
            return
        if sig is not None:
            for c in alive:
                try:
                    os.killpg(c.popen.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait_s
        for c in alive:
            try:
                c.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass


def run_zenoh(scenario: Scenario, mode: str, out_dir: Path, progress: Progress | None = None,
              scenario_path: str | None = None, record: bool = True) -> RunResult:
    progress = progress or Progress(enabled=False)
    out_dir.mkdir(parents=True, exist_ok=True)
    logs = out_dir / "logs"
    flash = out_dir / "flash"
    logs.mkdir(exist_ok=True)
    flash.mkdir(exist_ok=True)
    endpoint = loopback_endpoint(free_port())
    router = open_transport("zenoh", settings=ZenohSettings(mode="router", listen=(endpoint,)))
    client = ZenohSettings(mode="client", connect=(endpoint,))
    # The supervisor joins as a client like everyone else: all it hears then
    # comes over one FIFO link, in causal order (docs/architecture.md, Time).
    node = Node(open_transport("zenoh", settings=client), scenario.robot, 0, inline=True,
                name="supervisor")
    supervisor = Supervisor(node, scenario, progress)
    child_zenoh = client.to_args()

    interrupted = threading.Event()
    previous = signal.getsignal(signal.SIGINT)
    in_main = threading.current_thread() is threading.main_thread()
    if in_main:
        signal.signal(signal.SIGINT, lambda s, f: interrupted.set())

    children: list[Child] = []
    failure = ""
    wall0 = time.monotonic()
    try:
        if record:
            children.append(_spawn("recorder", None, ["bus.recorder", "--robot", scenario.robot,
                                                      "--out", str(out_dir / "log.mcap"),
                                                      *child_zenoh], logs))
        for config in module_configs(scenario, lockstep=mode == "lockstep"):
            path = flash / f"module-{config.firmware.module_id}.json"
            config.write(path)
            children.append(_spawn("module", config.firmware.module_id,
                                   ["modules.process", "--flash", str(path), *child_zenoh], logs))
        physics = _spawn("physics", None,
                         ["physics.process", scenario_path or scenario.path,
                          *(["--seed", str(scenario.seed)] if scenario.trial is None else
                            ["--seed", str(scenario.trial[0]), "--trial", str(scenario.trial[1]),
                             "--stream", scenario.trial[2]]),
                          "--mode", mode, "--expect-supervisor",
                          *(["--expect-recorder"] if record else []), *child_zenoh],
                         logs)
        children.append(physics)
        progress.say(f"started {len(children)} processes: physics (pid {physics.popen.pid}), "
                     f"{len(scenario.module_ids)} modules{', recorder' if record else ''}; "
                     f"router at {endpoint}")
        stopping = False
        reported: list[Child] = []
        while physics.popen.poll() is None:
            if interrupted.is_set() and not stopping:
                stopping, failure = True, "interrupted (Ctrl-C)"
                supervisor.request_stop("interrupted")
                progress.say("interrupted: stopping every process")
                _stop_children([physics], GRACE_S)
                break
            dead = [c for c in children if c is not physics and c.popen.poll() is not None
                    and c not in reported]
            survivable = [c for c in dead if c.role == "module"
                          and scenario.task.on_module_loss == "continue"]
            for c in survivable:
                reported.append(c)
                progress.say(f"{c.label} (pid {c.popen.pid}) exited with status "
                             f"{c.popen.returncode}; the robot goes on without it "
                             "(on_module_loss = \"continue\")")
            dead = [c for c in dead if c not in survivable]
            if dead and not stopping and not supervisor.finished.is_set():
                c = dead[0]
                stopping = True
                failure = f"{c.label} (pid {c.popen.pid}) exited with status {c.popen.returncode}"
                progress.say(f"{failure}; ending the run. Its last output:\n{c.tail()}")
                supervisor.request_stop(failure)
                _stop_children([physics], GRACE_S)
                break
            time.sleep(POLL_S)
        if physics.popen.returncode not in (0, None) and not failure:
            failure = (f"physics (pid {physics.popen.pid}) exited with status "
                       f"{physics.popen.returncode}")
            progress.say(f"{failure}. Its last output:\n{physics.tail()}")
    finally:
        _stop_children(children, GRACE_S)
        if in_main:
            signal.signal(signal.SIGINT, previous)
        progress.done()
        node.close()
        router.close()
    wall = time.monotonic() - wall0
    leaked = [c for c in children if c.popen.poll() is None]
    if leaked:
        raise RunError(f"could not stop {', '.join(c.label for c in leaked)}")
    evaluation = supervisor.evaluate(failure)
    processes = [ProcessInfo(c.role, c.module_id, c.popen.pid, c.popen.returncode)
                 for c in children]
    summary = build_summary(scenario, "zenoh", mode, wall, supervisor, evaluation, processes)
    summary["router"] = endpoint
    write_summary(out_dir, summary)
    return RunResult(out_dir, summary, evaluation, processes)
