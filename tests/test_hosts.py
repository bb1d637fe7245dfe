"""Hosts manifests, certificates, access control and the agent protocol, without a network."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bus.catalogue import DRIVE, JOINT_COMMAND, SENSES, SIM_CONTROL, SIM_STATUS, TOPICS, TRUTH, Plane
from bus.errors import PolybotError
from bus.transport import keyexpr_matches
from deploy.hosts import certs, protocol
from deploy.hosts.access import PUB, agent_access_control, hub_access_control, role_rights
from deploy.hosts.agent import Agent
from deploy.hosts.manifest import HostsError, parse_endpoint, parse_manifest
from deploy.hosts.placement import place, process_specs
from deploy.processes import ProcessSpec
from physics.scenario import load_scenario
from tests.conftest import SCENARIOS, run_polybot

GROW = str(SCENARIOS / "g2_grow_arm.toml")
ROBOT = "grow"

GOOD = {
    "hosts": {"base": {}, "arm": {"router": "tls/10.0.0.2:7447"}},
    "place": {"supervisor": "base", "physics": "base", "recorder": "base",
              "modules": {"arm": [1, 2, 3], "base": [4, 5, 6, 7]}},
    "security": {"certs": "certs"},
}


def _with(**changes) -> dict:
    raw = json.loads(json.dumps(GOOD))
    for path, value in changes.items():
        *parents, last = path.split("__")
        table = raw
        for p in parents:
            table = table[p]
        if value is None:
            del table[last]
        else:
            table[last] = value
    return raw


def test_a_manifest_places_every_process() -> None:
    m = parse_manifest(GOOD, "hosts.toml")
    assert m.secure and m.certs == Path("certs")
    assert [h.name for h in m.agents] == ["arm"]
    assert str(m.hosts["arm"].router) == "tls/10.0.0.2:7447"
    placement = place(process_specs(load_scenario(GROW), "lockstep", True, GROW), m)
    on = {h: sorted((s.role, s.module_id or 0) for s in placement.on(h)) for h in placement.hosts}
    assert on["arm"] == [("module", 1), ("module", 2), ("module", 3)]
    assert ("physics", 0) in on["base"] and ("recorder", 0) in on["base"]


@pytest.mark.parametrize("raw,expected", [
    (_with(place__coordinator="base"), "place.coordinator: unknown key"),
    (_with(place__physics="moon"), "place.physics: unknown host 'moon'"),
    (_with(place__modules={"moon": [1]}), "place.modules.moon: unknown host 'moon'"),
    (_with(place__modules={"arm": [1, 2], "base": [2, 3, 4, 5, 6, 7]}),
     "module 2 is placed twice (on arm and base)"),
    (_with(hosts__arm={}), "hosts.arm.router: missing"),
    (_with(hosts__arm={"router": "tcp/10.0.0.2:7447"}), "tcp/ but the manifest has [security]"),
    (_with(security=None), "tls/ but the manifest has no [security]"),
    (_with(hosts__arm={"router": "tls/0.0.0.0:7447"}), "listening on every interface is refused"),
    (_with(hosts__arm={"router": "10.0.0.2:7447"}), "not tcp/ADDRESS:PORT"),
    (_with(place__supervisor=None), "place.supervisor: missing"),
    ({"hosts": {}}, "hosts: no hosts"),
    (_with(extra={}), "extra: unknown table"),
])
def test_a_bad_manifest_says_what_and_where(raw: dict, expected: str) -> None:
    with pytest.raises(HostsError) as err:
        parse_manifest(raw, "hosts.toml")
    assert expected in str(err.value) and str(err.value).startswith("hosts.toml: ")
    assert "\n" not in str(err.value)


def test_every_module_is_placed_once_and_only_the_scenarios() -> None:
    specs = process_specs(load_scenario(GROW), "lockstep", True, GROW)
    with pytest.raises(HostsError, match="module 7 is placed nowhere"):
        place(specs, parse_manifest(_with(place__modules={"arm": [1, 2, 3, 4, 5, 6]})))
    with pytest.raises(HostsError, match="module 9 is not in the scenario"):
        place(specs, parse_manifest(_with(place__modules={"arm": [1, 2, 3, 4, 5, 6, 7, 9]})))


def test_a_bad_manifest_on_the_command_line_is_one_line_and_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "hosts.toml"
    bad.write_text('[hosts.base]\n[place]\nsupervisor = "base"\nmodules = { base = [1, 1] }\n')
    done = run_polybot("run", GROW, "--hosts", str(bad), "--out", str(tmp_path / "run"))
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "module 1 is placed twice" in done.stderr
    assert not (tmp_path / "run" / "logs").exists(), "nothing started"


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("certs")
    certs.make_all(out, {"base": None, "arm": "10.0.0.2"}, [1, 2], days=2)
    return out


def test_certificates_name_their_identity_and_their_host(made: Path) -> None:
    info = certs.check_host(made, "arm", "10.0.0.2")
    assert info.common_name == "host-arm" and "127.0.0.1" in info.addresses
    assert certs.check_signed(made, "module-1").common_name == "module-1"
    assert {p.name for p in made.glob("*.pem")} >= {"ca.pem", "supervisor.pem", "physics.pem",
                                                   "recorder.pem", "host-base.pem"}
    assert (made / "module-2.key").stat().st_mode & 0o077 == 0, "keys are private"


def test_a_certificate_that_does_not_match_its_host_is_refused(made: Path, tmp_path: Path) -> None:
    with pytest.raises(certs.CertError, match="does not match host arm: it is for .*not 10.0.0.3"):
        certs.check_host(made, "arm", "10.0.0.3")
    other = tmp_path / "other"
    certs.make_all(other, {"arm": "10.0.0.2"}, [], days=2)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for f in ("ca.pem", "ca.key"):
        (mixed / f).write_bytes((made / f).read_bytes())
    for f in ("host-arm.pem", "host-arm.key"):
        (mixed / f).write_bytes((other / f).read_bytes())
    with pytest.raises(certs.CertError, match="not signed by"):
        certs.check_host(mixed, "arm", "10.0.0.2")
    with pytest.raises(certs.CertError, match="no such certificate"):
        certs.check_host(made, "hand", "10.0.0.4")


def test_an_agent_with_another_hosts_certificate_does_not_start(made: Path) -> None:
    done = run_polybot("agent", "--name", "arm", "--listen", "tls/10.0.0.9:7447", "--certs",
                       str(made), timeout=30)
    assert done.returncode == 2 and done.stderr.strip().count("\n") == 0
    assert "does not match host arm" in done.stderr and "not 10.0.0.9" in done.stderr
    done = run_polybot("agent", "--name", "arm", "--listen", "tls/10.0.0.2:7447", timeout=30)
    assert done.returncode == 2 and "tls/ needs --certs" in done.stderr


def _may_publish(identity: str, key: str) -> bool:
    grants = role_rights(identity, ROBOT).grants
    return any(keyexpr_matches(k, key) for k in grants.get((PUB, "ingress"), []))


def test_a_module_publishes_only_its_own_keys() -> None:
    for topic in TOPICS:
        for sender in (3, 5):
            key = topic.key(ROBOT, src=sender, module=5)
            own = topic.plane in (Plane.BUS, Plane.DEBUG) and sender == 3   # debug: its own too
            assert _may_publish("module-3", key) == own, key
    assert _may_publish("module-3", DRIVE.key(ROBOT, module=3))
    assert not _may_publish("module-3", DRIVE.key(ROBOT, module=5))
    assert not _may_publish("module-3", JOINT_COMMAND.key(ROBOT, src=1, module=5))


def test_only_physics_publishes_sense_and_truth_and_only_the_supervisor_sim_control() -> None:
    identities = ["physics", "supervisor", "recorder"] + [f"module-{m}" for m in (1, 2, 7)]
    for key, owner in ((SENSES.key(ROBOT), "physics"), (TRUTH.key(ROBOT), "physics"),
                       (SIM_STATUS.key(ROBOT), "physics"), (SIM_CONTROL.key(ROBOT), "supervisor")):
        assert [i for i in identities if _may_publish(i, key)] == [owner], key


def test_no_module_may_hear_ground_truth() -> None:
    grants = role_rights("module-1", ROBOT).grants
    heard = [k for (m, flow), keys in grants.items() if flow == "egress" and "put" in m
             for k in keys]
    assert not any(keyexpr_matches(k, TRUTH.key(ROBOT)) for k in heard)


def test_access_control_documents_are_default_deny_and_consistent() -> None:
    m = parse_manifest(GOOD)
    placement = place(process_specs(load_scenario(GROW), "lockstep", True, GROW), m)
    for doc in (hub_access_control(placement, ROBOT, ["arm"]),
                agent_access_control("arm", ["host-base", "host-arm", "module-1", "physics"])):
        assert doc["enabled"] is True and doc["default_permission"] == "deny"
        rules = {r["id"] for r in doc["rules"]}
        subjects = {s["id"] for s in doc["subjects"]}
        for policy in doc["policies"]:
            assert set(policy["rules"]) <= rules and set(policy["subjects"]) <= subjects
        assert all(r["permission"] == "allow" for r in doc["rules"])


def test_the_protocol_takes_exactly_its_fields() -> None:
    spec = ProcessSpec("module", ROBOT, 3, files={"flash/module-3.json": "{}"})
    req = protocol.StartRequest("run-1", spec)
    assert protocol.decode(protocol.StartRequest, protocol.encode(req)) == req
    with pytest.raises(protocol.ProtocolError, match="expected the fields"):
        protocol.decode(protocol.RunRequest, b'{"run_id": "x", "extra": 1}')
    with pytest.raises(protocol.ProtocolError, match="not JSON"):
        protocol.decode(protocol.RunRequest, b"\xff")
    with pytest.raises(PolybotError, match="not a path inside the run folder"):
        ProcessSpec("module", ROBOT, 3, files={"../../etc/passwd": ""})
    with pytest.raises(PolybotError, match="unknown process role"):
        ProcessSpec("shell", ROBOT)


def test_an_agent_serves_only_files_of_its_runs(tmp_path: Path) -> None:
    agent = Agent("arm", parse_endpoint("tcp/127.0.0.1:7447"), tmp_path)
    run = agent._run("r1", create=True)
    (run.folder / "logs").mkdir(parents=True)
    (run.folder / "logs" / "module-1.log").write_text("hello")
    assert agent._fetch(protocol.encode(protocol.FetchRequest("r1", "logs/module-1.log"))) == b"hello"
    for path in ("../secret", "/etc/passwd", "logs/none.log"):
        with pytest.raises(PolybotError):
            agent._fetch(protocol.encode(protocol.FetchRequest("r1", path)))
    with pytest.raises(PolybotError, match="no run"):
        agent._status(protocol.encode(protocol.RunRequest("r2")))
    with pytest.raises(protocol.ProtocolError, match="run id"):
        agent._status(protocol.encode(protocol.RunRequest("../x")))
    with pytest.raises(PolybotError, match="every interface"):
        parse_endpoint("tcp/0.0.0.0:7447")
