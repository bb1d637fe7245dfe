"""The README's speed table is written whole from bench/speed_goals.py's saved report."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _speed_goals():
    spec = importlib.util.spec_from_file_location("speed_goals", ROOT / "bench" / "speed_goals.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


REPORT = {"measured_at": "2026-12-16 21:00 UTC", "results": [
    {"goal_name": "demo_zenoh", "what": "demo over zenoh", "measured": 7.5, "goal": 10.0,
     "limit": 160.0, "unit": "x real time", "met": False, "loop_wall_s": 5.7, "sim_s": 42.7},
    {"goal_name": "latency", "what": "IR to command", "unit": "ms", "met": True,
     "measured": {"p50_ms": 0.9, "p99_ms": 1.8}, "goal": {"p50_ms": 1.0, "p99_ms": 2.0},
     "limit": {"p50_ms": 0.4, "p99_ms": 1.1}},
    {"goal_name": "eval", "what": "eval", "error": ["boom"]},
]}


def test_the_table_is_rewritten_between_the_markers_and_nothing_else(tmp_path: Path) -> None:
    goals = _speed_goals()
    saved = tmp_path / "speed_goals.json"
    saved.write_text(json.dumps(REPORT))
    readme = tmp_path / "README.md"
    readme.write_text(f"before\n{goals.BEGIN}\nold table\n{goals.END}\nafter\n")
    goals.ROOT = tmp_path
    goals.write_readme(readme, saved)
    text = readme.read_text()
    assert text.startswith("before\n") and text.endswith(f"{goals.END}\nafter\n")
    assert "old table" not in text
    assert "| demo over zenoh | 7.5 x real time (5.7 s for 42.7 s of sim) | 10.0 x real time | 160.0 x real time | **no** |" in text
    assert "| IR to command | p50 0.9 / p99 1.8 ms | p50 1.0 / p99 2.0 ms | p50 0.4 / p99 1.1 ms | yes |" in text
    assert "| eval | error: ['boom'] | | | no |" in text


def test_a_readme_without_markers_is_refused_with_what_to_do(tmp_path: Path) -> None:
    goals = _speed_goals()
    saved = tmp_path / "speed_goals.json"
    saved.write_text(json.dumps(REPORT))
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n")
    goals.ROOT = tmp_path
    with pytest.raises(SystemExit, match="markers"):
        goals.write_readme(readme, saved)
    assert readme.read_text() == "no markers here\n"
