"""The firmware of one segment: joint control and robot-bus I/O.

Once per control tick: read the encoder, act on the robot-bus messages
received since the last tick, move the servo setpoint towards the commanded
angle at a bounded speed and drive the motor (the drive board's servo
closes the position loop: an outer integral trim here made long chains
oscillate), and report the joint state every few ticks.
"""

from __future__ import annotations

import math
from collections import Counter

from google.protobuf.message import Message

from bus.catalogue import JOINT_COMMAND, JOINT_STATE, Topic
from bus.checks import FLOAT32_SLACK
from bus.proto import polybot_pb2 as pb
from bus.flash import FirmwareConfig
from modules.fencing import fence_problem
from modules.hardware import SegmentHardware
from bus.port import RobotBusPort



class SegmentFirmware:
    def __init__(self, config: FirmwareConfig, hw: SegmentHardware, port: RobotBusPort) -> None:
        self.config, self.hw, self.port = config, hw, port
        self.counts_per_rad = hw.joint.counts_per_rev / (2 * math.pi)
        self.epoch = 0                      # newest coordinator term seen
        self.leader: int | None = None      # its coordinator (set by the module's runtime)
        self.accepted: Counter[int] = Counter()   # joint commands acted on, by sender
        self._last_seq: dict[int, int] = {}         # newest command acted on, by sender
        self.target: float | None = None    # commanded angle, None until the first tick
        self.speed = config.default_speed_rad_s
        self.trajectory = 0.0               # the speed-limited servo setpoint
        self.last_angle: float | None = None
        self.last_time = 0.0
        self.rejected = False
        self.ticks = 0

    @property
    def angle(self) -> float:
        return self.hw.joint.read_encoder() / self.counts_per_rad

    def handle(self, topic: Topic, msg: Message) -> None:
        if topic is not JOINT_COMMAND or msg.target_module != self.config.module_id:
            return
        limit = self.config.joint_limit_rad
        problem = fence_problem(msg, self.epoch, self.leader)
        if problem:
            # Counted, but not flagged: the flag answers this term's coordinator, and a
            # deposed coordinator's or an intruder's command must leave no trace.
            self.port.refuse(topic, problem)
            return
        if msg.header.seq <= self._last_seq.get(msg.header.src, -1):
            # A sender numbers its commands; one not newer than the last acted on is a copy.
            self.port.refuse(topic, f"replay of command {msg.header.seq} from module "
                             f"{msg.header.src} (newest acted on: {self._last_seq[msg.header.src]})")
            return
        if abs(msg.angle_rad) > limit + FLOAT32_SLACK:
            self.rejected = True
            self.port.refuse(topic, f"out-of-range angle {math.degrees(msg.angle_rad):.1f} deg "
                             f"(limit {math.degrees(limit):.1f})")
            return
        self.epoch = msg.epoch
        self.accepted[msg.header.src] += 1
        self._last_seq[msg.header.src] = msg.header.seq
        self.target = max(-limit, min(limit, msg.angle_rad))
        self.speed = msg.max_speed_rad_s or self.config.default_speed_rad_s
        self.rejected = False

    def hold(self) -> None:
        """Stop where the joint is now (a new coordinator's term begins)."""
        if self.last_angle is not None:
            self.target = self.trajectory = self.angle

    def tick(self, messages: list[tuple[Topic, Message]]) -> None:
        now = self.hw.clock.now()
        angle = self.angle
        if self.last_angle is None:  # power-up: hold where the joint is
            self.target = self.trajectory = angle if self.target is None else self.target
            self.last_angle, self.last_time = angle, now
        dt = max(now - self.last_time, 1e-6)
        velocity = (angle - self.last_angle) / dt
        for topic, msg in messages:
            self.handle(topic, msg)

        assert self.target is not None
        step = self.speed * dt
        self.trajectory += max(-step, min(step, self.target - self.trajectory))
        limit = self.config.joint_limit_rad
        setpoint = max(-limit, min(limit, self.trajectory))
        self.hw.joint.drive(setpoint, self.config.torque_limit_nm)

        self.last_angle, self.last_time = angle, now
        self.ticks += 1
        if (self.ticks - 1) % max(1, self.config.state_every_ticks):
            return
        flags = 0
        if abs(angle - self.target) <= self.config.settle_band_rad:
            flags |= pb.JOINT_AT_TARGET
        if abs(velocity) > 0.01:
            flags |= pb.JOINT_MOVING
        if self.rejected:
            flags |= pb.JOINT_REJECTED_COMMAND
        self.port.send(JOINT_STATE, pb.JointState(
            angle_rad=angle, velocity_rad_s=velocity, target_rad=self.target, flags=flags),
            module=self.config.module_id)
