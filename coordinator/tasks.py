"""Tasks the coordinator can run, chosen by the scenario's ``[task] kind``."""

from __future__ import annotations

import math
from typing import Any

from google.protobuf.message import Message

from bus.catalogue import JOINT_COMMAND, JOINT_STATE, MISSION, PHASE, Topic
from bus.proto import polybot_pb2 as pb
from coordinator.kinematics import (DHChain, mated_pose, nearest_orientation, solve_ik,
                                    transform)
from modules.config import FirmwareConfig
from modules.robot_bus import RobotBusPort

STATUS_PERIOD_S = 1.0
SETTLE_S = 0.3           # every joint must stay at target this long
STALL_S = 10.0           # no joint came closer for this long: the task failed


class ScriptedMotion:
    """Command every listed joint to its target; succeed when all have settled there."""

    def __init__(self, task: dict[str, Any], epoch: int, port: RobotBusPort) -> None:
        self.targets = {int(k): math.radians(v) for k, v in task.get("targets_deg", {}).items()}
        self.tolerance = math.radians(task.get("tolerance_deg", 1.0)) / 2
        self.speed = math.radians(task.get("max_speed_deg_s", 45.0))
        self.epoch, self.port = epoch, port
        self.state = pb.MISSION_RUNNING
        self.sent = False
        self.angles: dict[int, float] = {}
        self.settled_since: float | None = None
        self.best_error = math.inf
        self.best_time = 0.0
        self.last_status = -math.inf

    def _publish(self, now: float, detail: int) -> None:
        self.port.send(MISSION, pb.MissionStatus(epoch=self.epoch, state=self.state, detail=detail))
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
            self._publish(now, at_target)


# The middle of the band where the IR sees the other plate, where long range
# aims (paper III-A): G2 20-50 mm (blind below 20 mm, III-D), G3 10-50 mm
# (IV-B; the paper's G3 long range stopped about 30 mm apart).
APPROACH_GAP_M = {"G2": 0.035, "G3": 0.030}


class Dock:
    """Dock the chain tip of one module on the chain tip of another, phase by phase.

    Long range (paper III-A): the kinematic model of both chains is built
    from the robot's configuration and the sensed joint angles, the goal is
    the mated pose of the target face backed off to the middle of the IR's
    acquisition band, and inverse kinematics (Newton/SVD) gives the joint
    angles, which the modules are commanded to. Later phases: issue 4.
    """

    def __init__(self, config: FirmwareConfig, epoch: int, port: RobotBusPort) -> None:
        task = config.task
        self.config, self.epoch, self.port = config, epoch, port
        self.moving, self.target = int(task["moving"]), int(task["target"])
        self.planar = bool(task.get("planar", False))
        self.gap = task.get("approach_gap_mm", 0.0) / 1000 or APPROACH_GAP_M[config.generation]
        self.task = task
        self.chains = {end: self._chain_of(end) for end in (self.moving, self.target)}
        self.angles: dict[int, float] = {}
        self.motion: ScriptedMotion | None = None
        self.failed = False
        self.ended = False
        self.last_status = -math.inf

    def _chain_of(self, tip: int) -> DHChain:
        cfg = next(c for c in self.config.chains
                   if c["links"][-1][0] == "segment" and c["links"][-1][1] == tip)
        base = transform(cfg["base_position_m"], [math.radians(v) for v in cfg["base_rpy_deg"]])
        return DHChain.from_topology([tuple(link) for link in cfg["links"]],
                                     self.config.module_length_m, base,
                                     self.config.joint_limit_rad)

    @property
    def state(self) -> int:
        if self.failed:
            return pb.MISSION_FAILED
        return self.motion.state if self.motion is not None else pb.MISSION_RUNNING

    def _phase(self, event: int, ok: bool = False, reason: int = 0) -> None:
        self.port.send(PHASE, pb.PhaseReport(epoch=self.epoch, phase=pb.LONG_RANGE, event=event,
                                             ok=ok, reason=reason))

    def _plan(self) -> dict[int, float] | None:
        mover, target = self.chains[self.moving], self.chains[self.target]
        theta_m = [self.angles[m] for m in mover.module_ids]
        theta_t = [self.angles[m] for m in target.module_ids]
        t_target = target.fk(theta_t)
        k = nearest_orientation(mover.fk(theta_m), t_target)
        goal = mated_pose(t_target, k, self.gap)
        result = solve_ik(mover, goal, theta_m, mode="planar" if self.planar else "pose")
        if not result.converged:
            return None
        return dict(zip(mover.module_ids, (float(t) for t in result.theta)))

    def tick(self, now: float, messages: list[tuple[Topic, Message]]) -> None:
        for topic, msg in messages:
            if topic is JOINT_STATE:
                self.angles[msg.header.src] = msg.angle_rad
        if self.failed or self.ended:
            return
        if self.motion is None:
            needed = set(self.chains[self.moving].module_ids) | set(self.chains[self.target].module_ids)
            if not needed <= set(self.angles):
                return   # the first joint states are still on their way
            self._phase(pb.PHASE_STARTED)
            targets = self._plan()
            if targets is None:
                self.failed = True
                self._phase(pb.PHASE_ENDED, ok=False, reason=1)
                self.port.send(MISSION, pb.MissionStatus(epoch=self.epoch,
                                                         state=pb.MISSION_FAILED, detail=1))
                return
            self.motion = ScriptedMotion(
                {"targets_deg": {m: math.degrees(a) for m, a in targets.items()},
                 "tolerance_deg": self.task.get("tolerance_deg", 1.0),
                 "max_speed_deg_s": self.task.get("max_speed_deg_s", 45.0)},
                self.epoch, self.port)
        if self.motion.state == pb.MISSION_RUNNING:
            # long range is the only phase yet: its end is the mission's
            self.motion.angles.update(self.angles)
            self.motion.tick(now, [])
        if self.motion.state != pb.MISSION_RUNNING and not self.ended:
            self.ended = True
            self._phase(pb.PHASE_ENDED, ok=self.motion.state == pb.MISSION_SUCCEEDED)


def _scripted(config: FirmwareConfig, epoch: int, port: RobotBusPort) -> ScriptedMotion:
    return ScriptedMotion(config.task, epoch, port)


TASKS = {"scripted_motion": _scripted, "dock": Dock}
