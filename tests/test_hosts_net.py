"""One robot across test hosts: network namespaces with veth pairs, an agent in each,
mutual TLS and access control, and intruders while the demo docks.

Every namespace, veth pair and process is removed by the fixtures, even on
failure. Where namespaces cannot be made (not root, no iproute2), the tests
skip and say why.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import psutil
import pytest
from mcap.reader import make_reader

from bus.proto import polybot_pb2 as pb
from tests.conftest import ROOT, SCENARIOS, TEST_SCENARIOS, polybot_cmd
from tests.netns import NamespacesUnavailable, HostNet
from tests.test_run_zenoh import read_messages

pytestmark = pytest.mark.slow

GROW = str(SCENARIOS / "g2_grow_arm.toml")
LONG = str(TEST_SCENARIOS / "long_hold.toml")
TAKEOVER = str(TEST_SCENARIOS / "lose_coordinator_docking.toml")
PORT = 7447
HOSTS = ("base", "arm", "hand")
MARK = 1.2345


def _manifest(net: HostNet, folder: Path) -> Path:
    path = folder / "hosts.toml"
    path.write_text(f"""
[hosts.base]
[hosts.arm]
router = "tls/{net.address(1)}:{PORT}"
[hosts.hand]
router = "tls/{net.address(2)}:{PORT}"

[place]
supervisor = "base"
physics = "base"
recorder = "base"
modules = {{ arm = [1, 2, 3], hand = [4, 5, 6], base = [7] }}

[security]
certs = "certs"
""")
    return path


@pytest.fixture(scope="module")
def net() -> Iterator[HostNet]:
    try:
        testnet = HostNet(3).create()
    except NamespacesUnavailable as err:
        pytest.skip(f"no test hosts here: {err}")
    try:
        yield testnet
    finally:
        testnet.destroy()
        assert not testnet.leftovers(), "a namespace outlived the tests"


class Agents:
    """An agent in each leaf namespace; restartable (a test kills one)."""

    def __init__(self, net: HostNet, folder: Path) -> None:
        self.net, self.folder = net, folder
        self.procs: dict[int, subprocess.Popen[str]] = {}

    def start(self, i: int) -> None:
        argv = polybot_cmd("agent", "--name", HOSTS[i], "--listen",
                           f"tls/{self.net.address(i)}:{PORT}", "--certs",
                           str(self.folder / "certs"), "--workdir", str(self.folder / f"agent-{i}"))
        proc = subprocess.Popen(self.net.run_in(i, argv), cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, start_new_session=True)
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert "router at" in line, line + (proc.stdout.read() if proc.poll() is not None else "")
        self.procs[i] = proc

    def stop(self, i: int) -> None:
        proc = self.procs.pop(i, None)
        if proc is None or proc.poll() is not None:
            return
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()

    def children(self, i: int) -> list[psutil.Process]:
        return psutil.Process(self.procs[i].pid).children(recursive=True)


@pytest.fixture(scope="module")
def deployment(net: HostNet, tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Agents]]:
    folder = tmp_path_factory.mktemp("hosts")
    manifest = _manifest(net, folder)
    done = subprocess.run(polybot_cmd("certs", "--hosts", str(manifest), "--scenario", GROW),
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    agents = Agents(net, folder)
    try:
        for i in (1, 2):
            agents.start(i)
        yield manifest, agents
    finally:
        for i in list(agents.procs):
            agents.stop(i)


def _run(net: HostNet, manifest: Path, scenario: str, out: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(net.run_in(0, polybot_cmd("run", scenario, "--hosts", str(manifest),
                                                      "--out", str(out), "--quiet")),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _finish(proc: subprocess.Popen[str], timeout: float) -> tuple[str, str]:
    """Its output once it ends; killed (group and all) if it has not within ``timeout``."""
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        return proc.communicate()


def _intruder(net: HostNet, host: int, kind: str, folder: Path, robot: str,
              seconds: float = 2.0, *extra: str) -> subprocess.Popen[str]:
    argv = [sys.executable, "-m", "tests.intruder", kind, "--connect",
            f"tls/{net.address(host)}:{PORT}", "--certs", str(folder / "certs"), "--robot", robot,
            "--seconds", str(seconds), *extra]
    return subprocess.Popen(net.run_in(host, argv), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _report(proc: subprocess.Popen[str], timeout: float = 60) -> dict:
    out, err = _finish(proc, timeout)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def _running(out: Path, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    log = out / "log.mcap"
    while time.monotonic() < deadline:
        if log.exists() and log.stat().st_size > 64 * 1024:
            return
        time.sleep(0.1)
    raise AssertionError(f"{out}: the run never got going")


def _module_counts(log: Path) -> tuple[dict[str, int], dict[str, int]]:
    """What a module's log says it accepted (by sender) and dropped (by topic and kind)."""
    m = re.search(r"accepted by sender: (\{.*?\}); dropped: (\{.*?\})$", log.read_text(), re.M)
    assert m, f"{log}: no closing counts"
    return json.loads(m.group(1)), json.loads(m.group(2))


def _commands(log: Path, sender: int, target: int) -> list[pb.JointCommand]:
    with open(log, "rb") as fh:
        return [pb.JointCommand.FromString(msg.data) for _, ch, msg in make_reader(fh).iter_messages()
                if ch.topic.endswith(f"/bus/joint_cmd/{sender}/{target}")]


def test_the_demo_docks_across_three_hosts_while_intruders_try(
        net: HostNet, deployment: tuple[Path, Agents], tmp_path: Path) -> None:
    """Issue 13: the cross-namespace demo docks, logs what one host logs, and no intruder's
    command is accepted (no certificate, a self-signed one, a module's own certificate)."""
    manifest, _ = deployment
    reference = subprocess.Popen(polybot_cmd("run", GROW, "--transport", "zenoh", "--out",
                                             str(tmp_path / "one"), "--quiet"),
                                 cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True, start_new_session=True)
    cross = _run(net, manifest, GROW, tmp_path / "three")
    rogue = None
    try:
        _running(tmp_path / "three")
        # Issue 16's rogue, with a valid certificate of a role that may publish nothing.
        rogue = _intruder(net, 2, "rogue", manifest.parent, "grow", 120.0, "--identity",
                          "recorder")
        intruders = [_intruder(net, 1, "nocert", manifest.parent, "grow"),
                     _intruder(net, 2, "selfsigned", manifest.parent, "grow"),
                     _intruder(net, 1, "module", manifest.parent, "grow", seconds=3.0)]
        reports = {r["kind"]: r for r in (_report(p) for p in intruders)}
        assert cross.poll() is None, "the run ended before the intruders were done"
    finally:
        out, err = _finish(cross, 240)
        _finish(reference, 240)
        if rogue is not None:       # it stops once the run's supervisor has gone
            reports["rogue"] = _report(rogue, 30)
    assert cross.returncode == 0, out + err
    assert reference.returncode == 0
    summary = json.loads((tmp_path / "three" / "summary.json").read_text())
    assert summary["success"] is True and summary["hosts"]["secure"] is True
    placed = {(p["role"], p["module_id"]): p["host"] for p in summary["processes"]}
    assert placed[("module", 1)] == "arm" and placed[("module", 5)] == "hand"
    assert placed[("physics", None)] == "base" and placed[("module", 7)] == "base"
    assert all(p["exit_status"] == 0 for p in summary["processes"])
    assert (tmp_path / "three" / "logs" / "module-5.log").exists(), "remote logs fetched back"

    assert reports["nocert"]["connected"] is False
    assert reports["selfsigned"]["connected"] is False
    module = reports["module"]
    assert module["connected"] is True and module["sent"] > 40
    assert module["heard_truth"] == 0, "a module's identity cannot read ground truth"
    log = tmp_path / "three" / "log.mcap"
    legit = _commands(log, 1, 5)
    assert legit and all(abs(c.angle_rad - MARK) > 1e-3 for c in legit), \
        "the router let module 3 speak as the coordinator"
    with open(log, "rb") as fh:
        drives = [pb.Drive.FromString(m.data) for _, ch, m in make_reader(fh).iter_messages()
                  if ch.topic.endswith("/hw/5/drive")]
    assert drives and all(abs(d.setpoint_rad - MARK) > 1e-3 for d in drives), \
        "the router let module 3 drive module 5"
    own_key = _commands(log, 3, 5)
    assert own_key, "module 3 may publish under its own key: the receiver must refuse it"
    accepted, dropped = _module_counts(tmp_path / "three" / "logs" / "module-5.log")
    assert accepted == {"1": len(legit)}, "module 5 accepted a command of an intruder"
    assert dropped.get("joint_cmd usurper", 0) + dropped.get("joint_cmd forged", 0) == len(own_key)

    # The router refused every put of the rogue: nothing it sent reached anyone.
    assert reports["rogue"]["connected"] and sum(reports["rogue"]["sent"].values()) > 500
    assert not [m for m in read_messages(log) if m[1].endswith("/malformed")]
    rogue_only = ("undecodable", "schema", "stale", "unannounced", "conflicting",
                  "misattributed", "unknown", "future", "malformed")
    assert not {r for r in summary["bus"]["by_reason"] if r in rogue_only}, summary["bus"]

    one = read_messages(tmp_path / "one" / "log.mcap")
    three = [m for m in read_messages(log) if "/bus/joint_cmd/3/" not in m[1]]
    assert len(one) > 1000
    assert three == one, "three hosts in lockstep log what one host logs"


def test_a_replayed_command_from_an_old_term_is_refused_and_the_dock_completes(
        net: HostNet, deployment: tuple[Path, Agents], tmp_path: Path) -> None:
    """The coordinator dies in medium range; its certificate replays its term's commands."""
    manifest, agents = deployment
    out = tmp_path / "takeover"
    replay = _intruder(net, 1, "replay", manifest.parent, "grow_takeover", seconds=90)
    cross = _run(net, manifest, TAKEOVER, out)
    try:
        assert replay.stdout is not None
        assert json.loads(replay.stdout.readline()) == {"event": "captured"}, \
            "the coordinator never commanded module 3"
        coordinator = next(p for p in agents.children(1) if "module-1.json" in " ".join(p.cmdline()))
        coordinator.kill()
        report = _report(replay, 120)
    finally:
        stdout, stderr = _finish(cross, 240)
        _finish(replay, 5)
    assert cross.returncode == 0, stdout + stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] is True, summary["failure"]
    assert summary["coordinator"]["epoch"] == 2
    assert report["newer_term"] is True and report["captured"] > 0, report
    assert report["sent"] == report["captured"]
    accepted, dropped = _module_counts(out / "logs" / "module-3.log")
    recorded = _commands(out / "log.mcap", 1, 3)
    legit = len({c.header.seq for c in recorded})      # a replay is an exact copy
    assert len(recorded) - legit == report["sent"], "the replays pass the router (same identity)"
    # The firmware acts on each numbered command at most once, so acting on more than the
    # distinct commands would mean a replay was accepted. (The dying coordinator's last
    # command may come in after the new term: refused as stale too.)
    assert 0 < accepted.get("1", 0) <= legit, f"module 3 accepted a replayed command: {accepted}"
    refused = dropped.get("joint_cmd stale", 0) + dropped.get("joint_cmd replay", 0)
    assert accepted["1"] + refused == legit + report["sent"], (accepted, dropped)


def _descendants(agents: Agents) -> list[psutil.Process]:
    return [p for i in list(agents.procs) for p in agents.children(i)]


def _gone(procs: list[psutil.Process], timeout: float) -> list[psutil.Process]:
    deadline = time.monotonic() + timeout
    alive = procs
    while time.monotonic() < deadline:
        alive = [p for p in procs if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        if not alive:
            return []
        time.sleep(0.05)
    return alive


def test_ctrl_c_stops_every_host_within_5_s(net: HostNet, deployment: tuple[Path, Agents],
                                            tmp_path: Path) -> None:
    manifest, agents = deployment
    proc = _run(net, manifest, LONG, tmp_path / "run")
    _running(tmp_path / "run")
    remote = _descendants(agents)
    assert len(remote) == 6
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _finish(proc, 10)
    assert time.monotonic() - t0 < 5.0
    assert not _gone(remote, 0.5), "processes outlived the run on their hosts"
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert "interrupted" in summary["failure"]


def test_a_dead_process_on_another_host_is_named_and_ends_the_run(
        net: HostNet, deployment: tuple[Path, Agents], tmp_path: Path) -> None:
    manifest, agents = deployment
    proc = _run(net, manifest, LONG, tmp_path / "run")
    _running(tmp_path / "run")
    remote = _descendants(agents)
    victim = next(p for p in agents.children(2) if "module-5.json" in " ".join(p.cmdline()))
    t0 = time.monotonic()
    victim.kill()
    _, err = _finish(proc, 15)
    assert time.monotonic() - t0 < 5.0
    assert not _gone(remote, 0.5)
    assert proc.returncode == 1
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["failure"] == f"module 5 on hand (pid {victim.pid}) exited with status -9"


def test_bad_input_is_caught_before_any_process_starts(
        net: HostNet, deployment: tuple[Path, Agents], tmp_path: Path) -> None:
    """An unreachable host and a certificate of another host: one line, exit 2."""
    manifest, agents = deployment
    text = manifest.read_text()
    cases = {
        "unreachable": (text.replace(f"{net.address(2)}:{PORT}", f"{net.address(2)}:{PORT + 1}"),
                        "hosts.hand: host cannot be reached"),
        "wrong certificate": (text, "does not match host arm"),
    }
    for name, (body, expected) in cases.items():
        path = manifest.parent / f"bad-{name.replace(' ', '-')}.toml"
        path.write_text(body)
        if name == "wrong certificate":
            certs = manifest.parent / "certs"
            for ext in ("pem", "key"):     # arm is handed hand's certificate
                (certs / f"host-arm.{ext}").rename(certs / f"host-arm.{ext}.good")
                shutil.copy(certs / f"host-hand.{ext}", certs / f"host-arm.{ext}")
        try:
            before = _descendants(agents)
            proc = _run(net, path, GROW, tmp_path / name.replace(" ", "-"))
            out, err = _finish(proc, 30)
            assert proc.returncode == 2, out + err
            assert expected in err and len(err.strip().splitlines()) == 1, err
            assert _descendants(agents) == before == []
        finally:
            if name == "wrong certificate":
                for ext in ("pem", "key"):
                    (certs / f"host-arm.{ext}").unlink()
                    (certs / f"host-arm.{ext}.good").rename(certs / f"host-arm.{ext}")


def test_a_link_cut_for_3_s_ends_the_run_cleanly_and_the_host_serves_again(
        net: HostNet, deployment: tuple[Path, Agents], tmp_path: Path) -> None:
    """Issue 16: the arm host's cable out for 3 s, then back. Longer than the launcher's
    patience (1.5 s without its agent's answer) and the links' 3 s lease: the run ends
    naming the host, nothing outlives it on any host, and the host's agent, reachable
    again, runs the next run (the next test's). No `tc netem` here (docs/faults.md)."""
    from tests.faults import figure

    manifest, agents = deployment
    proc = _run(net, manifest, LONG, tmp_path / "run")
    try:
        _running(tmp_path / "run")
        remote = _descendants(agents)
        t0 = time.monotonic()
        net.link(1, up=False)
        try:
            time.sleep(3.0)
        finally:
            net.link(1, up=True)
        _finish(proc, 20)
        ended = time.monotonic() - t0
        left = _gone(remote, 5.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert not left, f"outlived the run on their hosts: {[p.cmdline() for p in left]}"
    assert proc.returncode == 1
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["failure"].startswith("host arm was lost"), summary["failure"]
    assert summary["success"] is False
    assert agents.procs[1].poll() is None, "the arm host's agent did not survive the cut"
    figure("link_cut_3s", fault="a test host's link cut for 3 s, then restored",
           detected=f"the run over {ended:.1f} s after the cut (the launcher allows an agent "
                    "1.5 s without an answer)",
           ended_s=round(ended, 2),
           outcome=f"the run ends {ended:.1f} s after the cut naming the host; nothing outlives "
                   "it on any host; the agent serves the next run",
           command="pytest tests/test_hosts_net.py -k link_cut")


def test_a_dead_host_is_named_and_ends_the_run(net: HostNet, deployment: tuple[Path, Agents],
                                               tmp_path: Path) -> None:
    """Kept last: the host it kills stays down."""
    manifest, agents = deployment
    proc = _run(net, manifest, LONG, tmp_path / "run")
    try:
        _running(tmp_path / "run")
        remote = _descendants(agents)
        t0 = time.monotonic()
        os.killpg(agents.procs[1].pid, signal.SIGKILL)     # the arm host dies, agent and all
        _finish(proc, 15)
        assert time.monotonic() - t0 < 5.0
        assert not _gone(remote, 1.0)
        summary = json.loads((tmp_path / "run" / "summary.json").read_text())
        assert summary["failure"].startswith("host arm was lost"), summary["failure"]
        assert "module 1, module 2, module 3" in summary["failure"]
    finally:
        agents.stop(1)    # the last test of the file: the arm host stays down
