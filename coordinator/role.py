"""The coordinator role inside a module's firmware loop."""

from __future__ import annotations

from collections.abc import Callable, Iterable

from google.protobuf.message import Message

from bus.catalogue import JOINT_STATE, Topic
from coordinator.debug import DebugChannel
from coordinator.election import Election
from coordinator.memory import BusMemory
from coordinator.tasks import TASKS
from bus.flash import FirmwareConfig
from bus.port import RobotBusPort


class CoordinatorRole:
    """The task the scenario names, run by the elected module for its term."""

    def __init__(self, config: FirmwareConfig, election: Election, port: RobotBusPort,
                 memory: BusMemory | None = None,
                 live: Callable[[], Iterable[int]] | None = None,
                 debug: DebugChannel | None = None) -> None:
        self.election = election
        kind = config.task.kind
        port.listen(JOINT_STATE)
        self.task = TASKS[kind](config, election.epoch, port, memory=memory, live=live,
                                debug=debug)

    def tick(self, now: float, messages: list[tuple[Topic, Message]]) -> None:
        self.task.tick(now, messages)
