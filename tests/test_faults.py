"""Process faults during real runs over Zenoh on loopback, each with its detection time.

A module killed in medium range, a module stopped for 2 s and for 30 s, the
physics server, the recorder and the launcher killed, the coordinator killed
twice in a row. Every test ends only processes it started, by pid, and
reports its figures (``tests/faults.py``: printed, and in ``runs/faults.json``).
"""

from __future__ import annotations

import signal
import time
from collections import Counter
from pathlib import Path

import pytest

from bus.log.reader import LogReader
from bus.log.writer import CHUNK_SIZE, LOSS_BUDGET
from bus.proto import polybot_pb2 as pb
from tests.conftest import GROW, TEST_SCENARIOS
from tests.faults import FaultRun, Watcher, exit_time, figure, gone
from tests.test_run_zenoh import read_messages

pytestmark = pytest.mark.slow

TAKEOVER = str(TEST_SCENARIOS / "lose_coordinator_docking.toml")   # on_module_loss = "continue"
LONG = str(TEST_SCENARIOS / "long_hold.toml")


def _medium_range(w: Watcher, epoch: int = 1, timeout: float = 90) -> float:
    """When medium range began under ``epoch``'s coordinator, as the watcher heard it."""
    return w.wait(w.phases, lambda m: m.phase == pb.MEDIUM_RANGE and m.event == pb.PHASE_STARTED
                  and m.epoch == epoch, timeout, f"medium range of term {epoch}").at


def _lost(w: Watcher, module: int, timeout: float) -> float:
    """When the coordinator applied the loss of ``module`` (its debug/liveliness record)."""
    return w.wait(w.liveliness, lambda m: m.module_id == module and not m.alive, timeout,
                  f"the coordinator seeing module {module} go").at


def test_sigkill_of_a_module_in_medium_range_holds_and_ends_the_run_naming_it(
        tmp_path: Path) -> None:
    run = FaultRun(GROW, tmp_path / "run")
    w = Watcher(run.endpoint, "grow")
    try:
        _medium_range(w)
        victim = run.child("module-4.json")
        t0 = time.monotonic()
        victim.kill()
        said, _ = run.wait_line(rf"module 4 \(pid {victim.pid}\) exited with status -9; "
                                "ending the run", 15)
        children = run.children()
        code = run.finish(30)
    finally:
        w.close()
        run.kill_all()
    assert code == 1
    summary = run.summary()
    assert summary["failure"] == f"module 4 (pid {victim.pid}) exited with status -9"
    assert not summary["success"]
    physics_log = (run.out / "logs" / "physics.log").read_text()
    assert "module 4 went away" in physics_log and "its motor holds" in physics_log
    assert not gone(children, 1.0)
    figure("sigkill_module_medium_range", fault="SIGKILL of a module (4) in medium range",
           detected=f"{said - t0:.2f} s (the launcher)", detected_s=round(said - t0, 2),
           outcome="the run ends naming module 4, its motor holding its last setpoint",
           command="pytest tests/test_faults.py -k sigkill_of_a_module_in_medium_range")


def test_sigkill_of_a_module_with_continue_the_robot_docks_without_that_joint(
        tmp_path: Path) -> None:
    run = FaultRun(TAKEOVER, tmp_path / "run")
    w = Watcher(run.endpoint, "grow_takeover")
    try:
        _medium_range(w)
        victim = run.child("module-3.json")
        t0 = time.monotonic()
        victim.kill()
        seen = _lost(w, 3, 15)
        said, _ = run.wait_line(rf"module 3 \(pid {victim.pid}\) exited with status -9; "
                                "the robot goes on without it", 15)
        code = run.finish(150)
    finally:
        w.close()
        run.kill_all()
    summary = run.summary()
    assert code == 0, run.stderr
    assert summary["success"] is True, summary["failure"]
    assert summary["coordinator"]["terms"] == [{"epoch": 1, "leader": 1}]
    assert next(p for p in summary["processes"] if p["module_id"] == 3)["exit_status"] == -9
    assert "module 3" in summary["bus"]["unreported"]
    figure("sigkill_module_continue",
           fault="SIGKILL of a module (3) in medium range, on_module_loss = \"continue\"",
           detected=f"{seen - t0:.2f} s (the coordinator), {said - t0:.2f} s (the launcher)",
           robot_detected_s=round(seen - t0, 2), launcher_detected_s=round(said - t0, 2),
           outcome="docks and latches with module 3's joint braked",
           command="pytest tests/test_faults.py -k sigkill_of_a_module_with_continue")


def test_sigstop_of_a_module_for_2_s_is_reported_then_the_run_goes_on_unchanged(
        grow_run, tmp_path: Path) -> None:
    """Lockstep waits for the stalled module: the physics server reports it late within a
    second, and once it runs again the log is the demo's, only later."""
    run = FaultRun(GROW, tmp_path / "run")
    w = Watcher(run.endpoint, "grow")
    victim = None
    try:
        _medium_range(w)
        victim = run.child("module-3.json")
        t0 = time.monotonic()
        victim.send_signal(signal.SIGSTOP)
        late = w.wait(w.status, lambda m: m.detail.startswith("late: modules [3]"), 10,
                      "module 3 reported late")
        time.sleep(max(0.0, t0 + 2.0 - time.monotonic()))
        victim.send_signal(signal.SIGCONT)
        resumed = time.monotonic()
        code = run.finish(120)
    finally:
        if victim is not None and victim.is_running():
            victim.send_signal(signal.SIGCONT)
        w.close()
        run.kill_all()
    assert code == 0, run.stderr
    assert run.summary()["success"] is True
    _, clean = grow_run
    assert read_messages(run.out / "log.mcap") == read_messages(clean / "log.mcap"), \
        "lockstep: the same log as the demo's"
    figure("sigstop_module_2s", fault="SIGSTOP of a module for 2 s (lockstep)",
           detected=f"{late.at - t0:.2f} s (the physics server: late for a tick)",
           detected_s=round(late.at - t0, 2), stalled_s=round(resumed - t0, 2),
           outcome="goes on at SIGCONT and docks: the same log as without the stall",
           command="pytest tests/test_faults.py -k sigstop_of_a_module_for_2_s")


def test_sigstop_of_a_module_for_30_s_is_lost_at_the_lease_and_the_run_ends_saying_so(
        tmp_path: Path) -> None:
    """Longer than the session lease (Zenoh's 10 s): the router drops the stalled module,
    the coordinator holds and fails the mission naming it, and the run ends."""
    run = FaultRun(GROW, tmp_path / "run")
    w = Watcher(run.endpoint, "grow")
    victim = None
    try:
        _medium_range(w)
        victim = run.child("module-3.json")
        t0 = time.monotonic()
        victim.send_signal(signal.SIGSTOP)
        late = w.wait(w.status, lambda m: m.detail.startswith("late: modules [3]"), 10,
                      "module 3 reported late")
        seen = _lost(w, 3, 30)
        code = run.finish(60)
        ended = time.monotonic()
        assert ended - t0 < 30, "the run outlived the stall"
    finally:
        if victim is not None and victim.is_running():
            victim.send_signal(signal.SIGCONT)
        w.close()
        run.kill_all()
    assert code == 1
    summary = run.summary()
    assert summary["failure"] == ("medium range: a module the task needs vanished (module 3)"
                                  ), summary["failure"]
    assert summary["mission"]["state"] == "failed"
    figure("sigstop_module_30s", fault="SIGSTOP of a module for 30 s (lockstep)",
           detected=f"late after {late.at - t0:.2f} s, lost after {seen - t0:.1f} s (the lease)",
           late_s=round(late.at - t0, 2), lost_s=round(seen - t0, 2),
           ended_s=round(ended - t0, 2),
           outcome=f"the mission fails naming module 3; the run ends {ended - t0:.0f} s after "
                   "the stop",
           command="pytest tests/test_faults.py -k sigstop_of_a_module_for_30_s")


def test_sigkill_of_the_physics_server_ends_everything_within_5_s_and_the_log_reads(
        tmp_path: Path) -> None:
    run = FaultRun(GROW, tmp_path / "run")
    w = Watcher(run.endpoint, "grow")
    try:
        _medium_range(w)
        physics = run.child("physics.process")
        children = [p for p in run.children() if p.pid != physics.pid]
        t0 = time.monotonic()
        physics.kill()
        said, _ = run.wait_line(rf"physics \(pid {physics.pid}\) exited with status -9", 10)
        everyone = exit_time(children, 5.0)
        code = run.finish(15)
        ended = time.monotonic()
    finally:
        w.close()
        run.kill_all()
    assert code == 1
    # Every process ends within 5 s; the launcher then writes the summary and the plot
    # (seconds more on a loaded machine), so its own end is reported, not bounded to 5 s.
    assert everyone is not None, "a process outlived the physics server by 5 s"
    summary = run.summary()
    assert summary["failure"] == f"physics (pid {physics.pid}) exited with status -9"
    reader = LogReader(run.out / "log.mcap")
    assert reader.complete and not reader.torn, "the recorder closed its log"
    assert sum(1 for _ in reader.messages("/truth/state$")) > 20   # 10 Hz, to the kill
    figure("sigkill_physics", fault="SIGKILL of the physics server",
           detected=f"{said - t0:.2f} s (the launcher)", detected_s=round(said - t0, 2),
           all_ended_s=round(ended - t0, 2),
           outcome=f"every process ends within {said - t0 + everyone:.1f} s and the launcher, "
                   f"its summary written, at {ended - t0:.1f} s, naming the physics server; "
                   "the log is whole",
           command="pytest tests/test_faults.py -k sigkill_of_the_physics_server")


def test_sigkill_of_the_recorder_loses_at_most_one_chunk_and_the_run_says_so(
        tmp_path: Path) -> None:
    """A witness hears every message the recorder heard; the torn log must hold all of them
    but what the recorder had not yet written: its open chunk and its reorder window, at
    most LOSS_BUDGET (64 KiB) of messages. The world is paused for the kill (lockstep:
    SIGSTOP of the physics server stops all traffic), so that the recorder has caught up
    with its input first: what a recorder that lags behind has not even read is lost too,
    and is not the log's to keep."""
    run = FaultRun(GROW, tmp_path / "run")
    w = Watcher(run.endpoint, "grow")
    heard: list[tuple[float, str, bytes]] = []
    w.node.subscribe_raw("polybot/grow/**", lambda k, p: heard.append((time.monotonic(), k, p)))
    try:
        _medium_range(w)
        recorder = run.child("bus.recorder")
        physics = run.child("physics.process")
        time.sleep(1.0)
        physics.send_signal(signal.SIGSTOP)
        try:
            time.sleep(1.5)                 # the recorder reads what is on its way
            t0 = time.monotonic()
            recorder.kill()
            time.sleep(0.2)
        finally:
            physics.send_signal(signal.SIGCONT)
        said, _ = run.wait_line(rf"recorder \(pid {recorder.pid}\) exited with status -9", 10)
        code = run.finish(30)
    finally:
        w.close()
        run.kill_all()
    assert code == 1
    summary = run.summary()
    assert summary["failure"] == f"recorder (pid {recorder.pid}) exited with status -9"
    log = summary["log"]
    assert log["complete"] is False and log["messages"] > 1000, log
    assert "the log is torn" in run.stderr
    reader = LogReader(run.out / "log.mcap")
    assert reader.torn or not reader.complete
    logged = Counter((m.topic, m.data) for m in reader.messages())
    before = [(k, p) for t, k, p in heard if t < t0 and "/viz/" not in k]
    lost = [(k, p) for k, p in before if not _take(logged, (k, p))]
    lost_bytes = sum(len(p) for _, p in lost)
    assert lost_bytes <= LOSS_BUDGET, f"lost {len(lost)} messages, {lost_bytes} bytes"
    figure("sigkill_recorder", fault="SIGKILL of the recorder",
           detected=f"{said - t0:.2f} s (the launcher)",
           detected_s=round(said - t0, 2), lost_messages=len(lost),
           lost_kib=round(lost_bytes / 1024, 1), budget_kib=LOSS_BUDGET // 1024,
           chunk_kib=CHUNK_SIZE // 1024,
           recovered_messages=log["messages"],
           outcome=f"the run ends naming it; the torn log reads ({log['messages']} messages), "
                   f"{lost_bytes / 1024:.1f} KiB lost (budget {LOSS_BUDGET // 1024} KiB); "
                   "summary.json says so",
           command="pytest tests/test_faults.py -k sigkill_of_the_recorder")


def _take(counts: Counter, item: tuple[str, bytes]) -> bool:
    if counts[item] > 0:
        counts[item] -= 1
        return True
    return False


def test_sigkill_of_the_launcher_and_router_every_child_exits_within_5_s(
        tmp_path: Path) -> None:
    """The launcher is the router and the supervisor: with it gone, every child sees its
    parent die (or the supervisor's token go) and ends itself; nothing is left behind."""
    run = FaultRun(GROW, tmp_path / "run")
    w = Watcher(run.endpoint, "grow")
    try:
        _medium_range(w)
        children = run.children()
        assert len(children) >= 9, [p.pid for p in children]
        w.close()
        t0 = time.monotonic()
        run.proc.kill()
        run.proc.wait()
        waited = exit_time(children, 10.0)
        ended = None if waited is None else time.monotonic() - t0    # from the kill
        left = gone(children, 0.0)
    finally:
        run.kill_all()
    assert not left, f"orphans: {[p.pid for p in left]}"
    assert ended is not None and ended < 5.0, f"the last child ended {ended} s after the kill"
    figure("sigkill_launcher", fault="SIGKILL of the launcher (the router, the supervisor)",
           detected=f"{ended:.2f} s (the last child gone)", all_ended_s=round(ended, 2),
           children=len(children),
           outcome=f"all {len(children)} children end by themselves; no orphan",
           command="pytest tests/test_faults.py -k sigkill_of_the_launcher")


def test_the_coordinator_killed_twice_in_a_row_and_the_third_term_docks(
        tmp_path: Path) -> None:
    """Module 1 dies when medium range starts, module 2 when it has resumed medium range
    as the second term's coordinator; module 3 takes over and docks with both joints
    braked."""
    run = FaultRun(TAKEOVER, tmp_path / "run")
    w = Watcher(run.endpoint, "grow_takeover")
    detected: list[float] = []
    try:
        for epoch in (1, 2):
            _medium_range(w, epoch)
            victim = run.child(f"module-{epoch}.json")
            t0 = time.monotonic()
            victim.kill()
            elected = w.wait(w.elections, lambda m, e=epoch: m.epoch == e + 1, 30,
                             f"the election of term {epoch + 1}")
            detected.append(elected.at - t0)
        code = run.finish(150)
    finally:
        w.close()
        run.kill_all()
    summary = run.summary()
    assert code == 0, run.stderr
    assert summary["success"] is True, summary["failure"]
    assert [t["epoch"] for t in summary["coordinator"]["terms"]] == [1, 2, 3]
    assert summary["coordinator"]["terms"][-1]["leader"] == 3
    assert summary["mission"]["epoch"] == 3
    phases = {p["name"]: p for p in summary["phases"]}
    assert phases["medium_range"]["epochs"] == [1, 2, 3] and phases["latch"]["ok"] is True
    lateral = phases["medium_range"]["end_error"]["lateral_mm"]
    figure("sigkill_coordinator_twice", fault="SIGKILL of the coordinator, twice in a row",
           detected=" and ".join(f"{d:.2f} s" for d in detected) + " (the elections)",
           elected_s=[round(d, 2) for d in detected],
           outcome=f"term 3 (module 3) resumes medium range, ends it {lateral:.1f} mm lateral "
                   "and latches, joints 1 and 2 braked",
           command="pytest tests/test_faults.py -k coordinator_killed_twice")
