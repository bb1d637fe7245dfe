"""`polybot eval --cluster ray`: the same seeds give the same trials as the local pool."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from deploy.cluster import batch_size
from tests.conftest import TEST_SCENARIOS, run_polybot

QUICK = str(TEST_SCENARIOS / "eval_quick.toml")
WALL = ("wall_time_s", "real_time_factor", "sim_wall_time_s")


def _comparable(summaries: list[dict]) -> list[dict]:
    """A summary without what the wall clock and the OS decide (times, pids)."""
    return [{**{k: v for k, v in s.items() if k not in WALL},
             "processes": [{**p, "pid": None} for p in s["processes"]]} for s in summaries]


def test_batches_are_a_few_per_worker() -> None:
    assert batch_size(1, 8) == 1
    assert batch_size(100, 2) == 13
    assert batch_size(8, 2) == 1


def _trials(folder: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((folder / "trials").glob("*/summary.json"))]


@pytest.mark.slow
def test_ray_trials_match_the_local_pool(tmp_path: Path) -> None:
    """`polybot eval --cluster ray` (a local Ray of 2 CPUs) gives the local pool's trials."""
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'polybot[cluster]')")
    local = run_polybot("eval", QUICK, "--trials", "3", "--jobs", "2", "--stream", "tuning",
                        "--out", str(tmp_path / "local"), timeout=300)
    assert local.returncode == 0, local.stderr
    on_ray = run_polybot("eval", QUICK, "--trials", "3", "--jobs", "2", "--stream", "tuning",
                         "--cluster", "ray", "--out", str(tmp_path / "ray"), timeout=300)
    assert on_ray.returncode == 0, on_ray.stderr
    a, b = _trials(tmp_path / "local"), _trials(tmp_path / "ray")
    assert [s["trial"] for s in b] == [0, 1, 2] and len({s["seed"] for s in b}) == 3
    assert _comparable(b) == _comparable(a)
    ev = json.loads((tmp_path / "ray" / "eval.json").read_text())
    assert ev["cluster"] == "ray"
    assert ev["overall"] == json.loads((tmp_path / "local" / "eval.json").read_text())["overall"]


def test_cluster_ray_without_ray_is_one_line_and_exit_2(tmp_path: Path) -> None:
    hide = tmp_path / "no_ray"
    (hide / "ray").mkdir(parents=True)
    (hide / "ray" / "__init__.py").write_text("raise ImportError('no ray here')\n")
    import os
    import subprocess

    from tests.conftest import ROOT

    env = dict(os.environ, PYTHONPATH=f"{hide}{os.pathsep}{ROOT}")
    done = subprocess.run([sys.executable, "-m", "deploy.cli", "eval", QUICK, "--trials", "1",
                           "--stream", "tuning",
                           "--cluster", "ray", "--out", str(tmp_path / "e")], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "pip install 'polybot[cluster]'" in done.stderr
    bad = run_polybot("eval", QUICK, "--trials", "1", "--stream", "tuning", "--address", "auto")
    assert bad.returncode == 2 and "--address is for --cluster ray" in bad.stderr
