"""`polybot rerun`: one module re-executed against its recording, identical or where it departs."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from bus.catalogue import SCHEMA_VERSION
from bus.errors import LogError
from bus.log.reader import LogReader
from bus.proto import polybot_pb2 as pb
from bus.recorder import LogDescription, McapLog
from deploy.debug.rerun import rerun
from tests.conftest import run_cli_here, run_polybot


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``folder`` with its size and mtime: what reading must not change."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_every_module_of_the_demo_reruns_identically(grow_run) -> None:
    _, run = grow_run
    before = snapshot(run)
    for module in range(1, 8):
        result = rerun(run, module)
        assert result.identical, result.divergence and result.divergence.describe()
        assert result.ticks > 2000 and result.compared > 2000
    assert snapshot(run) == before, "rerun wrote into the run folder"


def test_every_module_of_a_g3_run_reruns_identically(loop_runs) -> None:
    run, _ = loop_runs
    for module in range(1, 7):
        result = rerun(run, module)
        assert result.identical, result.divergence and result.divergence.describe()


@pytest.mark.slow
def test_a_run_over_can_reruns_identically(tmp_path: Path) -> None:
    """The robot bus on CAN (python-can-remote, lockstep): the feed counts the module's
    frames, feeds it its own frames as the bus gave them back, and compares what it sent as
    it travelled (the frame codec's resolution, the bus's stamp)."""
    from tests.conftest import TEST_SCENARIOS

    out = tmp_path / "can"
    done = run_polybot("run", str(TEST_SCENARIOS / "can_approach.toml"), "--transport", "can",
                       "--out", str(out), "--quiet")
    assert done.returncode in (0, 1), done.stdout + done.stderr
    assert LogReader(out).metadata["polybot"]["robot_bus"] == "can"
    for module in range(1, 8):
        result = rerun(out, module)
        assert result.identical, result.divergence and result.divergence.describe()
        assert result.ticks > 400


def test_a_changed_constant_diverges_at_the_tick_it_first_matters(grow_run, monkeypatch) -> None:
    """The coordinator re-syncs the IR slots every sync_period_s; change it, see where."""
    import dataclasses

    from coordinator.docking import profile

    _, run = grow_run
    syncs = [pb.SlotSync.FromString(m.data).header.stamp_ns
             for m in LogReader(run).messages("/bus/slot_sync/1$")]
    monkeypatch.setitem(profile.PROFILES, "G2",
                        dataclasses.replace(profile.PROFILES["G2"], sync_period_s=0.51))
    result = rerun(run, 1)
    d = result.divergence
    assert d is not None
    # 0.51 s after the first sync on the coordinator's clock (drift < 60 ppm): 26 ticks later.
    assert d.tick == syncs[0] // 20_000_000 + 26
    assert d.key.endswith("/bus/slot_sync/1") and d.diff.path == "header.stamp_ns"
    assert d.diff.recorded == str(syncs[1]) and d.diff.new == str(d.stamp_ns)


def test_rerun_until_stops_early(grow_run) -> None:
    _, run = grow_run
    result = rerun(run, 1, until_s=5.0)
    assert result.identical and result.end_ns <= 5_000_000_000 and result.ticks == 251


def test_a_torn_log_reruns_up_to_its_last_whole_tick(grow_run, tmp_path: Path) -> None:
    _, run = grow_run
    data = (run / "log.mcap").read_bytes()
    (tmp_path / "log.mcap").write_bytes(data[: len(data) // 3])
    result = rerun(tmp_path, 1)
    assert result.torn and result.identical and 100 < result.ticks < 2000


def test_the_command_says_identical_and_exits_0(grow_run) -> None:
    _, run = grow_run
    done = run_polybot("rerun", str(run), "--module", "1", "--until", "3")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("identical: module 1, 151 ticks")


@pytest.mark.parametrize("args,match", [
    (("--module", "9"), "--module 9: the run had no such module; pass one of 1, 2, 3, 4, 5, 6, 7"),
    (("--module", "1", "--until", "-1"), "--until -1.0"),
])
def test_bad_arguments_give_exit_2_and_one_line(grow_run, args: tuple[str, ...], match: str,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    _, run = grow_run
    code, _, err = run_cli_here(capsys, "rerun", str(run), *args)
    assert code == 2 and match in err
    assert err.count("\n") == 1 and "Traceback" not in err


def foreign_logs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """Logs the debugging commands must refuse, each with the words of its refusal."""
    from mcap.writer import Writer

    other = tmp_path / "other.mcap"
    with open(other, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="someone-else")
        w.finish()
    old = tmp_path / "old" / "log.mcap"
    newer = str(SCHEMA_VERSION + 1)       # a log of a schema this polybot does not know
    McapLog(old, "rec", LogDescription({"schema_version": newer})).close()
    text = tmp_path / "text.mcap"
    text.write_text("hello, not a log")
    return {"other": (other, "not a polybot log"), "old": (old, f"schema version {newer}"),
            "text": (text, "not an MCAP file")}


@pytest.mark.parametrize("kind", ["other", "old", "text"])
@pytest.mark.parametrize("command", ["rerun", "replay", "diff", "view"])
def test_what_is_not_a_polybot_log_is_refused_in_one_line(tmp_path: Path, kind: str,
                                                          command: str,
                                                          capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    path, words = foreign_logs(tmp_path)[kind]
    args = {"rerun": ("--module", "1"), "replay": ("--max",), "diff": (str(path),),
            "view": ("--port", "0", "--once")}[command]
    code, out, err = run_cli_here(capsys, command, str(path), *args)
    assert code == 2, (out, err)
    assert words in err and err.count("\n") == 1, err


def test_a_refusal_is_one_line_from_the_installed_command_too(tmp_path: Path) -> None:
    path, words = foreign_logs(tmp_path)["old"]
    done = run_polybot("rerun", str(path), "--module", "1")
    assert done.returncode == 2 and words in done.stderr and done.stderr.count("\n") == 1


def test_a_realtime_run_is_refused(grow_local_run: Path, tmp_path: Path) -> None:
    copy = tmp_path / "rt"
    shutil.copytree(grow_local_run, copy)
    reader = LogReader(copy)
    meta = dict(reader.metadata["polybot"], mode="realtime")
    McapLog(copy / "log.mcap", "grow", LogDescription(meta)).close()
    with pytest.raises(LogError, match="only lockstep runs replay exactly"):
        rerun(copy, 1)
