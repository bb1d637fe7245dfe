"""Topology from face-to-face IR reports: G3 faces name their neighbours, the chains follow."""

from __future__ import annotations

import pytest

from bus.catalogue import FACE_CONTACT
from coordinator.topology import Contact, Topology
from deploy.flash import module_configs
from modules.runtime import ModuleRuntime
from physics.scenario import parse_scenario
from physics.server import PhysicsServer
from tests.conftest import local_nodes


def contacts_of(chain_alphas: list[int]) -> list[Contact]:
    """Both faces' reports for a chain of segments 1..n with the given connection twists."""
    out = []
    for i, alpha in enumerate(chain_alphas, start=1):
        k = alpha // 90
        out += [Contact((i, 1), (i + 1, 0), k), Contact((i + 1, 0), (i, 1), k)]
    return out


def test_chains_follow_confirmed_reports() -> None:
    topo = Topology(range(1, 5))
    for c in contacts_of([0, 90, 270]):
        topo.report(c)
    assert topo.chain_from(1) == [("segment", 1, 0), ("segment", 2, 0), ("segment", 3, 90),
                                  ("segment", 4, 270)]
    assert len(topo.connections()) == 3
    assert topo.components() == [{1, 2, 3, 4}]


def test_one_sided_or_disagreeing_reports_are_not_connections() -> None:
    topo = Topology([1, 2, 3])
    topo.report(Contact((1, 1), (2, 0), 0))
    assert topo.connections() == [] and topo.chain_from(1) == [("segment", 1, 0)]
    assert len(topo.connections(confirmed_only=False)) == 1
    topo.report(Contact((2, 0), (1, 1), 1))          # the other face sees another orientation
    assert topo.connections() == []
    topo.report(Contact((2, 0), (1, 1), 0))
    assert topo.chain_from(1) == [("segment", 1, 0), ("segment", 2, 0)]


def test_a_release_that_splits_the_robot_is_detected() -> None:
    topo = Topology([1, 2, 3])
    for c in contacts_of([0, 0]):
        topo.report(c)
    assert topo.would_split((1, 1))
    # close the loop: 3's plate B latched to 1's plate A
    topo.report(Contact((3, 1), (1, 0), 0))
    topo.report(Contact((1, 0), (3, 1), 0))
    assert not topo.would_split((1, 1)), "in a loop, one release keeps the robot whole"
    topo.forget((1, 1))
    topo.forget((2, 0))
    assert topo.components() == [{1, 2, 3}]


@pytest.mark.parametrize("alphas", [[0, 0], [90, 180], [270, 90]])
def test_firmware_reports_give_the_scenario_chain_back(alphas: list[int]) -> None:
    """Real G3 firmware and the physics server's face-to-face IR: discovery finds the chain."""
    sc = parse_scenario({"robot": "topo", "generation": "G3", "seed": 1,
                         "time": {"max_duration_s": 1.5},
                         "chain": [{"name": "c", "links": ["segment"] * 3, "alpha_deg": alphas}]})
    topo = Topology()
    with local_nodes(5, "topo") as nodes:
        nodes[4].subscribe(FACE_CONTACT, lambda m, k: topo.report(Contact(
            (m.header.src, m.face), (m.peer_module, m.peer_face), m.orientation)))
        for c in module_configs(sc):
            ModuleRuntime(nodes[c.firmware.module_id], c)
        PhysicsServer(nodes[0], sc, "lockstep").run()
    assert topo.chain_from(1) == [("segment", 1, 0), ("segment", 2, alphas[0]),
                                  ("segment", 3, alphas[1])]


G3_SNAKE = {"robot": "snake", "generation": "G3", "seed": 2, "time": {"max_duration_s": 5.0},
            "chain": [{"name": "s", "links": ["segment"] * 4, "alpha_deg": [90, 0, 270]}],
            "task": {"targets_deg": {"2": 10}}}


def test_the_summary_reports_the_discovered_topology_against_the_truth(tmp_path) -> None:
    from deploy.local_run import run_local

    summary = run_local(parse_scenario(G3_SNAKE), "lockstep", tmp_path / "run").summary
    topo = summary["topology"]
    assert topo["source"] == "face_contacts" and topo["matches_truth"] is True
    assert topo["chains"] == [[["segment", 1, 0], ["segment", 2, 90], ["segment", 3, 0],
                               ["segment", 4, 270]]]
    assert len(topo["connections"]) == 3


def test_a_wrong_report_does_not_match_the_truth() -> None:
    from deploy.supervisor import Supervisor

    with local_nodes(1, "snake") as nodes:
        sup = Supervisor(nodes[0], parse_scenario(G3_SNAKE))
        for c in contacts_of([90, 0, 90]):          # the last twist is really 270
            sup.topology.report(c)
        assert sup.topology_fields()["matches_truth"] is False
        for c in contacts_of([90, 0, 270]):
            sup.topology.report(c)
        assert sup.topology_fields()["matches_truth"] is True


def test_a_g2_robot_is_its_configuration_changed_by_what_its_coordinator_joined() -> None:
    from bus.proto import polybot_pb2 as pb
    from deploy.supervisor import Supervisor
    from physics.scenario import load_scenario
    from tests.conftest import SCENARIOS

    dock = dict(module_a=6, face_a=1, module_b=7, face_b=1, orientation=0)
    with local_nodes(1, "grow") as nodes:
        sup = Supervisor(nodes[0], load_scenario(SCENARIOS / "g2_grow_arm.toml"))
        fields = sup.topology_fields()
        assert fields["source"] == "configuration_and_coordinator"
        assert [c["face"] for c in fields["connections"]] == [[m, 1] for m in range(1, 6)]
        assert fields["matches_truth"] is True
        # The coordinator says it docked 6 to 7, and the ground truth agrees.
        sup.changes.append(pb.TopologyChange(epoch=1, joined=True, **dock))
        sup.last_truth = pb.Truth(connections=[pb.Connection(held=True, **dock)])
        fields = sup.topology_fields()
        assert {"face": [6, 1], "peer": [7, 1], "orientation": 0} in fields["connections"]
        assert fields["chains"][0][-1] == ["segment", 6, 0] and fields["matches_truth"] is True
        # A plate let go of its frame is no change to the robot's topology.
        sup.changes.append(pb.TopologyChange(epoch=1, module_a=7, face_a=0, joined=False))
        assert sup.topology_fields()["matches_truth"] is True
        # Undocked by the coordinator, but the truth still has the plates latched.
        sup.changes.append(pb.TopologyChange(epoch=1, joined=False, **dock))
        assert sup.topology_fields()["matches_truth"] is False


def test_a_topology_change_joins_both_faces_and_a_release_forgets_both() -> None:
    from bus.proto import polybot_pb2 as pb

    topo = Topology(range(1, 4))
    topo.apply(pb.TopologyChange(module_a=1, face_a=1, module_b=3, face_b=0, orientation=2,
                                 joined=True))
    assert topo.connections() == [Contact((1, 1), (3, 0), 2)]
    assert topo.neighbour((3, 0)) == Contact((3, 0), (1, 1), 2)
    topo.apply(pb.TopologyChange(module_a=3, face_a=0, module_b=1, face_b=1, joined=False))
    assert topo.connections() == [] and topo.neighbour((1, 1)) is None
