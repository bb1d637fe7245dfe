"""What a killed run leaves: render, replay, rerun and diff work on it, as inspect does."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import psutil
import pytest

from bus.log.reader import LogReader
from deploy.debug.diff import diff_runs
from deploy.debug.replay import load
from deploy.debug.rerun import rerun
from tests.conftest import GROW, ROOT, polybot_cmd, run_polybot


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The demo over Zenoh whose recorder was SIGKILLed a few seconds in."""
    out = tmp_path_factory.mktemp("killed") / "run"
    proc = subprocess.Popen(polybot_cmd("run", GROW, "--transport", "zenoh", "--out", str(out),
                                        "--quiet"), cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        log = out / "log.mcap"
        while time.monotonic() < deadline and not (log.exists() and log.stat().st_size > 600_000):
            time.sleep(0.05)
        recorder = [p for p in psutil.Process(proc.pid).children(recursive=True)
                    if "bus.recorder" in p.cmdline()]
        assert len(recorder) == 1
        recorder[0].kill()
        assert proc.wait(timeout=60) == 1            # the launcher ends the run: a child died
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return out


def test_the_killed_run_left_a_torn_log(killed_run: Path) -> None:
    reader = LogReader(killed_run)
    assert not reader.complete
    assert reader.metadata["polybot"]["scenario"] == "g2_grow_arm"


def test_rerun_and_diff_read_it_up_to_the_tear(killed_run: Path, grow_run) -> None:
    result = rerun(killed_run, 1)
    assert result.torn and result.identical, result.divergence and result.divergence.describe()
    assert result.ticks > 50
    _, whole = grow_run
    d = diff_runs(whole, killed_run)
    assert d.identical and d.cutoff_ns is not None and d.cutoff_ns > 1_000_000_000


def test_replay_reads_it(killed_run: Path) -> None:
    robot, messages = load(killed_run)
    assert robot == "grow" and len(messages) > 1000
    done = run_polybot("replay", str(killed_run), "--max")
    assert done.returncode == 0 and f"replay: {len(messages)} messages" in done.stdout


def test_render_draws_it_even_without_a_summary(killed_run: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(killed_run, copy)
    (copy / "summary.json").unlink(missing_ok=True)     # as if the launcher died too
    done = run_polybot("render", str(copy), "--out", str(tmp_path / "render"),
                       "--size", "64x48", "--frames", "2")
    assert done.returncode == 0, done.stderr
    assert list((tmp_path / "render").glob("*.png")) and (tmp_path / "render" / "run.gif").exists()
