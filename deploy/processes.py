"""The processes of a run: what each one is (a typed spec any host can start) and
how a host starts, watches and stops its own.

The launcher starts the processes placed on its host with :func:`start`; an
agent (``deploy/hosts/agent.py``) starts those placed on its host with the
same function, from the same :class:`ProcessSpec` sent over the agent
protocol. Every process is a fresh interpreter (``python -m ...``, never a
fork) in its own process group, its output in ``logs/<name>.log``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from bus.errors import DiskError, PolybotError
from bus.report import report_path
from bus.zenoh_config import ZenohSettings

ROLES = ("recorder", "module", "physics", "can-server", "bridge")
REPORTING = ("recorder", "module", "physics")   # leave a bus report at exit (bus/report.py)
MODES = ("lockstep", "realtime")
TERM_S = 1.0    # after SIGTERM, before SIGKILL


@dataclass(frozen=True)
class ProcessSpec:
    """One process of a run. ``files`` (run-folder path -> text) are written before it starts."""

    role: str
    robot: str
    module_id: int | None = None
    files: dict[str, str] = field(default_factory=dict)
    scenario_file: str = ""      # physics: which of ``files`` is the scenario
    seed: int = 0
    trial: int | None = None
    stream: str | None = None    # the seed stream of ``trial`` (physics/trial.py)
    mode: str = "lockstep"
    expect_recorder: bool = False
    # The robot bus on CAN (deploy/can_run.py): the --can-* arguments of its
    # bus; the physics server's frame counts in lockstep; a CAN server's own.
    robot_bus: tuple[str, ...] = ()
    can_ticks: bool = False
    args: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise PolybotError(f"unknown process role {self.role!r}; one of {', '.join(ROLES)}")
        if (self.role == "module") != (self.module_id is not None):
            raise PolybotError(f"a {self.role} process {'needs' if self.role == 'module' else 'has no'} "
                               "module id")
        if self.mode not in MODES:
            raise PolybotError(f"mode {self.mode!r} is not one of {', '.join(MODES)}")
        for name in self.files:
            p = PurePosixPath(name)
            if p.is_absolute() or ".." in p.parts or not p.parts:
                raise PolybotError(f"file {name!r} is not a path inside the run folder")
        if self.role == "physics" and self.scenario_file not in self.files:
            raise PolybotError("a physics process needs its scenario among its files")

    @property
    def name(self) -> str:
        return self.role if self.module_id is None else f"{self.role}-{self.module_id}"

    @property
    def label(self) -> str:
        return self.role if self.module_id is None else f"{self.role} {self.module_id}"

    @property
    def identity(self) -> str:
        """Its certificate's common name (``deploy/hosts/certs.py``)."""
        return self.name

    @property
    def uses_zenoh(self) -> bool:
        return self.role != "can-server"

    def argv(self, run_dir: Path) -> list[str]:
        """``python -m`` arguments, without the Zenoh ones."""
        can = (["--robot-bus", "can", "--can-report", str(run_dir / "can" / f"{self.name}.json"),
                *self.robot_bus] if self.robot_bus else [])
        report = (["--bus-report", str(report_path(run_dir / "logs", self.name))]
                  if self.role in REPORTING else [])
        can += report
        if self.role == "recorder":
            from bus.recorder import LOG_DESCRIPTION

            described = ([f"--describe={run_dir / LOG_DESCRIPTION}"]
                         if LOG_DESCRIPTION in self.files else [])
            return ["bus.recorder", "--robot", self.robot, "--out", str(run_dir / "log.mcap"),
                    "--mode", self.mode, *can, *described]
        if self.role == "module":
            return ["modules.process", "--flash", str(run_dir / f"flash/{self.name}.json"), *can]
        if self.role == "can-server":
            return ["bus.can.server", *self.args]
        if self.role == "bridge":
            return ["deploy.cli", "can", "bridge", "--robot", self.robot, *can]
        args = ["physics.process", str(run_dir / self.scenario_file), "--seed", str(self.seed)]
        if self.trial is not None:
            args += ["--trial", str(self.trial)]
        if self.stream is not None:
            args += ["--stream", self.stream]
        args += ["--mode", self.mode, "--expect-supervisor"]
        args += ["--can-ticks"] if self.can_ticks else []
        return args + (["--expect-recorder"] if self.expect_recorder else []) + report

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, raw: dict[str, Any]) -> ProcessSpec:
        try:
            return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()})
        except TypeError as err:
            raise PolybotError(f"not a process spec ({err})") from None


@dataclass
class Child:
    """A process this host started."""

    spec: ProcessSpec
    popen: subprocess.Popen[bytes]
    log_path: Path
    host: str = ""

    @property
    def role(self) -> str:
        return self.spec.role

    @property
    def module_id(self) -> int | None:
        return self.spec.module_id

    @property
    def label(self) -> str:
        return self.spec.label + (f" on {self.host}" if self.host else "")

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        return self.popen.poll()

    @property
    def returncode(self) -> int | None:
        return self.popen.returncode

    def tail(self, lines: int = 5) -> str:
        try:
            text = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join("    " + line for line in text[-lines:])


def start(spec: ProcessSpec, run_dir: Path, zenoh: ZenohSettings, host: str = "") -> Child:
    """Write the spec's files into ``run_dir`` and start it there."""
    for name, text in spec.files.items():
        path = run_dir / name
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
        except OSError as err:
            raise DiskError(path, err) from err
    logs = run_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    log_path = logs / f"{spec.name}.log"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(log_path, "wb") as log:
        zenoh_args = zenoh.to_args() if spec.uses_zenoh else []
        popen = subprocess.Popen([sys.executable, "-m", *spec.argv(run_dir), *zenoh_args],
                                 stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 start_new_session=True, env=env)
    return Child(spec, popen, log_path, host)


def stop(children: list[Child], grace_s: float) -> None:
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
