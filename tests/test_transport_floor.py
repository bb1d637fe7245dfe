"""bench/transport_floor.py: the lockstep's messages alone over Zenoh, as real processes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "transport_floor.py"

pytestmark = pytest.mark.slow


def _floor(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(BENCH), *args], capture_output=True, text=True,
                          timeout=120)


def test_every_tick_waits_for_every_drive_and_the_memory_is_what_costs_deliveries() -> None:
    cases = []
    for extra in ((), ("--no-memory",)):
        done = _floor("--sizes", "3", "--ticks", "40", "--warmup", "5", *extra)
        assert done.returncode == 0, done.stderr
        assert "3 modules (6 processes), 40 ticks" in done.stderr
        cases.append(json.loads(done.stdout)["cases"][0])
    with_memory, without = cases
    assert with_memory["failover_memory"] and not without["failover_memory"]
    for case in cases:
        assert case["ticks"] == 40 and case["processes"] == 6 and case["wall_s"] > 0
        # wall_s is rounded to the ms: the real-time factor is the timed ticks' sim over it
        assert case["sim_s"] == pytest.approx(0.8)
        assert case["sim_s"] / case["rtf"] == pytest.approx(case["wall_s"], abs=6e-4, rel=0.005)
        assert case["goal_rtf"] is None and case["floor_above_goal"] is None
    # frame to 3 modules + recorder, 3 drives to physics + recorder, 0.6 states a tick to
    # the recorder and (with the memory) to every module
    assert with_memory["deliveries_per_tick"] == pytest.approx(4 + 6 + 0.6 * 4)
    assert without["deliveries_per_tick"] == pytest.approx(4 + 6 + 0.6 * 1)


def test_the_physics_process_can_be_the_router() -> None:
    done = _floor("--sizes", "2", "--ticks", "20", "--warmup", "5", "--router", "physics")
    assert done.returncode == 0, done.stderr
    case = json.loads(done.stdout)["cases"][0]
    assert case["router_in"] == "physics" and case["processes"] == 4 and case["ticks"] == 20


def test_bad_sizes_are_one_line_and_exit_2() -> None:
    done = _floor("--sizes", "seven")
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.strip().splitlines() == [
        "--sizes 'seven': give module counts such as 7,24,100"]
