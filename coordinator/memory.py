"""What a module remembers of the robot bus, so that it can take over as coordinator.

Nothing may live only in the coordinator's memory (a SIGKILL loses it). Every
module listens to the joint states, latch reports, phase reports and topology
changes on the bus (``REMEMBERED``), as any CAN node could, from its start: the
coordinator and the next in line may die in a row, and whoever the election
picks then needs the angles of modules that died before it was next. When it is
elected, its new coordinator role starts from that memory and from the sensors.
A dead module's last reported angle is where its brake holds it.
"""

from __future__ import annotations

from google.protobuf.message import Message

from bus.catalogue import JOINT_STATE, LATCH_REPORT, PHASE, TOPOLOGY, Topic
from bus.proto import polybot_pb2 as pb

REMEMBERED: tuple[Topic, ...] = (JOINT_STATE, LATCH_REPORT, PHASE, TOPOLOGY)


class BusMemory:
    """The last joint angle, latch state and phase report seen, and every topology change."""

    def __init__(self) -> None:
        self.angles: dict[int, float] = {}
        self.latches: dict[tuple[int, int], int] = {}
        self.phase: pb.PhaseReport | None = None
        self.topology_changes: list[pb.TopologyChange] = []

    def observe(self, messages: list[tuple[Topic, Message]]) -> None:
        for topic, msg in messages:
            if topic is JOINT_STATE:
                self.angles[msg.header.src] = msg.angle_rad
            elif topic is LATCH_REPORT:
                self.latches[(msg.header.src, msg.face)] = msg.state
            elif topic is PHASE:
                self.phase = msg
            elif topic is TOPOLOGY:
                self.topology_changes.append(msg)

    def resume_phase(self) -> int | None:
        """The docking phase the robot was in (None: it had not started, or it ended)."""
        if self.phase is None:
            return None
        if self.phase.event == pb.PHASE_ENDED:
            return self.phase.phase + 1 if self.phase.ok else None
        return self.phase.phase
