"""Whole runs with the robot bus on CAN: python-can-remote across processes, virtual in one."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import can
import pytest

from bus.can.identifier import FrameId
from tests.conftest import SCENARIOS, TEST_SCENARIOS, run_polybot
from tests.test_run_zenoh import read_messages

GROW = str(SCENARIOS / "g2_grow_arm.toml")
PHASES = ["long_range", "medium_range", "short_range", "latch", "release"]


def _run(*args: str, out: Path, timeout: float = 240) -> tuple[subprocess.CompletedProcess[str],
                                                                 dict]:
    done = run_polybot("run", *args, "--out", str(out), "--quiet", timeout=timeout)
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() \
        else {}
    return done, summary


@pytest.fixture(scope="module")
def can_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str],
                                                                Path, dict]:
    out = tmp_path_factory.mktemp("can") / "run"
    done, summary = _run(GROW, "--transport", "can", out=out)
    return done, out, summary


@pytest.fixture(scope="module")
def local_can_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("localcan") / "run"
    done, summary = _run(GROW, "--transport", "local", "--can-interface", "virtual", out=out)
    assert done.returncode == 0, done.stdout + done.stderr
    return out, summary


@pytest.mark.slow
def test_the_demo_docks_over_can_with_one_process_per_module(can_run) -> None:
    done, out, summary = can_run
    assert done.returncode == 0, done.stdout + done.stderr
    assert summary["success"] is True and summary["transport"] == "can"
    assert [p["name"] for p in summary["phases"]] == PHASES, "the same phases as over zenoh"
    roles = [p["role"] for p in summary["processes"]]
    assert roles.count("module") == 7 and roles.count("can-server") == 1
    assert len({p["pid"] for p in summary["processes"]}) == len(roles)
    c = summary["can"]
    assert c["interface"] == "remote" and c["channel"].startswith("ws://127.0.0.1:")
    assert c["bitrate"] == 1_000_000 and c["mode"] == "lockstep"
    assert c["frames_per_s"] > 100 and 0 < c["load"]["mean"] < c["load"]["peak_100ms"] < 0.5
    assert c["load_worst_case_stuffing"]["mean"] >= c["load"]["mean"]
    assert {"joint_state", "ir", "joint_cmd", "slot_sync"} <= set(c["topics"])
    assert c["error_frames"] == 0 and c["bus_off"] == [] and c["dropped"] == {}
    assert c["frames_missing"] == 0
    names = {p["participant"] for p in c["participants"]}
    assert {"supervisor", "recorder", *(f"module {i}" for i in range(1, 8))} <= names
    assert "bus load" in done.stdout


@pytest.mark.slow
def test_lockstep_over_can_is_reproducible(can_run, local_can_run) -> None:
    """Seven processes on python-can-remote and one process on python-can's virtual bus:
    the same robot-bus content (frames included) at the same sim stamps."""
    _, out, _ = can_run
    local, _ = local_can_run
    a, b = read_messages(out / "log.mcap"), read_messages(local / "log.mcap")
    assert len(a) > 1000
    assert any("/can/frames" in ch for _, ch, _ in a) and any("/bus/ir/" in ch for _, ch, _ in a)
    assert a == b


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["asc", "blf", "log"])
def test_export_is_read_back_by_python_can(can_run, tmp_path: Path, fmt: str) -> None:
    _, out, summary = can_run
    path = tmp_path / f"run.{fmt}"
    done = run_polybot("can", "export", str(out), "--format", fmt, "--out", str(path))
    assert done.returncode == 0, done.stderr
    with can.LogReader(str(path)) as reader:
        frames = list(reader)
    assert len(frames) == summary["can"]["frames"]
    codes = {FrameId.unpack(f.arbitration_id).code for f in frames}
    assert len(codes) >= 8 and all(f.is_extended_id for f in frames)
    table = run_polybot("can", "decode", str(path))
    assert table.returncode == 0 and "joint_state" in table.stdout and "slot_sync" in table.stdout
    assert "undecodable" not in table.stdout
    mcap = tmp_path / "decoded.mcap"
    done = run_polybot("can", "decode", str(path), "--out", str(mcap), "--robot", "grow")
    assert done.returncode == 0, done.stderr
    inspect = run_polybot("inspect", str(mcap))
    assert "polybot/grow/bus/joint_state/3" in inspect.stdout


@pytest.mark.slow
def test_a_saturated_bus_slows_docking_rather_than_passing_silently(tmp_path: Path) -> None:
    """At 40 kbit/s the docking traffic needs the whole bus: frames queue for seconds."""
    approach = str(TEST_SCENARIOS / "can_approach.toml")
    runs = {}
    for bitrate in (1_000_000, 40_000):
        done, runs[bitrate] = _run(approach, "--transport", "local", "--can-interface", "virtual",
                                   "--can-bitrate", str(bitrate), out=tmp_path / str(bitrate))
        assert done.returncode in (0, 1), done.stderr
    fast, slow = runs[1_000_000], runs[40_000]
    assert slow["can"]["load"]["peak_100ms"] > 0.99 and slow["can"]["max_latency_ms"] > 1000
    assert fast["can"]["max_latency_ms"] < 20
    assert fast["success"] is True
    ends = {p["name"]: p["end_s"] for p in slow["phases"]}
    fast_ends = {p["name"]: p["end_s"] for p in fast["phases"]}
    assert ends["long_range"] > fast_ends["long_range"] + 0.3, (ends, fast_ends)
    assert ends["medium_range"] > fast_ends["medium_range"] + 2.0, (ends, fast_ends)


@pytest.mark.slow
def test_one_module_on_can_through_the_bridge_and_the_rest_on_zenoh_docks(tmp_path: Path) -> None:
    """Hardware in the loop: module 3 on python-can-remote, bridged; realtime."""
    scenario = str(TEST_SCENARIOS / "lose_coordinator_docking.toml")   # docking, no release
    done, summary = _run(scenario, "--transport", "zenoh", "--mode", "realtime",
                         "--can-modules", "3", out=tmp_path / "run", timeout=180)
    assert done.returncode == 0, done.stdout + done.stderr
    assert summary["success"] is True, summary["failure"]
    assert summary["robot_bus"].startswith("zenoh, modules [3] on CAN")
    roles = [p["role"] for p in summary["processes"]]
    assert "bridge" in roles and "can-server" in roles
    c = summary["can"]
    bridge = next(p for p in c["participants"] if p["participant"] == "bridge")
    module = next(p for p in c["participants"] if p["participant"] == "module 3")
    assert bridge["frames_received"] == module["frames_sent"] > 0
    assert module["frames_received"] > 0 and c["mode"] == "realtime"
    log = (tmp_path / "run" / "logs" / "bridge.log").read_text()
    assert "module 3 is on the CAN side" in log


@pytest.mark.parametrize("args,message", [
    (("--can-interface", "nope"), "unknown CAN interface 'nope'; python-can knows: "),
    (("--can-interface", "udp_multicast"), "leaves loopback"),
    (("--can-interface", "socketcan", "--can-channel", "vcan9"), "could not open CAN channel"),
    (("--can-interface", "remote", "--can-channel", "ws://127.0.0.1:1/"),
     "could not open CAN channel"),
])
def test_bad_can_input_exits_2_with_one_line(tmp_path: Path, args: tuple[str, ...],
                                            message: str) -> None:
    done = run_polybot("run", GROW, "--transport", "can", *args, "--out", str(tmp_path / "r"),
                       "--quiet", timeout=60)
    assert done.returncode == 2, done.stdout + done.stderr
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    if "python-can knows" in message:
        for name in ("socketcan", "pcan", "kvaser", "gs_usb", "slcan", "virtual", "emulated"):
            assert name in done.stderr


def test_can_flags_without_a_can_transport_are_refused(tmp_path: Path) -> None:
    done = run_polybot("run", GROW, "--can-fd", "--out", str(tmp_path / "r"), timeout=30)
    assert done.returncode == 2 and "--transport can" in done.stderr
