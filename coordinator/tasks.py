"""Tasks the coordinator can run, chosen by the scenario's ``[task] kind``."""

from __future__ import annotations

import math
from typing import Any

from google.protobuf.message import Message

from bus.catalogue import (IR_SAMPLES, JOINT_COMMAND, JOINT_STATE, MISSION, PHASE, SLOT_ASSIGN,
                           SLOT_SYNC, Topic)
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

    def __init__(self, task: dict[str, Any], epoch: int, port: RobotBusPort,
                 report: bool = True) -> None:
        self.report = report   # False: part of a bigger task, which reports the mission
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
        if self.report and (self.state != pb.MISSION_RUNNING
                            or now - self.last_status >= STATUS_PERIOD_S):
            self._publish(now, at_target)


# The middle of the band where the IR sees the other plate, where long range
# aims (paper III-A): G2 20-50 mm (blind below 20 mm, III-D), G3 10-50 mm
# (IV-B; the paper's G3 long range stopped about 30 mm apart).
APPROACH_GAP_M = {"G2": 0.035, "G3": 0.030}
SLOT_US = 8000           # one face's emitter slot: four 2 ms sub-slots
SYNC_PERIOD_S = 1.0      # re-sync often: clocks 100 ppm apart drift 0.1 ms a second
IR_SEEN_COUNTS = 20      # a reading this far above ambient: the faces see each other
ACQUIRE_S = 2.0          # long range fails if the IR sees nothing for this long


class Dock:
    """Dock the chain tip of one module on the chain tip of another, phase by phase.

    Long range (paper III-A): the kinematic model of both chains is built
    from the robot's configuration and the sensed joint angles, the goal is
    the mated pose of the target face backed off to the middle of the IR's
    acquisition band, and inverse kinematics (Newton/SVD) gives the joint
    angles, which the modules are commanded to. Then the two docking faces
    get emitter slots (re-synced every second) and long range ends when each
    face's IR sees the other. Later phases: issue 4.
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
        self.acquiring_since: float | None = None
        self.cycle_start: float | None = None
        self.last_sync = -math.inf
        self.seen: set[int] = set()
        port.listen(IR_SAMPLES)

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
        return pb.MISSION_SUCCEEDED if self.ended else pb.MISSION_RUNNING

    def _mission(self, now: float, state: int, detail: int = 0) -> None:
        self.port.send(MISSION, pb.MissionStatus(epoch=self.epoch, state=state, detail=detail))
        self.last_status = now

    def _fail(self, now: float, reason: int) -> None:
        self.failed = True
        self._phase(pb.PHASE_ENDED, ok=False, reason=reason)
        self._mission(now, pb.MISSION_FAILED, reason)

    def _start_ir(self, now: float) -> None:
        """Give the two docking faces a slot each (paper III-B: "slot one or two")."""
        for slot, module in enumerate((self.moving, self.target)):
            self.port.send(SLOT_ASSIGN, pb.SlotAssign(
                epoch=self.epoch, target_module=module, face=1, slot=slot, n_slots=2,
                slot_us=SLOT_US), module=module)
        self.cycle_start = now

    def _sync(self, now: float) -> None:
        """Our cycle's phase now; every module aligns to it on reception."""
        assert self.cycle_start is not None
        cycle_us = 2 * SLOT_US
        phase_us = int(round((now - self.cycle_start) * 1e6)) % cycle_us
        self.port.send(SLOT_SYNC, pb.SlotSync(epoch=self.epoch, phase_us=phase_us))
        self.last_sync = now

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
            elif topic is IR_SAMPLES and not msg.overlap and max(msg.values, default=0) >= \
                    IR_SEEN_COUNTS and msg.header.src in (self.moving, self.target):
                self.seen.add(msg.header.src)
        if self.failed or self.ended:
            return
        if self.cycle_start is not None and now - self.last_sync >= SYNC_PERIOD_S:
            self._sync(now)
        if now - self.last_status >= STATUS_PERIOD_S:
            self._mission(now, pb.MISSION_RUNNING, len(self.seen))
        if self.motion is None:
            needed = set(self.chains[self.moving].module_ids) | set(self.chains[self.target].module_ids)
            if not needed <= set(self.angles):
                return   # the first joint states are still on their way
            self._phase(pb.PHASE_STARTED)
            targets = self._plan()
            if targets is None:
                self._fail(now, 1)   # IK found no way to the goal
                return
            self.motion = ScriptedMotion(
                {"targets_deg": {m: math.degrees(a) for m, a in targets.items()},
                 "tolerance_deg": self.task.get("tolerance_deg", 1.0),
                 "max_speed_deg_s": self.task.get("max_speed_deg_s", 45.0)},
                self.epoch, self.port, report=False)
            self._start_ir(now)
        if self.motion.state == pb.MISSION_RUNNING:
            self.motion.angles.update(self.angles)
            self.motion.tick(now, [])
            if self.motion.state == pb.MISSION_FAILED:
                self._fail(now, 2)   # the joints stalled on the way
            return
        # Long range ends when the IR of both faces sees the other (paper III:
        # "close enough that the IR sensors ... can sense the opposing module").
        if self.acquiring_since is None:
            self.acquiring_since = now
            self.seen.clear()   # what the faces see now, not on the way
        if self.seen >= {self.moving, self.target}:
            self.ended = True
            self._phase(pb.PHASE_ENDED, ok=True)
            self._mission(now, pb.MISSION_SUCCEEDED, len(self.seen))
        elif now - self.acquiring_since > ACQUIRE_S:
            self._fail(now, 3)       # IR sees nothing: a spiral search would start here


def _scripted(config: FirmwareConfig, epoch: int, port: RobotBusPort) -> ScriptedMotion:
    return ScriptedMotion(config.task, epoch, port)


TASKS = {"scripted_motion": _scripted, "dock": Dock}
