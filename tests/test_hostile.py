"""A hostile publisher during a real run over Zenoh on loopback, with no access control.

The rogue (``tests/rogue.py``) joins the demo's router and attacks from the
first tick to the last. The run must dock as if it were not there (lockstep:
the same phases, end errors and sim time as the demo without it), and the
summary must say what the robot saw, drop by drop. With access control on,
the router refuses the rogue's puts: ``tests/test_hosts_net.py``.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import GROW, ROOT, polybot_cmd

pytestmark = pytest.mark.slow


def _endpoint(proc: subprocess.Popen[str], timeout: float = 60) -> str:
    deadline = time.monotonic() + timeout
    assert proc.stderr is not None
    while time.monotonic() < deadline:
        m = re.search(r"router at (tcp/127\.0\.0\.1:\d+)", proc.stderr.readline())
        if m:
            return m.group(1)
    raise AssertionError("the launcher never said where its router is")


def test_the_demo_docks_while_a_rogue_attacks_and_the_summary_counts_what_it_saw(
        grow_run, tmp_path: Path) -> None:
    out = tmp_path / "run"
    run = subprocess.Popen(polybot_cmd("run", GROW, "--transport", "zenoh", "--out", str(out)),
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           start_new_session=True)
    rogue = None
    try:
        endpoint = _endpoint(run)
        rogue = subprocess.Popen([sys.executable, "-m", "tests.intruder", "rogue", "--connect",
                                  endpoint, "--robot", "grow", "--seconds", "120"],
                                 cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True, start_new_session=True)
        stdout, stderr = run.communicate(timeout=240)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
        if rogue is not None:       # it stops once the run's supervisor has gone
            try:
                report = rogue.communicate(timeout=20)[0]
            except subprocess.TimeoutExpired:
                os.killpg(rogue.pid, signal.SIGKILL)
                rogue.communicate()
                raise
    assert run.returncode == 0, stdout + stderr
    attack = json.loads(report.strip().splitlines()[-1])
    assert attack["connected"] and attack["rounds"] > 10, attack
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] is True, summary["failure"]

    # Lockstep: nothing the rogue sent changed what the robot did.
    _, clean = grow_run
    reference = json.loads((clean / "summary.json").read_text())
    assert summary["sim_time_s"] == reference["sim_time_s"]
    assert summary["phases"] == reference["phases"]
    assert summary["coordinator"]["terms"] == [{"epoch": 1, "leader": 1}]
    assert summary["topology"] == reference["topology"]

    # ... and the summary says what each kind of attack ran into.
    bus = summary["bus"]
    reasons = bus["by_reason"]
    for reason in ("undecodable", "stale", "unannounced", "usurper", "forged", "impersonated",
                   "conflicting", "misattributed", "unknown", "future"):
        assert reasons.get(reason, 0) > 0, (reason, reasons)
    assert bus["unreported"] == []
    modules = {name: p for name, p in bus["processes"].items() if name.startswith("module")}
    assert len(modules) == 7
    # A command from a module that does not coordinate, or with a forged header, is refused
    # by its target; one in the coordinator's own name is known as false by the coordinator.
    assert any(p["dropped"].get("joint_cmd usurper") for p in modules.values())
    assert modules["module 1"]["dropped"].get("joint_cmd impersonated", 0) > 0
    sup = bus["processes"]["supervisor"]["dropped"]
    assert sup.get("mission usurper", 0) > 0, "a forged mission success was not refused"
    assert sup.get("topology usurper", 0) > 0
    assert sup.get("truth undecodable", 0) > 0
    assert bus["processes"]["physics"]["dropped"].get("drive undecodable", 0) > 0
    assert "module 99" not in json.dumps(summary["processes"])
