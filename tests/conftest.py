"""Shared fixtures: every test must leave no process behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import psutil
import pytest

from bus.node import Node
from bus.transport import open_transport

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
TEST_SCENARIOS = Path(__file__).resolve().parent / "scenarios"
PERFECT = {"encoder_bias_deg": 0, "backlash_deg": 0, "slop_deg": 0, "slop_mm": 0}
"""A scenario's ``errors`` with the joints perfect (the parts' own variation stays)."""

os.environ.setdefault("MUJOCO_GL", "egl")
# No test may touch the held-out evaluation trials (physics/trial.py); children inherit this.
os.environ["POLYBOT_HELD_OUT"] = "forbid"


@pytest.fixture(autouse=True)
def no_leaked_processes() -> Iterator[None]:
    """Fail a test that leaves a child process alive (and end the leaked ones)."""
    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}
    yield
    deadline = time.monotonic() + 5.0
    leaked: list[psutil.Process] = []
    while time.monotonic() < deadline:
        leaked = [p for p in me.children(recursive=True)
                  if p.pid not in before and p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        if not leaked:
            break
        time.sleep(0.1)
    described = []
    for p in leaked:
        try:
            described.append((p.pid, p.cmdline()))
            p.kill()
        except psutil.NoSuchProcess:    # a zombie or gone meanwhile: it ended after all
            pass
    assert not described, f"leaked processes: {described}"


def polybot_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "deploy.cli", *args]


def run_polybot(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """Run the CLI to completion in its own process group; kill the group on timeout."""
    proc = subprocess.Popen(polybot_cmd(*args), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def run_cli_here(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """The CLI in this process (no interpreter to start): exit status, stdout, stderr."""
    from deploy.cli import main

    capsys.readouterr()
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


@contextmanager
def local_nodes(n: int, robot: str = "t") -> Iterator[list[Node]]:
    """``n`` nodes on one private local channel, closed afterwards."""
    channel = uuid.uuid4().hex
    nodes = [Node(open_transport("local", channel=channel), robot, i) for i in range(n)]
    try:
        yield nodes
    finally:
        for node in nodes:
            node.close()


# ------------------------------------------------------------ shared runs
# Whole runs cost seconds each: the tests that only read a run share these.
GROW = str(SCENARIOS / "g2_grow_arm.toml")
LOOP = str(SCENARIOS / "loop_close.toml")
SHARED_RUNS = frozenset({"grow_run", "grow_local_run", "loop_runs", "quick_eval"})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """A test that reads one of the shared whole runs is slow: ``-m "not slow"`` skips the
    runs themselves, not only the tests that start their own.

    Each test also gets an ``xdist_group`` for ``pytest -n 2 --dist loadgroup`` (``make
    test``): its file, so that a module's fixtures are built once; or, for every file that
    reads a shared run, one group, so that each shared run is built once, not once a worker.
    """
    reading = [item for item in items if SHARED_RUNS & set(getattr(item, "fixturenames", ()))]
    for item in reading:
        item.add_marker(pytest.mark.slow)
    sharing = {item.path for item in reading}
    for item in items:
        group = "shared-runs" if item.path in sharing else item.path.stem
        item.add_marker(pytest.mark.xdist_group(group))


@pytest.fixture(scope="session")
def grow_run(tmp_path_factory: pytest.TempPathFactory
             ) -> tuple[subprocess.CompletedProcess[str], Path]:
    """The demo over Zenoh (one OS process per part): the CLI's result and the run folder."""
    out = tmp_path_factory.mktemp("grow") / "run"
    done = run_polybot("run", GROW, "--transport", "zenoh", "--out", str(out))
    return done, out


@pytest.fixture(scope="session")
def grow_local_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The demo, same seed, over the local transport in one process."""
    out = tmp_path_factory.mktemp("grow-local") / "run"
    done = run_polybot("run", GROW, "--transport", "local", "--out", str(out), "--quiet")
    assert done.returncode == 0, done.stdout + done.stderr
    return out


@pytest.fixture(scope="session")
def loop_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A G3 run (the snake closing into a loop) over local, with its seed and with seed + 1."""
    base = tmp_path_factory.mktemp("loop")
    runs = []
    for name, seed in (("seed-a", "11"), ("seed-b", "12")):
        done = run_polybot("run", LOOP, "--transport", "local", "--seed", seed,
                           "--out", str(base / name), "--quiet")
        assert done.returncode in (0, 1), done.stdout + done.stderr
        runs.append(base / name)
    return runs[0], runs[1]
