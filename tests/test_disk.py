"""A run folder on a full disk: a small tmpfs the test mounts (root only), then unmounts.

Full from the start, or filling up during the run: either way one clear line, a
non-zero exit, no traceback, and never a summary that claims success.
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import GROW, run_polybot
from tests.faults import figure

pytestmark = pytest.mark.slow


@pytest.fixture
def small_disk(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Path]:
    """A tmpfs of ``request.param`` bytes, mounted on a folder of the test's own."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={request.param}", "tmpfs",
                           str(mount)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"this machine does not allow a tmpfs mount: {done.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=True)


def _fill(mount: Path) -> None:
    with open(mount / "filler", "wb", buffering=0) as fh:
        try:
            while True:
                fh.write(b"\0" * 4096)
        except OSError:
            pass


def _one_clear_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = [line for line in stderr.splitlines() if line.startswith("polybot: run failed")]
    assert len(lines) == 1, stderr
    assert "No space left on device" in lines[0] and "free some space" in lines[0], lines[0]
    return lines[0]


def _outcome(line: str, mount: Path) -> str:
    said = line.removeprefix("polybot: run failed: ").split("; free some space")[0]
    return f"exit 1, one line (`{said.replace(str(mount), 'DISK')}`), no summary.json"


def _no_success_claimed(out: Path) -> None:
    summary = out / "summary.json"
    if summary.exists():
        assert json.loads(summary.read_text())["success"] is False
    assert not (out / "summary.json.tmp").exists()


@pytest.mark.parametrize("small_disk", [64 * 1024], indirect=True)
def test_a_run_on_a_full_disk_fails_in_one_line(small_disk: Path) -> None:
    _fill(small_disk)
    out = small_disk / "run"
    done = run_polybot("run", GROW, "--transport", "zenoh", "--out", str(out), timeout=60)
    assert done.returncode == 1
    line = _one_clear_line(done.stderr)
    _no_success_claimed(out)
    figure("disk_full_at_start", fault="a run folder on a full disk",
           detected="the first write (before any process starts)",
           outcome=_outcome(line, small_disk),
           command="pytest tests/test_disk.py -k full_disk_fails")


@pytest.mark.parametrize("small_disk", [512 * 1024], indirect=True)
def test_a_disk_that_fills_during_the_run_ends_it_without_a_summary_of_success(
        small_disk: Path) -> None:
    """The log outgrows the disk: the recorder says so and exits, the run ends naming it,
    and the summary (which no longer fits) is not left behind, nor half of it."""
    out = small_disk / "run"
    done = run_polybot("run", GROW, "--transport", "zenoh", "--out", str(out), timeout=90)
    assert done.returncode == 1
    line = _one_clear_line(done.stderr)
    assert "recorder" in line and "exited with status 1" in line, line
    assert "the log is torn" in done.stderr
    _no_success_claimed(out)
    figure("disk_fills_during_run", fault="the disk fills during the run",
           detected="the recorder's first chunk that does not fit",
           outcome=_outcome(line, small_disk),
           command="pytest tests/test_disk.py -k fills_during")
