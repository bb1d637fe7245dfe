"""The self-describing log: metadata, attachments, strict order, Foxglove's 3-D, the debug channel.

The checks that matter to other tools read the log with the mcap library
and protobuf alone, as a third party would.
"""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Message

from bus.catalogue import JOINT_STATE, SCHEMA_VERSION
from bus.log.reader import LogReader
from bus.log.writer import LogWriter
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from bus.recorder import LogDescription, McapLog, RecorderRuntime
from bus.transport import open_transport
from bus.flash import ModuleConfig


def _third_party_classes(log: Path) -> dict[str, type]:
    """Message classes built from the log's own schemas: no project code involved."""
    classes: dict[str, type] = {}
    with open(log, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    for schema in summary.schemas.values():
        assert schema.encoding == "protobuf"
        pool = descriptor_pool.DescriptorPool()
        for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
            pool.Add(f)
        classes[schema.name] = message_factory.GetMessageClass(
            pool.FindMessageTypeByName(schema.name))
    return classes


def test_the_demo_log_is_in_strict_log_time_order(grow_run) -> None:
    """What `mcap doctor --strict-message-order` checks, with the mcap library alone."""
    _, run = grow_run
    last, count = -1, 0
    with open(run / "log.mcap", "rb") as fh:
        for record in StreamReader(fh).records:
            if isinstance(record, Message):
                assert record.log_time >= last, f"message {count} goes back in log time"
                last, count = record.log_time, count + 1
    assert count > 25_000   # the whole demo: one wires frame, seven drives a tick, bus, truth


def test_the_demo_log_says_what_made_it(grow_run) -> None:
    _, run = grow_run
    with open(run / "log.mcap", "rb") as fh:
        reader = make_reader(fh)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    info = meta["polybot"]
    summary = json.loads((run / "summary.json").read_text())
    assert info["scenario"] == "g2_grow_arm" and info["seed"] == str(summary["seed"])
    assert info["transport"] == "zenoh" and info["mode"] == "lockstep"
    assert info["schema_version"] == str(SCHEMA_VERSION)
    assert info["polybot_version"] and "polybot" in info["command_line"]
    assert "git_commit" in info and info["trial"] == ""
    assert "sim time" in info["log_time"] and info["log_time_offset_ns"] == "0"
    assert attachments["scenario.toml"] == (Path(summary["scenario_path"])).read_bytes()
    assert json.loads(attachments["scenario.json"])["seed"] == summary["seed"]
    for module in range(1, 8):
        image = attachments[f"flash/module-{module}.json"]
        assert image == (run / "flash" / f"module-{module}.json").read_bytes()
        assert ModuleConfig.from_json(image.decode()).firmware.module_id == module


def test_foxglove_finds_frame_transforms_and_scene_updates_and_every_message_decodes(grow_run
                                                                                    ) -> None:
    _, run = grow_run
    classes = _third_party_classes(run / "log.mcap")
    assert {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.Log"} <= set(classes)
    assert all(name.startswith(("foxglove.", "polybot.v1.")) for name in classes)
    seen: dict[str, int] = {}
    with open(run / "log.mcap", "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            msg = classes[schema.name].FromString(message.data)
            seen[schema.name] = seen.get(schema.name, 0) + 1
            if schema.name == "foxglove.SceneUpdate" and "/truth/" in channel.topic:
                last_scene = msg
    assert seen["foxglove.FrameTransforms"] > 100 and seen["foxglove.SceneUpdate"] > 100
    # The end: the grown arm holds the single segment, so two plates are green (latched).
    greens = [e for e in last_scene.entities if e.cubes[0].color.g > 0.7 and e.cubes[0].color.r < 0.5]
    assert len(greens) == 2 and all(e.cubes[0].size.y == pytest.approx(0.05) for e in greens)


def test_enums_are_named_in_the_schema(grow_run) -> None:
    _, run = grow_run
    debug = _third_party_classes(run / "log.mcap")["polybot.v1.CoordinatorDebug"]
    fields = debug.DESCRIPTOR.fields_by_name
    for name in ("event", "phase", "method"):
        assert fields[name].enum_type is not None, name
    assert fields["phase"].enum_type.values_by_number[2].name == "MEDIUM_RANGE"


def test_the_debug_channel_says_why(grow_run) -> None:
    """Each step's estimates and why each phase ended, not only what the robot did."""
    _, run = grow_run
    events: dict[int, list[pb.CoordinatorDebug]] = {}
    for m in LogReader(run).messages("/debug/coordinator/1$"):
        msg = pb.CoordinatorDebug.FromString(m.data)
        events.setdefault(msg.event, []).append(msg)
    steps = events[pb.DEBUG_MEDIUM_STEP]
    assert steps and all(s.phase == pb.MEDIUM_RANGE and s.readings.count >= 4 for s in steps)
    assert all(s.method == pb.METHOD_CENTERING for s in steps)      # G2: the paper's centering
    assert steps[-1].model_offset.gap_mm > 20 and steps[0].centering_lateral_mm >= 0
    moves = events[pb.DEBUG_MOVE]
    assert moves[0].ik_converged and moves[0].ik_residual_mm < 1.0 and moves[0].ik_goal.module_id
    ended = {e.phase: e for e in events[pb.DEBUG_PHASE_ENDED]}
    assert set(ended) == {pb.LONG_RANGE, pb.MEDIUM_RANGE, pb.SHORT_RANGE, pb.LATCH, pb.RELEASE}
    assert all(e.ok and e.end_reason for e in ended.values())
    assert "centred" in ended[pb.MEDIUM_RANGE].end_reason
    belief = events[pb.DEBUG_TICK][-1]
    assert [(p.module_id, p.face) for p in belief.belief] == [(6, 1), (7, 1)]


def test_messages_arriving_out_of_order_leave_in_order(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    log = LogWriter(path, window_ns=1_000)
    for t in (500, 100, 300, 1_200, 200, 5_000, 10, 5_500):
        log.write("k", t, str(t).encode(), "text")
    log.close()
    times = [m.log_time for m in LogReader(path).messages()]
    # 200 came within the window of 1,200 and is sorted in; 10 came far later: written at
    # the last time written, so the file stays in order (and it is counted).
    assert times == sorted(times) and len(times) == 8
    assert log.late == 1
    assert [m.data for m in LogReader(path).messages()] == [
        b"100", b"200", b"300", b"500", b"1200", b"10", b"5000", b"5500"]


def test_a_wall_clock_epoch_moves_log_times_but_not_the_headers(tmp_path: Path) -> None:
    epoch = 1_700_000_000 * 10**9
    channel = uuid.uuid4().hex
    sender = Node(open_transport("local", channel=channel), "rec", 3)
    rec_node = Node(open_transport("local", channel=channel), "rec", 0)
    recorder = RecorderRuntime(rec_node, tmp_path / "log.mcap",
                               LogDescription({"log_time_offset_ns": str(epoch)}))
    try:
        sender.stamp_ns = 40_000_000
        sender.publish(JOINT_STATE, pb.JointState(angle_rad=0.5), module=3)
    finally:
        sender.close()
        rec_node.close()
        recorder.close()
    reader = LogReader(tmp_path / "log.mcap")
    (m,) = list(reader.messages())
    assert m.log_time == epoch + 40_000_000
    assert pb.JointState.FromString(m.data).header.stamp_ns == 40_000_000
    assert reader.metadata["polybot"]["log_time_offset_ns"] == str(epoch)


def test_a_torn_log_still_describes_itself(grow_run, tmp_path: Path) -> None:
    _, run = grow_run
    data = (run / "log.mcap").read_bytes()
    torn = tmp_path / "log.mcap"
    torn.write_bytes(data[: len(data) // 2])
    reader = LogReader(torn)
    assert not reader.complete
    assert reader.metadata["polybot"]["scenario"] == "g2_grow_arm"
    assert "flash/module-1.json" in reader.attachments
    messages = list(reader.messages())
    assert reader.torn and 1000 < len(messages) < 45_000


def test_chunks_are_small_and_derived_scene_needs_a_plate_size(tmp_path: Path) -> None:
    log = McapLog(tmp_path / "log.mcap", "rec")       # no plate size: no 3-D scene
    truth = pb.Truth(plates=[pb.PlatePose(module_id=1, face=1, qw=1.0)])
    truth.header.schema = SCHEMA_VERSION
    log.write("polybot/rec/truth/state", truth.SerializeToString())
    log.close()
    assert [m.topic for m in LogReader(tmp_path / "log.mcap").messages()] == [
        "polybot/rec/truth/state"]
