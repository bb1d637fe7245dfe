"""The docking task's safety rules, driven tick by tick without a bus."""

from __future__ import annotations

from pathlib import Path

from bus.catalogue import JOINT_COMMAND, JOINT_STATE, MISSION, PHASE
from bus.proto import polybot_pb2 as pb
from coordinator.docking import Dock
from deploy.flash import module_configs
from physics.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "g3_dock_7_1.toml"


class _Port:
    def __init__(self) -> None:
        self.sent: list[tuple[object, object]] = []

    def listen(self, *args: object) -> None:
        pass

    def send(self, topic: object, msg: object, **ids: object) -> None:
        self.sent.append((topic, msg))

    def rx_local_ns(self, msg: pb.IrSampleSet) -> int:
        return msg.header.stamp_ns


def test_a_vanished_module_stops_the_motion_first_then_fails_the_task() -> None:
    config = module_configs(load_scenario(SCENARIO))[0].firmware
    live = set(config.robot_module_ids)
    port = _Port()
    dock = Dock(config, 1, port, live=lambda: live)   # type: ignore[arg-type]
    states = [(JOINT_STATE, pb.JointState(header=pb.Header(src=m), angle_rad=0.0)) for m in live]
    dock.tick(0.0, states)
    dock.tick(0.02, [])
    assert any(t is JOINT_COMMAND for t, _ in port.sent), "long range has started moving"
    live.discard(7)                                   # the moving chain's tip module dies
    before = len(port.sent)
    dock.tick(0.04, [])
    after = port.sent[before:]
    kinds = [t for t, _ in after]
    holds = [m for t, m in after if t is JOINT_COMMAND]
    assert kinds[:len(holds)] == [JOINT_COMMAND] * len(holds), "the holds go out first"
    assert {m.target_module for m in holds} == live and all(m.angle_rad == 0.0 for m in holds)
    assert kinds[len(holds):] == [PHASE, MISSION]
    assert dock.state == pb.MISSION_FAILED and after[-1][1].reason == pb.REASON_MODULE_LOST
    dock.tick(0.06, [])
    assert len(port.sent) == before + len(after), "a failed task sends nothing more"
