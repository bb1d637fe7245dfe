"""`polybot replay`: a log republished onto Zenoh, checked by a plain zenoh subscriber."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import zenoh
from mcap.reader import make_reader

from deploy.debug.replay import Controls, Recorded, play
from tests.conftest import run_polybot


def _plain_router(port: int) -> zenoh.Session:
    """A zenoh router on loopback, set up with zenoh's own API only."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("router"))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return zenoh.open(config)


def test_a_plain_subscriber_receives_byte_identical_payloads_in_order(grow_run) -> None:
    import socket

    from tests.test_rerun import snapshot

    _, run = grow_run
    before = snapshot(run)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    got: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes()))

    session = _plain_router(port)
    try:
        sub = session.declare_subscriber("polybot/**",
                                         zenoh.handlers.Callback(on_sample, indirect=False))
        done = run_polybot("replay", str(run), "--max", "--topics", "/(bus|hw/1)/",
                           "--connect", f"tcp/127.0.0.1:{port}")
        assert done.returncode == 0, done.stdout + done.stderr
        sub.undeclare()
    finally:
        session.close()
    with open(run / "log.mcap", "rb") as fh:
        expected = [(c.topic, m.data) for _, c, m in make_reader(fh).iter_messages(
            log_time_order=False) if "/bus/" in c.topic or "/hw/1/" in c.topic]
    replayed = [(k, p) for k, p in got if not k.endswith("/sim/clock")]
    assert len(expected) > 10_000
    assert replayed == expected
    clocks = [k for k, _ in got if k.endswith("/sim/clock")]
    assert clocks and clocks[0] == "polybot/grow/sim/clock"
    assert snapshot(run) == before, "replay wrote into the run folder"


def test_start_end_and_topics_cut_the_log(grow_local_run: Path) -> None:
    from deploy.debug.replay import load

    robot, msgs = load(grow_local_run, "/bus/joint_state/[12]$", 10.0, 12.0)
    assert robot == "grow"
    assert {m.key for m in msgs} == {"polybot/grow/bus/joint_state/1",
                                     "polybot/grow/bus/joint_state/2"}
    assert msgs[0].stamp_ns >= 10_000_000_000 and msgs[-1].stamp_ns <= 12_000_000_000
    assert len(msgs) == 2 * 21                    # 10 Hz each, both ends included
    _, everything = load(grow_local_run)
    assert not any("/viz/" in m.key for m in everything), "derived channels are not replayed"


def test_pace_is_the_recorded_one_times_the_rate() -> None:
    msgs = [Recorded(i * 100_000_000, "k", b"x") for i in range(11)]   # 1 s of sim time
    stats = play(msgs, lambda k, p: None, lambda s, r, p: None, rate=4.0)
    assert 0.24 <= stats.wall_s < 0.4 and stats.messages == 11
    clocks: list[int] = []
    stats = play(msgs, lambda k, p: None, lambda s, r, p: clocks.append(s), rate=0.0, loop=False)
    assert stats.wall_s < 0.05 and clocks == [m.stamp_ns for m in msgs]


def test_terminal_keys_pause_step_and_change_the_rate() -> None:
    c = Controls(1.0, enabled=False)
    c._press("\x1b[A")
    assert abs(c.rate - 1.1) < 1e-9
    c._press("-")
    assert abs(c.rate - 1.0) < 1e-9
    c._press(" ")
    assert c.paused
    c._press("\x1b[C")
    assert c.step

    class Stepper(Controls):
        """Paused from the start; each poll steps once, then resumes after three."""

        polls = 0

        def poll(self, timeout: float) -> None:
            self.polls += 1
            self.step = True
            if self.polls == 3:
                self.paused = False

    sent: list[bytes] = []
    stepper = Stepper(0.0, enabled=False)
    stepper.paused = True
    msgs = [Recorded(i, "k", bytes([i])) for i in range(5)]
    play(msgs, lambda k, p: sent.append(p), lambda s, r, p: None, 0.0, controls=stepper)
    assert sent == [bytes([i]) for i in range(5)] and stepper.polls == 3


def test_bad_pace_arguments_exit_2(grow_local_run: Path, capsys) -> None:
    from tests.conftest import run_cli_here

    for args in (("--rate", "0"), ("--start", "5", "--end", "1"), ("--topics", "(")):
        code, _, err = run_cli_here(capsys, "replay", str(grow_local_run), *args)
        assert code == 2 and err.count("\n") == 1, err


def test_keys_work_in_a_terminal(grow_local_run: Path) -> None:
    """stdin a terminal: the keys are read (space pauses, + speeds up); a pipe: they are not."""
    import os
    import pty
    import signal
    import subprocess
    import time

    from tests.conftest import ROOT, polybot_cmd

    master, slave = pty.openpty()
    proc = subprocess.Popen(polybot_cmd("replay", str(grow_local_run), "--topics",
                                        "joint_state/1$"),
                            cwd=ROOT, stdin=slave, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    os.close(slave)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert "space: pause" in first
        time.sleep(0.5)
        os.write(master, b"+")
        time.sleep(0.3)
        os.write(master, b" ")
        time.sleep(0.3)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=10)
    finally:
        os.close(master)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert "playing at 1.10x" in err and "paused" in err
    assert proc.returncode == 130


def test_ctrl_c_stops_a_replay_started_with_sigint_ignored(grow_local_run: Path) -> None:
    """A script's background job inherits SIGINT ignored: a looping replay still stops on it."""
    import os
    import signal
    import subprocess
    import sys

    from tests.conftest import ROOT, polybot_cmd

    ignoring = ("import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                "os.execv(sys.executable, [sys.executable] + sys.argv[1:])")
    proc = subprocess.Popen([sys.executable, "-c", ignoring, *polybot_cmd(
                                "replay", str(grow_local_run), "--loop", "--topics",
                                "joint_state/1$")[1:]],
                            cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert proc.stdout is not None
        assert "replay:" in proc.stdout.readline()
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert "interrupted" in err
    assert proc.returncode == 130
