"""Whole runs over real Zenoh on loopback: separate OS processes, supervised."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import psutil
import pytest
from google.protobuf import descriptor_pb2
from mcap.reader import make_reader

from bus.catalogue import JOINT_COMMAND, PHASE, SENSES
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from bus.transport import open_transport
from bus.zenoh_config import ZenohSettings
from tests.conftest import ROOT, SCENARIOS, TEST_SCENARIOS, polybot_cmd, run_polybot

pytestmark = pytest.mark.slow     # every test here starts a whole run over Zenoh

GROW = str(SCENARIOS / "g2_grow_arm.toml")
LONG = str(TEST_SCENARIOS / "long_hold.toml")


def _quiet_run(scenario: str, tmp_path: Path, timeout: float
               ) -> tuple[subprocess.CompletedProcess[str], dict]:
    """``polybot run SCENARIO --transport zenoh --quiet``, which must succeed; its summary."""
    out = tmp_path / "run"
    done = run_polybot("run", scenario, "--transport", "zenoh", "--out", str(out), "--quiet",
                       timeout=timeout)
    assert done.returncode == 0, done.stdout + done.stderr
    return done, json.loads((out / "summary.json").read_text())


def read_messages(log: Path, skip_sim: bool = True) -> list[tuple[int, str, bytes]]:
    """Every message as (sim stamp, channel, bytes), in a canonical order.

    The sim plane carries wall-clock progress, so it is left out when runs
    are compared.
    """
    rows = []
    with open(log, "rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages():
            if skip_sim and "/sim/" in channel.topic:
                continue
            rows.append((message.log_time, channel.topic, message.data))
    return sorted(rows)


def test_grow_arm_runs_as_separate_processes(grow_run) -> None:
    done, out = grow_run
    assert done.returncode == 0, done.stdout + done.stderr
    summary = json.loads((out / "summary.json").read_text())
    roles = [p["role"] for p in summary["processes"]]
    assert roles.count("physics") == 1 and roles.count("recorder") == 1
    assert sorted(p["module_id"] for p in summary["processes"] if p["role"] == "module") == list(range(1, 8))
    pids = [p["pid"] for p in summary["processes"]]
    assert len(set(pids)) == 9, "physics, seven modules and the recorder are nine processes"
    assert os.getpid() not in pids
    assert all(p["exit_status"] == 0 for p in summary["processes"])
    assert summary["router"].startswith("tcp/127.0.0.1:")


def test_grow_arm_reaches_every_target(grow_run) -> None:
    done, out = grow_run
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] is True
    assert summary["mission"]["state"] == "succeeded"
    assert len(summary["joints"]) == 7
    for joint in summary["joints"]:
        assert joint["error_deg"] <= 1.0, joint
    for key in ("scenario", "generation", "transport", "mode", "seed", "processes", "sim_time_s",
                "wall_time_s", "real_time_factor", "success", "phases", "coordinator", "topology"):
        assert key in summary
    assert (summary["scenario"], summary["generation"], summary["transport"], summary["mode"],
            summary["seed"]) == ("g2_grow_arm", "G2", "zenoh", "lockstep", 7)
    assert summary["sim_time_s"] > 0 and summary["wall_time_s"] > 0
    assert summary["real_time_factor"] == pytest.approx(summary["sim_time_s"] / summary["wall_time_s"])
    assert "run folder:" in done.stdout and "SUCCESS" in done.stdout


def test_grow_arm_docks_latches_and_lifts_the_segment_off_its_frame(grow_run) -> None:
    """Paper Fig. 7: the six-segment arm docks with the one-segment arm, which then lets go."""
    _, out = grow_run
    summary = json.loads((out / "summary.json").read_text())
    assert [p["name"] for p in summary["phases"]] == ["long_range", "medium_range",
                                                       "short_range", "latch", "release"]
    assert all(p["ok"] for p in summary["phases"]), summary["phases"]
    medium = summary["phases"][1]["end_error"]
    assert medium["lateral_mm"] <= 3 and max(medium["pitch_deg"], medium["yaw_deg"]) <= 8
    topology = summary["topology"]
    assert {"face": [6, 1], "peer": [7, 1], "orientation": 0} in topology["connections"]
    assert topology["matches_truth"] is True
    # success also checks the ground truth: latched to 6, and plate [7, 0] off its frame


def test_grow_arm_log_carries_protobuf_schemas(grow_run) -> None:
    _, out = grow_run
    with open(out / "log.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name: s for s in summary.schemas.values()}
        topics = {c.topic for c in summary.channels.values()}
        for s in schemas.values():
            assert s.encoding == "protobuf"
            fds = descriptor_pb2.FileDescriptorSet.FromString(s.data)
            assert any(s.name.split(".")[-1] in [m.name for m in f.message_type] for f in fds.file)
        assert {"polybot.v1.JointState", "polybot.v1.SenseFrame", "polybot.v1.Drive",
                "polybot.v1.Truth"} <= set(schemas)
        assert {"polybot/grow/hw/senses", "polybot/grow/hw/3/drive",
                "polybot/grow/bus/joint_state/3", "polybot/grow/bus/joint_cmd/1/3",
                "polybot/grow/truth/state", "polybot/grow/bus/mission/1"} <= topics
        assert all(c.message_encoding == "protobuf" for c in summary.channels.values())


def test_inspect_lists_channels(grow_run) -> None:
    _, out = grow_run
    done = run_polybot("inspect", str(out))
    assert done.returncode == 0, done.stderr
    assert "polybot/grow/hw/senses" in done.stdout and "polybot.v1.SenseFrame" in done.stdout
    total = int(re.search(r"(\d+) messages on", done.stdout).group(1))
    assert total == len(read_messages(out / "log.mcap", skip_sim=False))


def test_lockstep_is_reproducible(grow_run, grow_local_run: Path, tmp_path: Path) -> None:
    """Same scenario and seed: the same messages at the same sim times, on either transport."""
    _, first = grow_run
    again = tmp_path / "again"
    done = run_polybot("run", GROW, "--transport", "zenoh", "--out", str(again), "--quiet")
    assert done.returncode == 0, done.stderr
    local = grow_local_run
    a = read_messages(first / "log.mcap")
    b = read_messages(again / "log.mcap")
    c = read_messages(local / "log.mcap")
    assert len(a) > 1000
    assert a == b
    assert a == c


def _start_long_run(out: Path) -> tuple[subprocess.Popen[str], str, list[psutil.Process]]:
    proc = subprocess.Popen(polybot_cmd("run", LONG, "--transport", "zenoh", "--out", str(out)),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    endpoint = ""
    deadline = time.monotonic() + 60
    assert proc.stderr is not None
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        m = re.search(r"router at (tcp/127\.0\.0\.1:\d+)", line)
        if m:
            endpoint = m.group(1)
            break
    assert endpoint, "the launcher never said where its router is"
    # Wait until the physics server is stepping (the run folder's log grows).
    while time.monotonic() < deadline and not _running(out):
        time.sleep(0.1)
    children = psutil.Process(proc.pid).children(recursive=True)
    assert len(children) == 9
    return proc, endpoint, children


def _running(out: Path) -> bool:
    return (out / "log.mcap").exists() and (out / "log.mcap").stat().st_size > 64 * 1024


def _wait_gone(procs: list[psutil.Process], timeout: float) -> list[psutil.Process]:
    deadline = time.monotonic() + timeout
    alive = procs
    while time.monotonic() < deadline:
        alive = [p for p in procs if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        if not alive:
            return []
        time.sleep(0.05)
    return alive


def test_ctrl_c_stops_everything_within_5_s(tmp_path: Path) -> None:
    proc, _, children = _start_long_run(tmp_path / "run")
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=5)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert time.monotonic() - t0 < 5.0
    assert not _wait_gone(children, 0.5), "children outlived the launcher"
    assert proc.returncode == 1
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["success"] is False and "interrupted" in summary["failure"]
    with open(tmp_path / "run" / "log.mcap", "rb") as fh:
        assert make_reader(fh).get_summary() is not None, "the recorder closed its log"


def test_dead_child_is_reported_and_the_run_ends_cleanly(tmp_path: Path) -> None:
    proc, _, children = _start_long_run(tmp_path / "run")
    victim = next(p for p in children if "modules.process" in " ".join(p.cmdline())
                  and "module-4.json" in " ".join(p.cmdline()))
    victim.kill()
    try:
        out, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert not _wait_gone(children, 1.0)
    assert proc.returncode == 1
    assert re.search(rf"module 4 \(pid {victim.pid}\) exited with status -9", err), err
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert "module 4" in summary["failure"]


def test_garbage_on_the_bus_is_counted_logged_once_and_dropped(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc, endpoint, children = _start_long_run(out)
    try:
        transport = open_transport("zenoh", settings=ZenohSettings(mode="client", connect=(endpoint,)))
        # Without access control (one host, loopback) anyone may claim the coordinator's keys.
        vandal = Node(transport, "longhold", 1, name="vandal")
        try:
            for _ in range(20):
                transport.publish(JOINT_COMMAND.key("longhold", src=1, module=3), b"\xff\x00garbage")
                transport.publish(SENSES.key("longhold"), b"\x12\x34")
            bad_schema = pb.JointCommand(target_module=3, epoch=1, angle_rad=0.1)
            bad_schema.header.schema = 42
            transport.publish(JOINT_COMMAND.key("longhold", src=1, module=3), bad_schema.SerializeToString())
            nan = pb.JointCommand(target_module=3, epoch=1, angle_rad=float("nan"))
            vandal.publish(JOINT_COMMAND, nan, module=3)
            far = pb.JointCommand(target_module=3, epoch=1, angle_rad=3.0)
            vandal.publish(JOINT_COMMAND, far, module=3)
            time.sleep(1.0)
        finally:
            vandal.close()
        time.sleep(0.5)
        assert all(p.is_running() for p in children), "a process died of garbage"
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=10)
    log = (out / "logs" / "module-3.log").read_text()
    assert log.count("dropped joint_cmd message") >= 3, log     # garbage, schema, NaN: one line each
    assert log.count("undecodable bytes") == 2, log              # once for joint_cmd, once for senses
    assert "schema version 42" in log and "nan" in log.lower()
    assert "out-of-range angle" in log
    assert not _wait_gone(children, 1.0)


def test_sigkill_of_the_coordinator_elects_another_and_the_task_goes_on(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen(
        polybot_cmd("run", str(TEST_SCENARIOS / "lose_coordinator.toml"), "--transport", "zenoh",
                    "--out", str(out)), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not _running(out):
            time.sleep(0.1)
        children = psutil.Process(proc.pid).children(recursive=True)
        coordinator = next(p for p in children if "module-1.json" in " ".join(p.cmdline()))
        coordinator.kill()
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert not _wait_gone(children, 1.0)
    assert proc.returncode == 0, stdout + stderr
    assert re.search(rf"module 1 \(pid {coordinator.pid}\) exited with status -9; the robot goes on",
                     stderr), stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] is True
    assert summary["coordinator"]["elections"] == 2
    assert summary["coordinator"]["terms"] == [{"epoch": 1, "leader": 1},
                                               {"epoch": 2, "leader": 2}]
    assert summary["mission"]["epoch"] == 2
    dead = next(p for p in summary["processes"] if p["module_id"] == 1)
    assert dead["exit_status"] == -9
    # Each module's log keeps when it saw the loss: every module reruns identically, the
    # killed one up to its last whole tick, module 2 through its election and new term.
    from deploy.debug.rerun import rerun

    for module in (1, 2, 3):
        result = rerun(out, module)
        assert result.identical, result.divergence and result.divergence.describe()


def test_sigkill_of_the_coordinator_in_medium_range_and_the_docking_completes(
        tmp_path: Path) -> None:
    """Issue 4: the new coordinator resumes medium range from the bus and the sensors."""
    out = tmp_path / "run"
    scenario = str(TEST_SCENARIOS / "lose_coordinator_docking.toml")
    proc = subprocess.Popen(polybot_cmd("run", scenario, "--transport", "zenoh", "--out", str(out)),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    node = None
    try:
        endpoint = ""
        deadline = time.monotonic() + 60
        assert proc.stderr is not None
        while time.monotonic() < deadline and not endpoint:
            m = re.search(r"router at (tcp/127\.0\.0\.1:\d+)", proc.stderr.readline())
            endpoint = m.group(1) if m else ""
        assert endpoint, "the launcher never said where its router is"
        medium = threading.Event()
        node = Node(open_transport("zenoh", settings=ZenohSettings(mode="client",
                                                                   connect=(endpoint,))),
                    "grow_takeover", 99, name="watcher")
        node.subscribe(PHASE, lambda m, k: medium.set() if (
            m.phase == pb.MEDIUM_RANGE and m.event == pb.PHASE_STARTED) else None)
        assert medium.wait(60), "medium range never started"
        children = psutil.Process(proc.pid).children(recursive=True)
        coordinator = next(p for p in children if "module-1.json" in " ".join(p.cmdline()))
        coordinator.kill()
        node.close()
        node = None
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if node is not None:
            node.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert not _wait_gone(children, 1.0)
    assert proc.returncode == 0, stdout + stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] is True, summary["failure"]
    assert summary["coordinator"]["elections"] == 2
    assert summary["mission"]["epoch"] == 2
    phases = {p["name"]: p for p in summary["phases"]}
    assert list(phases) == ["long_range", "medium_range", "short_range", "latch"]
    assert phases["long_range"]["epochs"] == [1]
    assert phases["medium_range"]["epochs"] == [1, 2], "medium range went on under the new term"
    assert all(p["ok"] for p in phases.values())
    err = phases["medium_range"]["end_error"]
    assert err["lateral_mm"] <= 3 and max(err["pitch_deg"], err["yaw_deg"]) <= 8


@pytest.mark.parametrize("name,modules,band", [
    ("g2_long_range_24", 25, (20, 50)),   # paper III-D: 24 modules reach the acquisition region
    ("g3_dock_7_1", 8, (10, 50)),         # paper IV-D: "approximately 30mm apart"
])
def test_long_range_ends_inside_the_acquisition_region(tmp_path: Path, name: str, modules: int,
                                                       band: tuple[int, int]) -> None:
    done, summary = _quiet_run(str(SCENARIOS / f"{name}.toml"), tmp_path, timeout=180)
    assert len([p for p in summary["processes"] if p["role"] == "module"]) == modules
    phase = summary["phases"][0]
    assert phase["name"] == "long_range" and phase["ok"] is True
    assert phase["start_s"] < phase["end_s"] <= summary["sim_time_s"]
    err = phase["end_error"]
    assert err["lateral_mm"] <= 30 and err["roll_deg"] <= 20
    assert err["pitch_deg"] <= 40 and err["yaw_deg"] <= 40
    assert band[0] <= err["gap_mm"] <= band[1]
    assert "long_range" in done.stdout and "ok   long_range" in done.stdout, done.stdout
    check = next(c for c in summary["checks"] if c["name"] == "long_range")
    assert check["ok"] and check["bound"]["gap_mm"] == list(band)


def test_g3_docks_through_medium_and_short_range_and_latches(tmp_path: Path) -> None:
    """Paper IV-D: seven modules dock with an eighth, planar, through to latching."""
    done, summary = _quiet_run(str(SCENARIOS / "g3_dock_7_1.toml"), tmp_path, timeout=240)
    names = [p["name"] for p in summary["phases"]]
    assert names == ["long_range", "medium_range", "short_range", "latch"]
    assert all(p["ok"] for p in summary["phases"])
    medium = summary["phases"][1]
    assert medium["method"] == "centering"
    err = medium["end_error"]
    assert err["lateral_mm"] <= 3 and max(err["roll_deg"], err["pitch_deg"], err["yaw_deg"]) <= 8
    assert err["translation_mm"] <= 1.5, "issue 4: G3 centering ends within 1.5 mm of docked"
    assert summary["phases"][3]["end_error"]["translation_mm"] < 0.5, "welded at the seated pose"
    assert summary["topology"]["matches_truth"] is True


def test_the_3d_dock_docks_at_the_seated_pose_or_says_why(tmp_path: Path) -> None:
    """Issue 10: g3_dock_3d (onto a misplaced frame, a closed chain once docked) either docks
    at the seated pose within the connector's play, or fails naming the phase and the
    figures the strict judge measured."""
    out = tmp_path / "run"
    done = run_polybot("run", str(SCENARIOS / "g3_dock_3d.toml"), "--transport", "zenoh",
                       "--out", str(out), "--quiet", timeout=240)
    assert done.returncode in (0, 1), done.stdout + done.stderr
    summary = json.loads((out / "summary.json").read_text())
    checks = {c["name"]: c for c in summary["checks"]}
    assert summary["success"] is all(c["ok"] for c in checks.values())
    assert (done.returncode == 0) is summary["success"]
    if summary["success"]:
        assert checks["docked"]["figures"]["pins"] == "seated"
        assert checks["docked"]["figures"]["lateral_mm"] <= checks["docked"]["bound"]["lateral_mm"]
    else:
        phase = next(p for p in summary["phases"] if p["ok"] is not True)["name"]
        assert phase.replace("_", " ") in summary["failure"]
        assert "docked" in checks and not checks["docked"]["ok"]
        assert re.search(r"\d+\.\d+ mm", checks["docked"]["detail"]), checks["docked"]["detail"]
        assert "FAIL docked" in done.stdout


def test_a_snake_closes_into_a_loop_inside_the_papers_bounds(tmp_path: Path) -> None:
    """Issue 4: a snake that closes into a loop."""
    done, summary = _quiet_run(str(SCENARIOS / "loop_close.toml"), tmp_path, timeout=240)
    assert summary["success"] is True, summary["failure"]
    phases = {p["name"]: p for p in summary["phases"]}
    assert list(phases) == ["long_range", "medium_range", "short_range", "latch"]
    assert all(p["ok"] for p in phases.values())
    long, medium = phases["long_range"]["end_error"], phases["medium_range"]["end_error"]
    assert long["lateral_mm"] <= 30 and long["roll_deg"] <= 20
    assert max(long["pitch_deg"], long["yaw_deg"]) <= 40
    assert medium["lateral_mm"] <= 3
    assert max(medium["roll_deg"], medium["pitch_deg"], medium["yaw_deg"]) <= 8
    assert summary["topology"]["matches_truth"] is True
    # Head to tail: the ring closes on plate A of the first segment.
    assert {"face": [1, 0], "peer": [6, 1], "orientation": 0} in summary["topology"]["connections"]
    assert next(c for c in summary["checks"] if c["name"] == "docked")["ok"]


def test_spiral_search_finds_a_face_long_range_missed(tmp_path: Path) -> None:
    """Paper III-A: when the IR sees nothing after long range, spiral until it does."""
    done, summary = _quiet_run(str(TEST_SCENARIOS / "spiral_search.toml"), tmp_path, timeout=180)
    long, medium = summary["phases"]
    assert long["method"] == "spiral_search" and long["ok"] is True
    assert long["end_error"]["lateral_mm"] <= 30, "the spiral ends inside the acquisition region"
    assert medium["ok"] is True and medium["end_error"]["lateral_mm"] <= 3


def test_a_run_plots_its_faces_and_renders_its_key_moments(grow_run, tmp_path: Path) -> None:
    """Issue 5: `polybot run` writes distance.png; `polybot render` snapshots and a GIF."""
    import numpy as np
    from PIL import Image

    _, out = grow_run
    assert (out / "distance.png").stat().st_size > 10_000
    done = run_polybot("render", str(out), "--out", str(tmp_path / "render"), "--size",
                       "320x240", "--frames", "12")
    assert done.returncode == 0, done.stdout + done.stderr
    names = [Path(line).name for line in done.stdout.split()]
    assert names[0] == "00-start.png" and "run.gif" in names
    assert any("docked" in n for n in names) and any("released" in n for n in names)
    start = np.asarray(Image.open(tmp_path / "render" / "00-start.png"), dtype=float)
    docked = np.asarray(Image.open(next((tmp_path / "render").glob("*-docked.png"))), dtype=float)
    assert start.shape == (240, 320, 3) and start.std() > 5, "not a blank image"
    assert np.abs(start - docked).mean() > 1.0, "the robot moved between start and docked"
    with Image.open(tmp_path / "render" / "run.gif") as gif:
        assert 2 <= gif.n_frames <= 12   # identical frames (the robot at rest) merge
    bad = run_polybot("render", str(tmp_path))
    assert bad.returncode == 2 and "no summary.json" in bad.stderr
