"""The coordinator role inside a module's firmware loop."""

from __future__ import annotations

from google.protobuf.message import Message

from bus.catalogue import JOINT_STATE, Topic
from coordinator.election import Election
from coordinator.tasks import TASKS
from modules.config import FirmwareConfig
from modules.robot_bus import RobotBusPort


class CoordinatorRole:
    def __init__(self, config: FirmwareConfig, election: Election, port: RobotBusPort) -> None:
        self.election = election
        kind = config.task.get("kind", "scripted_motion")
        self.task = TASKS[kind](config, election.epoch, port)
        port.listen(JOINT_STATE)

    def tick(self, now: float, messages: list[tuple[Topic, Message]]) -> None:
        self.task.tick(now, messages)
