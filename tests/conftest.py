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
