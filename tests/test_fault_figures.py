"""tests/faults.py's figures file: processes that record side by side lose nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from tests.conftest import ROOT

RECORD = """
import sys
from tests.faults import figure
for i in range(int(sys.argv[2])):
    figure(f"w{sys.argv[1]}-{i}", fault="f", detected="d", outcome="o", command="c", i=i)
"""


def test_figures_recorded_by_processes_side_by_side_all_land(tmp_path: Path) -> None:
    figures = tmp_path / "faults.json"
    env = {**os.environ, "POLYBOT_FAULT_FIGURES": str(figures)}
    workers = [subprocess.Popen([sys.executable, "-c", RECORD, str(w), "40"], cwd=ROOT, env=env,
                                stdout=subprocess.DEVNULL) for w in range(4)]
    for p in workers:
        assert p.wait(60) == 0
    known = json.loads(figures.read_text())
    assert sorted(known) == sorted(f"w{w}-{i}" for w in range(4) for i in range(40))
    assert {v["i"] for v in known.values()} == set(range(40))
    assert [f.name for f in tmp_path.iterdir() if f.name.endswith(".partial")] == []
