"""`polybot view`: a Foxglove WebSocket server, checked by a client speaking the protocol."""

from __future__ import annotations

import json
import os
import re
import signal
import struct
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from websockets.sync.client import connect

from tests.conftest import ROOT, polybot_cmd

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01          # binary opcode: subscription id (u32), log time (u64), payload


@contextmanager
def polybot(*args: str, pattern: str) -> Iterator[tuple[subprocess.Popen[str], str]]:
    """A long-running polybot command and the first match of ``pattern`` in its output."""
    proc = subprocess.Popen(polybot_cmd(*args), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            m = re.search(pattern, line)
            if m:
                # Keep reading what it says: a full pipe would stop it mid-sentence.
                drain = threading.Thread(target=proc.stdout.read, daemon=True)
                drain.start()
                yield proc, m.group(1)
                return
            assert line or proc.poll() is None, f"{args[0]} ended before saying {pattern}"
        raise AssertionError(f"{args[0]} never said {pattern}")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def receive(url: str, topic: str, timeout: float = 30.0) -> tuple[dict, int, bytes]:
    """Connect, wait for ``topic`` to be advertised, subscribe, return its first message.

    foxglove-sdk (0.30.3) can refuse a subscription to a channel it advertised a moment
    before, with a status "Unknown channel ID: N" (2 of 62 live views probed): then
    the client subscribes again, as the Foxglove app does when the topic is shown again.
    """
    with connect(url, subprotocols=SUBPROTOCOLS, open_timeout=10, close_timeout=0.5) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        deadline = time.monotonic() + timeout
        channel = None
        while time.monotonic() < deadline:
            frame = ws.recv(timeout=deadline - time.monotonic())
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    channel = next((c for c in op["channels"] if c["topic"] == topic), channel)
                if channel is not None:
                    break
        assert channel is not None, f"{topic} was never advertised"
        subscribe = json.dumps({"op": "subscribe",
                                "subscriptions": [{"id": 7, "channelId": channel["id"]}]})
        unknown = f"Unknown channel ID: {channel['id']}"
        ws.send(subscribe)
        while time.monotonic() < deadline:
            frame = ws.recv(timeout=deadline - time.monotonic())
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                assert sub == 7
                return channel, log_time, frame[13:]
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "status" and op.get("message") == unknown:
                    time.sleep(0.05)
                    ws.send(subscribe)
    raise AssertionError(f"no message on {topic}")


def test_view_serves_a_log_to_a_foxglove_client(grow_local_run: Path) -> None:
    from tests.test_rerun import snapshot

    before = snapshot(grow_local_run)
    with polybot("view", str(grow_local_run), "--port", "0", "--rate", "20",
                 pattern=r"(ws://127\.0\.0\.1:\d+)") as (_, url):
        channel, log_time, payload = receive(url, "polybot/grow/viz/truth/scene")
    assert snapshot(grow_local_run) == before, "view wrote into the run folder"
    assert channel["schemaName"] == "foxglove.SceneUpdate" and channel["encoding"] == "protobuf"
    scene = SceneUpdate.FromString(payload)
    assert len(scene.entities) >= 14 and log_time >= 0


def test_view_live_shows_what_a_replay_puts_on_the_bus(grow_local_run: Path) -> None:
    with polybot("replay", str(grow_local_run), "--loop", "--rate", "5",
                 pattern=r"router at (tcp/127\.0\.0\.1:\d+)") as (_, endpoint):
        with polybot("view", "--live", "--connect", endpoint, "--port", "0",
                     pattern=r"(ws://127\.0\.0\.1:\d+)") as (_, url):
            channel, _, payload = receive(url, "polybot/grow/viz/truth/scene")
            assert SceneUpdate.FromString(payload).entities
            channel, _, payload = receive(url, "polybot/grow/bus/joint_state/3")
    assert channel["schemaName"] == "polybot.v1.JointState"


def test_view_needs_a_log_or_live(grow_local_run: Path, capsys) -> None:
    from tests.conftest import run_cli_here

    for args in ((), ("--live",), (str(grow_local_run), "--live", "--connect", "tcp/x:1")):
        code, _, err = run_cli_here(capsys, "view", *args)
        assert code == 2 and err.count("\n") == 1, err


def test_the_shipped_layout_is_current_and_names_the_logged_topics(grow_local_run: Path) -> None:
    from bus.log.reader import LogReader
    from deploy.debug.layout import DOC, layout_json

    assert DOC.read_text().strip() == layout_json(), "run python -m deploy.debug.layout"
    text = DOC.read_text()
    topics = {m.topic for m in LogReader(grow_local_run).messages()}
    named = set(re.findall(r'"(polybot/grow/[a-z_/0-9]+)', text))
    assert {"polybot/grow/viz/truth/scene", "polybot/grow/viz/log"} <= named
    assert named <= topics, named - topics
    assert '"panelType":"ThreeDee"' in text and '"panelType":"Plot"' in text


def test_a_busy_port_is_one_line_and_exit_2(grow_local_run: Path, capsys) -> None:
    import socket

    from tests.conftest import run_cli_here

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        code, _, err = run_cli_here(capsys, "view", str(grow_local_run), "--port", str(port))
    assert code == 2 and f"--port {port}: cannot serve" in err and err.count("\n") == 1, err
