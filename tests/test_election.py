"""Election with fencing: the coordinator goes away, another module takes over."""

from __future__ import annotations

import math

import pytest

from bus.catalogue import JOINT_COMMAND, JOINT_STATE
from bus.proto import polybot_pb2 as pb
from coordinator.election import Election, Elector, elect
from deploy.flash import module_configs
from deploy.supervisor import Supervisor
from modules.runtime import ModuleRuntime
from physics.scenario import parse_scenario
from physics.server import PhysicsServer
from tests.conftest import local_nodes


def test_lowest_live_id_wins_and_each_election_opens_a_new_term() -> None:
    assert elect([5, 3, 9]) == Election(3, 1)
    e = Elector([1, 2, 3])
    assert e.term == Election(1, 1)
    e.token(2, False)
    assert e.tick() is None, "losing a non-coordinator changes nothing"
    e.token(1, False)
    assert e.term == Election(1, 1), "changes wait for the tick"
    assert e.tick() == Election(3, 2)
    assert e.elections == 2
    e.token(1, True)
    assert e.tick() is None, "a module coming back does not unseat the coordinator"
    assert not e.observe(Election(9, 2)), "an announcement of the same term changes nothing"
    assert e.observe(Election(1, 4)) and e.term == Election(1, 4) and e.elections == 4


def test_the_coordinator_dies_another_takes_over_and_old_commands_are_refused() -> None:
    sc = parse_scenario({
        "robot": "elect", "generation": "G2", "planar": True, "seed": 3,
        "time": {"max_duration_s": 12.0},
        "chain": [{"name": "arm", "links": ["segment"] * 3}],
        "task": {"targets_deg": {"2": 20, "3": -15}, "max_speed_deg_s": 20},
    })
    states: dict[int, pb.JointState] = {}
    with local_nodes(6, "elect") as nodes:
        sup = Supervisor(nodes[4], sc)
        nodes[5].subscribe(JOINT_STATE, lambda m, k: states.__setitem__(m.header.src, m))
        modules = {c.firmware.module_id: ModuleRuntime(nodes[c.firmware.module_id], c)
                   for c in module_configs(sc)}
        server = PhysicsServer(nodes[0], sc, "lockstep", expect_supervisor=True)

        def script(tick: int) -> None:
            nodes[5].stamp_ns = tick * server.period_ns
            if tick == 10:      # 0.2 s: the coordinator's process vanishes (SIGKILL)
                nodes[1].close()
            if tick == 100:     # a stale command from the dead term must be refused
                nodes[5].src = 1    # as the dead coordinator sent it (other ids are dropped)
                nodes[5].publish(JOINT_COMMAND, pb.JointCommand(
                    target_module=3, epoch=1, angle_rad=math.radians(45)), module=3)

        server.on_tick = script
        server.run()
    coordinator = sup.coordinator_fields()
    assert coordinator["elections"] == 2
    assert coordinator["terms"] == [{"epoch": 1, "leader": 1}, {"epoch": 2, "leader": 2}]
    assert modules[2].coordinator is not None and modules[3].coordinator is None
    assert modules[3].firmware.epoch == 2
    assert nodes[3].dropped[("joint_cmd", "stale")] == 1
    # the new term re-sent the targets, and the motion went on without module 1
    assert math.degrees(states[2].angle_rad) == pytest.approx(20, abs=1)
    assert math.degrees(states[3].angle_rad) == pytest.approx(-15, abs=1)
    assert sup.mission is not None and sup.mission.state == pb.MISSION_SUCCEEDED
    assert sup.mission.epoch == 2
