"""bench/zenoh_burst.py: a burst published inside a receive callback, as real processes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "zenoh_burst.py"


def _burst(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(BENCH), *args], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.slow
def test_with_zenohs_own_pools_a_burst_far_beyond_the_queue_all_arrives() -> None:
    done = _burst("--count", "20000")
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)["result"]
    assert result["runtime"] is None
    assert result["received"] == 20000 and result["lost"] == 0 and result["end_received"]
    assert result["burst_s"] > 0


def test_a_count_below_one_is_one_line_and_exit_2() -> None:
    done = _burst("--count", "0")
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.strip().splitlines() == [
        "--count 0: need at least one sample; pass e.g. --count 20000"]
