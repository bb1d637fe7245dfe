"""The cycle task: dock, latch, undock, again (``[task] kind = "cycle"``, bench/soak.py)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import pytest

from bus.errors import ScenarioError
from physics.scenario import parse_scenario
from tests.conftest import TEST_SCENARIOS, run_polybot

CYCLE = TEST_SCENARIOS / "cycle_twice.toml"


def _raw(**task: Any) -> dict[str, Any]:
    raw = tomllib.loads(CYCLE.read_text())
    raw["task"].update(task)
    return raw


def test_a_cycle_is_every_phase_and_the_undock() -> None:
    task = parse_scenario(_raw()).task
    assert (task.kind, task.cycles, task.release) == ("cycle", 2, (6, 1))
    for bad, key in (({"release": [7, 1]}, "task.kind"), ({"cycles": -1}, "task.cycles"),
                     ({"phases": ["long_range"]}, "task.release")):
        with pytest.raises(ScenarioError) as err:
            parse_scenario(_raw(**bad))
        assert err.value.key == key, str(err.value)
    raw = _raw(kind="dock")
    with pytest.raises(ScenarioError, match="has no rounds"):
        parse_scenario(raw)


@pytest.mark.slow
def test_the_grow_arm_docks_latches_and_undocks_twice(tmp_path: Path) -> None:
    out = tmp_path / "run"
    done = run_polybot("run", str(CYCLE), "--transport", "local", "--out", str(out), "--quiet")
    summary = json.loads((out / "summary.json").read_text())
    assert done.returncode == 0, done.stderr + str(summary["failure"])
    names = [p["name"] for p in summary["phases"]]
    assert names == ["long_range", "medium_range", "short_range", "latch", "release"] * 2
    assert all(p["ok"] for p in summary["phases"])
    releases = [p for p in summary["phases"] if p["name"] == "release"]
    assert all(p["released_mm"] >= 10 for p in releases), releases
    assert summary["mission"]["state"] == "succeeded"
