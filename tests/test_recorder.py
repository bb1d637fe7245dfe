"""The MCAP recorder and `polybot inspect`, including logs of killed runs."""

from __future__ import annotations

import uuid
from pathlib import Path

import pytest
from mcap.reader import make_reader

from bus.catalogue import SCHEMA_VERSION, JOINT_STATE, SENSES
from bus.errors import LogError
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from bus.recorder import McapLog, RecorderRuntime, inspect_log
from bus.transport import open_transport
from tests.conftest import run_polybot


def record(path: Path, n: int) -> None:
    channel = uuid.uuid4().hex
    sender = Node(open_transport("local", channel=channel), "rec", 3)
    rec_node = Node(open_transport("local", channel=channel), "rec", 0)
    recorder = RecorderRuntime(rec_node, path)
    try:
        for i in range(n):
            sender.stamp_ns = i * 20_000_000
            sender.publish(JOINT_STATE, pb.JointState(angle_rad=i * 1e-3), module=3)
            frame = pb.SenseFrame(tick=i, period_ns=20_000_000)
            frame.senses.add(module=3, encoder_counts=i)
            sender.publish(SENSES, frame)
        sender.transport.publish("polybot/rec/bus/joint_state/3", b"\xffnot protobuf")
    finally:
        sender.close()
        rec_node.close()
        recorder.close()


def test_every_message_is_logged_at_its_sim_stamp(tmp_path: Path) -> None:
    log = tmp_path / "log.mcap"
    record(log, 500)
    with open(log, "rb") as fh:
        rows = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(fh).iter_messages()]
    joint = [r for r in rows if r[0].endswith("joint_state/3")]
    assert len(joint) == 500 and len(rows) == 1001
    evidence = [r for r in rows if r[0].endswith("joint_state/3/malformed")]
    assert [r[2] for r in evidence] == [b"\xffnot protobuf"], \
        "malformed messages are kept as evidence, beside the key's own channel"
    assert evidence[0][1] == 499 * 20_000_000, "at the newest stamp so far"
    good = joint
    assert good[10][1] == 10 * 20_000_000
    assert pb.JointState.FromString(good[10][2]).angle_rad == pytest.approx(0.010)
    info = inspect_log(log)
    assert info.complete and info.message_count == 1001
    assert info.start_ns == 0 and info.end_ns == 499 * 20_000_000


def test_a_torn_log_is_recovered_up_to_the_tear(tmp_path: Path) -> None:
    log = tmp_path / "log.mcap"
    record(log, 20000)
    data = log.read_bytes()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[: len(data) // 2])   # what a SIGKILL mid-run leaves behind
    info = inspect_log(torn)
    assert not info.complete
    assert 0 < info.message_count < 40001
    assert info.end_ns > 0
    done = run_polybot("inspect", str(torn))
    assert done.returncode == 0 and "torn log" in done.stdout


def test_chunks_are_small_so_a_killed_run_loses_little(tmp_path: Path) -> None:
    log_path = tmp_path / "log.mcap"
    log = McapLog(log_path, "rec")
    try:
        frame = pb.SenseFrame(tick=1, period_ns=20_000_000)
        frame.header.schema = SCHEMA_VERSION
        payload = frame.SerializeToString()
        for _ in range(20000):
            log.write("polybot/rec/hw/senses", payload)
        assert log_path.stat().st_size > 0, "chunks reach the disk while the run goes on"
    finally:
        log.close()


@pytest.mark.parametrize("content,match", [(None, "no such log file"),
                                           (b"hello world, not mcap", "not an MCAP file")])
def test_inspect_refuses_what_is_not_a_log(tmp_path: Path, content: bytes | None, match: str) -> None:
    path = tmp_path / "x.mcap"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(LogError, match=match):
        inspect_log(path)
    done = run_polybot("inspect", str(path))
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr
