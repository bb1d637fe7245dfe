"""What the fault tests share: a run they can hurt, a watcher on its bus, and the figures.

A :class:`FaultRun` is ``polybot run`` over Zenoh in its own process group,
its stderr read line by line with the time each line came. A :class:`Watcher`
joins the run's router and keeps, with its arrival time, every phase report,
election, sim status and liveliness change the robot published. Each fault
test reports how long detection took with :func:`figure`: one printed line
and an entry in ``runs/faults.json`` (``POLYBOT_FAULT_FIGURES`` to move it),
which the README's "Faults it survives" table is built from.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import psutil

from bus.catalogue import ELECTION, LIVELINESS_SEEN, PHASE, SIM_STATUS
from bus.node import Node
from bus.transport import open_transport
from bus.zenoh_config import ZenohSettings
from tests.conftest import ROOT, polybot_cmd

FIGURES = Path(os.environ.get("POLYBOT_FAULT_FIGURES", ROOT / "runs" / "faults.json"))


def figure(key: str, *, fault: str, detected: str, outcome: str, command: str,
           **values: Any) -> None:
    """Print one fault's figures and keep them in :data:`FIGURES` (merged by key): the fault
    in words, when it was detected and what the run did (measured, in words for the README's
    table), the command that measures it, and the raw figures."""
    values = dict(fault=fault, detected=detected, outcome=outcome, command=command, **values)
    print(f"FAULT {key}: " + ", ".join(f"{k} {v}" for k, v in values.items()))
    FIGURES.parent.mkdir(parents=True, exist_ok=True)
    # make test's xdist workers record figures side by side: one merge at a time, and a
    # reader never sees a half-written file
    with open(FIGURES.with_name(FIGURES.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            known = json.loads(FIGURES.read_text())
        except (OSError, ValueError):
            known = {}
        known[key] = {**values, "measured": time.strftime("%Y-%m-%d %H:%M:%S")}
        partial = FIGURES.with_name(f"{FIGURES.name}.{os.getpid()}.partial")
        partial.write_text(json.dumps(known, indent=1, sort_keys=True) + "\n")
        partial.replace(FIGURES)


TABLE_KEYS = ("sigkill_module_medium_range", "sigkill_module_continue", "sigstop_module_2s",
              "sigstop_module_30s", "sigkill_physics", "sigkill_recorder", "sigkill_launcher",
              "sigkill_coordinator_twice", "link_cut_3s", "disk_full_at_start",
              "disk_fills_during_run")
"""The README's rows, in order (a figure not yet measured is left out, and named)."""
BEGIN, END = "<!-- faults table: python -m tests.faults --table -->", "<!-- end faults table -->"


def table(figures: dict[str, dict[str, Any]]) -> str:
    """The "Faults it survives" table, from :data:`FIGURES`' entries."""
    rows = ["| fault | detected | outcome | command |", "|---|---|---|---|"]
    for key in TABLE_KEYS:
        if "fault" in figures.get(key, {}):
            f = figures[key]
            rows.append(f"| {f['fault']} | {f['detected']} | {f['outcome']} | "
                        f"`{f['command']}` |")
    return "\n".join(rows)


def rewrite_readme(readme: Path, figures: dict[str, dict[str, Any]]) -> list[str]:
    """Put the table between the README's markers; the keys without a figure."""
    text = readme.read_text()
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise SystemExit(f"{readme}: no {BEGIN} ... {END} markers; add them where the table goes")
    readme.write_text(text[:start + len(BEGIN)] + "\n" + table(figures) + "\n"
                      + text[end:])
    return [k for k in TABLE_KEYS if "fault" not in figures.get(k, {})]


def main() -> int:
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="python -m tests.faults",
                                     description="the README's faults table from the figures")
    parser.add_argument("--table", action="store_true", required=True,
                        help="rewrite the table between the README's markers")
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md")
    args = parser.parse_args()
    try:
        figures = json.loads(FIGURES.read_text())
    except (OSError, ValueError) as err:
        print(f"no figures in {FIGURES} ({err}); run pytest tests/test_faults.py "
              "tests/test_disk.py tests/test_hosts_net.py first", file=sys.stderr)
        return 2
    missing = rewrite_readme(args.readme, figures)
    if missing:
        print(f"not measured yet, left out: {', '.join(missing)}", file=sys.stderr)
    return 0


class FaultRun:
    """``polybot run SCENARIO --transport zenoh`` that a test can hurt."""

    def __init__(self, scenario: str, out: Path, *extra: str) -> None:
        self.out = out
        self.proc = subprocess.Popen(polybot_cmd("run", scenario, "--transport", "zenoh",
                                                 "--out", str(out), *extra),
                                     cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, start_new_session=True)
        self.lines: list[tuple[float, str]] = []
        self._seen: dict[int, psutil.Process] = {}
        self._new = threading.Condition()
        self.stdout = ""
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self._out_reader = threading.Thread(target=self._read_stdout, daemon=True)
        self._out_reader.start()
        self.endpoint = self.wait_line(r"router at (tcp/127\.0\.0\.1:\d+)", 60)[1].group(1)

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            with self._new:
                self.lines.append((time.monotonic(), line))
                self._new.notify_all()

    def _read_stdout(self) -> None:
        assert self.proc.stdout is not None
        self.stdout = self.proc.stdout.read()

    @property
    def stderr(self) -> str:
        return "".join(line for _, line in self.lines)

    def wait_line(self, pattern: str, timeout: float) -> tuple[float, re.Match[str]]:
        """When the first stderr line matching ``pattern`` came, and the match."""
        deadline = time.monotonic() + timeout
        with self._new:
            while True:
                for t, line in self.lines:
                    m = re.search(pattern, line)
                    if m:
                        return t, m
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    raise AssertionError(f"no line matching {pattern!r}; stderr:\n{self.stderr}")
                self._new.wait(min(left, 0.2))

    def children(self) -> list[psutil.Process]:
        """The launcher's processes now (each its own session: kill_all ends them by pid)."""
        try:
            now = psutil.Process(self.proc.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            now = []
        self._seen.update({p.pid: p for p in now})
        return now

    def child(self, marker: str) -> psutil.Process:
        """The child whose command line holds ``marker`` (``module-4.json``, ``bus.recorder``)."""
        for p in self.children():
            try:
                if marker in " ".join(p.cmdline()):
                    return p
            except psutil.Error:        # one that died (a zombie until the launcher reaps it)
                continue
        raise AssertionError(f"no process of the run has {marker!r} in its command line")

    def finish(self, timeout: float) -> int:
        """Its exit status, once it ends; killed (group and all) if it has not within ``timeout``."""
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
            raise
        finally:
            self._reader.join(timeout=5)
            self._out_reader.join(timeout=5)
        return self.proc.returncode

    def kill_all(self) -> None:
        """Whatever is left of it (a test that failed midway): the launcher's group, then
        every child it was seen to have, by pid."""
        if self.proc.poll() is None:
            self.children()
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        for p in self._seen.values():
            if _running(p):
                p.kill()

    def summary(self) -> dict[str, Any]:
        return json.loads((self.out / "summary.json").read_text())


@dataclass
class Seen:
    at: float
    msg: Any


@dataclass
class Watcher:
    """A client of a run's router that keeps what the robot said, with arrival times."""

    endpoint: str
    robot: str
    phases: list[Seen] = field(default_factory=list)
    elections: list[Seen] = field(default_factory=list)
    status: list[Seen] = field(default_factory=list)
    liveliness: list[Seen] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.node = Node(open_transport("zenoh", settings=ZenohSettings(
            mode="client", connect=(self.endpoint,))), self.robot, 250, name="watcher")
        self._new = threading.Condition()
        for topic, into in ((PHASE, self.phases), (ELECTION, self.elections),
                            (SIM_STATUS, self.status), (LIVELINESS_SEEN, self.liveliness)):
            self.node.subscribe(topic, lambda m, k, into=into: self._keep(into, m))

    def _keep(self, into: list[Seen], msg: Any) -> None:
        with self._new:
            into.append(Seen(time.monotonic(), msg))
            self._new.notify_all()

    def wait(self, into: list[Seen], test: Any, timeout: float, what: str) -> Seen:
        deadline = time.monotonic() + timeout
        with self._new:
            while True:
                found = next((s for s in into if test(s.msg)), None)
                if found is not None:
                    return found
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"never saw {what}")
                self._new.wait(min(left, 0.2))

    def sim_s(self) -> float:
        """The newest sim time the physics server announced."""
        with self._new:
            return self.status[-1].msg.sim_time_s if self.status else 0.0

    def close(self) -> None:
        self.node.close()


def gone(procs: list[psutil.Process], timeout: float) -> list[psutil.Process]:
    """Those of ``procs`` still running after ``timeout`` (none: all ended)."""
    deadline = time.monotonic() + timeout
    while True:
        alive = [p for p in procs if _running(p)]
        if not alive or time.monotonic() >= deadline:
            return alive
        time.sleep(0.05)


def _running(p: psutil.Process) -> bool:
    try:
        return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def exit_time(procs: list[psutil.Process], timeout: float) -> float | None:
    """Seconds until the last of ``procs`` ended, or None if some outlived ``timeout``."""
    t0 = time.monotonic()
    return None if gone(procs, timeout) else time.monotonic() - t0


if __name__ == "__main__":
    raise SystemExit(main())
