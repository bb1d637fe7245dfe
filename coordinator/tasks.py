"""Tasks the coordinator can run, chosen by the scenario's ``[task] kind``."""

from __future__ import annotations

import math
from typing import Any

from google.protobuf.message import Message

from bus.catalogue import JOINT_COMMAND, JOINT_STATE, MISSION, Topic
from bus.proto import polybot_pb2 as pb
from coordinator.docking import Cycle, Dock
from bus.flash import FirmwareConfig, Task
from bus.port import RobotBusPort

STATUS_PERIOD_S = 1.0
SETTLE_S = 0.3           # every joint must stay at target this long
STALL_S = 10.0           # no joint came closer for this long: the task failed


class ScriptedMotion:
    """Command every listed joint to its target; succeed when all have settled there."""

    def __init__(self, task: Task, epoch: int, port: RobotBusPort) -> None:
        self.targets = {m: math.radians(v) for m, v in task.targets_deg.items()}
        self.tolerance = math.radians(task.tolerance_deg) / 2
        self.speed = task.max_speed_rad_s
        self.epoch, self.port = epoch, port
        self.state = pb.MISSION_RUNNING
        self.sent = False
        self.angles: dict[int, float] = {}
        self.settled_since: float | None = None
        self.best_error = math.inf
        self.best_time = 0.0
        self.last_status = -math.inf

    def _publish(self, now: float, detail: int, worst: float) -> None:
        # Running or failed, the figure is the worst joint's error against the tolerance.
        why = ({} if self.state == pb.MISSION_SUCCEEDED else
               {"reason": pb.REASON_JOINTS_STALLED, "value": math.degrees(min(worst, math.pi)),
                "limit": math.degrees(self.tolerance)})
        self.port.send(MISSION, pb.MissionStatus(epoch=self.epoch, state=self.state, detail=detail,
                                                 **why))
        self.last_status = now

    def tick(self, now: float, messages: list[tuple[Topic, Message]]) -> None:
        if self.state != pb.MISSION_RUNNING:
            return
        for topic, msg in messages:
            if topic is JOINT_STATE:
                self.angles[msg.header.src] = msg.angle_rad
        if not self.sent:
            for module, angle in sorted(self.targets.items()):
                self.port.send(JOINT_COMMAND, pb.JointCommand(
                    target_module=module, epoch=self.epoch, angle_rad=angle,
                    max_speed_rad_s=self.speed), module=module)
            self.sent, self.best_time = True, now
        errors = [abs(self.angles[m] - a) if m in self.angles else math.inf
                  for m, a in self.targets.items()]
        at_target = sum(e <= self.tolerance for e in errors)
        worst = max(errors, default=0.0)
        if worst < self.best_error - 1e-4:
            self.best_error, self.best_time = worst, now
        if at_target < len(errors):
            self.settled_since = None
        elif self.settled_since is None:
            self.settled_since = now
        if self.settled_since is not None and now - self.settled_since >= SETTLE_S:
            self.state = pb.MISSION_SUCCEEDED
        elif now - self.best_time > STALL_S:
            self.state = pb.MISSION_FAILED
        if self.state != pb.MISSION_RUNNING or now - self.last_status >= STATUS_PERIOD_S:
            self._publish(now, at_target, worst)


def _scripted(config: FirmwareConfig, epoch: int, port: RobotBusPort,
              **_: Any) -> ScriptedMotion:
    return ScriptedMotion(config.task, epoch, port)


TASKS = {"scripted_motion": _scripted, "dock": Dock, "cycle": Cycle}
