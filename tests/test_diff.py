"""`polybot diff`: two runs' logs compared field by field, key by key."""

from __future__ import annotations

from pathlib import Path

from deploy.debug.diff import diff_runs
from tests.conftest import run_polybot
from tests.test_rerun import snapshot


def test_two_transports_of_one_seed_are_identical(grow_run, grow_local_run: Path) -> None:
    _, zenoh_run = grow_run
    before = snapshot(zenoh_run), snapshot(grow_local_run)
    done = run_polybot("diff", str(zenoh_run), str(grow_local_run))
    assert done.returncode == 0, done.stdout + done.stderr
    assert "metadata transport: A zenoh, B local" in done.stdout
    assert "identical:" in done.stdout
    assert (snapshot(zenoh_run), snapshot(grow_local_run)) == before


def test_two_seeds_diverge_and_the_first_divergence_is_named(loop_runs) -> None:
    a, b = loop_runs
    result = diff_runs(a, b)
    assert not result.identical
    first = result.divergences[0]
    assert first.stamp_ns == min(d.stamp_ns for d in result.divergences)
    assert first.diff.path and first.diff.recorded != first.diff.new
    assert ("seed", "11", "12") in result.metadata
    done = run_polybot("diff", str(a), str(b))
    assert done.returncode == 1
    assert f"first divergence: {first.describe()}" in done.stdout


def test_a_torn_log_is_compared_up_to_its_tear(grow_local_run: Path, tmp_path: Path) -> None:
    data = (grow_local_run / "log.mcap").read_bytes()
    (tmp_path / "log.mcap").write_bytes(data[: len(data) // 2])
    result = diff_runs(grow_local_run, tmp_path)
    assert result.identical and result.cutoff_ns is not None and result.compared > 10_000
