"""What every docking phase shares: the task, the kinematic model, what was sensed, the bus.

One :class:`DockContext` per coordinator term. It takes each tick's robot-bus
messages in (:meth:`DockContext.observe`: joint states, IR sample sets, latch
reports, face contacts) and is the phases' only way out to the bus: joint and
latch commands, phase reports, the mission status, topology changes, and the
debug channel.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import numpy as np

from bus.catalogue import (FACE_CONTACT, IR_SAMPLES, JOINT_COMMAND, JOINT_STATE, LATCH_COMMAND,
                           LATCH_REPORT, MISSION, PHASE, TOPOLOGY)
from bus.flash import Face, FirmwareConfig
from bus.port import RobotBusPort
from bus.proto import polybot_pb2 as pb
from coordinator.debug import DebugChannel
from coordinator.kinematics import DHChain
from coordinator.docking.ir_link import IrLink
from coordinator.docking.phase import Failed, Tick
from coordinator.docking.profile import profile_for
from coordinator.docking.robot_model import RobotModel
from coordinator.memory import BusMemory
from coordinator.topology import Topology
from physics.parts.datasheet import datasheet


class DockContext:
    """The docking's shared state and its bus output (see the module doc)."""

    def __init__(self, config: FirmwareConfig, epoch: int, port: RobotBusPort,
                 memory: BusMemory | None = None,
                 live: Callable[[], Iterable[int]] | None = None,
                 debug: DebugChannel | None = None) -> None:
        task = config.task
        self.debug = debug or DebugChannel()
        self.debug.epoch = epoch
        self.config, self.epoch, self.port, self.task = config, epoch, port, task
        self.gen = config.generation
        self.sheet = datasheet(config.generation)
        self.profile = profile_for(config.generation)
        self.moving, self.target = task.moving, task.target
        # The docking plates: the moving chain's tip B, and the target's B (a
        # chain tip) or A (a cradled chain's first plate: closing a loop).
        self.moving_face: Face = (self.moving, 1)
        self.target_face: Face = (self.target, task.target_face)
        self.faces = [self.moving_face, self.target_face]
        self.planar = config.planar
        self.mode = "planar" if self.planar else "pose"
        self.gap = task.approach_gap_mm / 1000 or self.profile.approach_gap_m
        self.speed = task.max_speed_rad_s
        self.live = live or (lambda: config.robot_module_ids)
        self.memory = memory or BusMemory()
        # What was sensed: joint angles, latch states, face contacts. ``lag`` is how
        # far each joint sits from its firmware's target (JointState): a loaded joint
        # sags short of it (the drive's position loop has no integral term), so moves
        # are commanded that much further.
        self.angles: dict[int, float] = dict(self.memory.angles)
        self.latches: dict[Face, int] = dict(self.memory.latches)
        self.lag: dict[int, float] = {}
        self.contacts: dict[Face, tuple[int, int, int]] = {}
        self.dead: set[int] = set()
        self.model = RobotModel(config, self.moving, self.target, self.target_face)
        self.ir = IrLink(self.gen, self.moving_face, self.target_face, port, epoch, self.profile)
        self.now = 0.0
        self.last_status = -math.inf
        self.phase: int = pb.DOCK_PHASE_NONE
        # What the running phase waits for: the reason it would fail with, the
        # figure so far and the one it needs (sent with every MissionStatus).
        self.waiting: tuple[int, float, float] = (pb.REASON_NONE, 0.0, 0.0)
        self.orientation = 0
        # Where short range pressed from (the face pose and its gap) and where it
        # ended up: the latch phase presses again from there.
        self.press_from: tuple[np.ndarray, float] = (np.eye(4), 0.0)
        self.pressed_at = np.eye(4)
        self.topology = self._configured_topology()
        for change in self.memory.topology_changes:     # what an earlier term joined or undid
            self.topology.apply(change)

    def listen(self) -> None:
        """Receive what docking reads besides the joint states (the role listens to those)."""
        for topic in (IR_SAMPLES, LATCH_REPORT, FACE_CONTACT):
            self.port.listen(topic)

    # ------------------------------------------------------------------ input
    def observe(self, tick: Tick) -> None:
        """Take in one tick: the time and what its messages say."""
        self.now = tick.now
        for topic, msg in tick.messages:
            if topic is JOINT_STATE:
                self.angles[msg.header.src] = msg.angle_rad
                self.lag[msg.header.src] = msg.target_rad - msg.angle_rad
            elif topic is IR_SAMPLES and self.ir.readings is not None:
                # Timed on arrival by this module's clock, as every `now` here.
                self.ir.add(msg, self.port.rx_local_ns(msg) / 1e9)
            elif topic is LATCH_REPORT:
                self.latches[(msg.header.src, msg.face)] = msg.state
            elif topic is FACE_CONTACT:
                self.contacts[(msg.header.src, msg.face)] = (msg.peer_module, msg.peer_face,
                                                             msg.orientation)

    # ------------------------------------------------------------------ model
    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """World poses of the moving and the target plate, from the sensed angles."""
        return self.model.poses(self.angles)

    def model_offset(self) -> np.ndarray:
        """Where the kinematic model puts the moving face: the optics offset in the target's frame."""
        return self.model.offset(self.angles, self.orientation)

    def theta(self, chain: DHChain) -> list[float]:
        return self.model.theta(chain, self.angles)

    def held_targets(self) -> dict[int, float]:
        """Every sensed joint's target as its last joint state reported it (angle plus lag)."""
        return {m: a + self.lag.get(m, 0.0) for m, a in self.angles.items()}

    def latched(self) -> bool:
        return any(self.latches.get(f) == pb.LATCH_LATCHED for f in self.faces)

    # ----------------------------------------------------------------- output
    def command(self, targets: dict[int, float], speed: float | None = None,
                speeds: dict[int, float] | None = None) -> None:
        """Joint commands to ``targets`` at ``speed`` (or each module's own in ``speeds``)."""
        limit = self.config.joint_limit_rad
        for module, angle in sorted(targets.items()):
            if module in self.dead:
                continue
            own = speeds.get(module) if speeds else None
            self.port.send(JOINT_COMMAND, pb.JointCommand(
                target_module=module, epoch=self.epoch,
                angle_rad=max(-limit, min(limit, float(angle))),
                max_speed_rad_s=own or speed or self.speed), module=module)

    def hold(self, modules: Iterable[int]) -> None:
        """Stop moving: every joint to where it is now."""
        self.command({m: self.angles[m] for m in modules if m in self.angles})

    def latch(self, face: Face, action: int) -> None:
        self.port.send(LATCH_COMMAND, pb.LatchCommand(epoch=self.epoch, target_module=face[0],
                                                      face=face[1], action=action),
                       module=face[0])

    def wait_for(self, reason: int, value: float, limit: float) -> None:
        """Say what the phase waits for now (the next MissionStatus carries it)."""
        self.waiting = (reason, float(value), float(limit))

    def send_phase(self, event: int, ok: bool = False, method: int = 0,
                   failure: Failed | None = None, why: str = "") -> None:
        fields = {} if failure is None else {"reason": failure.reason, "value": failure.value,
                                             "limit": failure.limit}
        self.port.send(PHASE, pb.PhaseReport(epoch=self.epoch, phase=self.phase, event=event,
                                             ok=ok, method=method, **fields))
        self.debug.on_phase(self.phase, event == pb.PHASE_STARTED, method, ok,
                            why or (str(failure) if failure else ""),
                            failure.reason if failure else 0)

    def begin(self, phase: int, method: int = 0) -> None:
        self.phase = phase
        self.send_phase(pb.PHASE_STARTED, method=method)

    def end(self, method: int = 0, why: str = "") -> None:
        self.send_phase(pb.PHASE_ENDED, ok=True, method=method, why=why)

    def mission(self, state: int, failure: Failed | None = None) -> None:
        reason, value, limit = ((failure.reason, failure.value, failure.limit) if failure
                                else self.waiting if state == pb.MISSION_RUNNING
                                else (pb.REASON_NONE, 0.0, 0.0))
        self.port.send(MISSION, pb.MissionStatus(epoch=self.epoch, state=state, phase=self.phase,
                                                 reason=reason, value=value, limit=limit))
        self.last_status = self.now

    def debug_belief(self) -> None:
        """Debug channel: where the kinematic model puts the docking faces now."""
        if self.debug.enabled and all(m in self.angles for c in self.model.chains.values()
                                      for m in c.module_ids):
            t_m, t_t = self.poses()
            self.debug.on_belief({self.moving_face: t_m, self.target_face: t_t}, self.latches)

    # --------------------------------------------------------------- topology
    def _configured_topology(self) -> Topology:
        topo = Topology(self.config.robot_module_ids)
        for cfg in self.config.chains:
            for prev, link in zip(cfg.links, cfg.links[1:]):
                if prev.kind == "segment" and link.kind == "segment":
                    topo.join((prev.module_id, 1), (link.module_id, 0), link.alpha_deg // 90)
        return topo

    def change_topology(self, a: Face, b: Face, joined: bool) -> None:
        """Join or undo a connection, and say so on the bus (every module remembers it)."""
        change = pb.TopologyChange(epoch=self.epoch, module_a=a[0], face_a=a[1], module_b=b[0],
                                   face_b=b[1], orientation=self.orientation, joined=joined)
        self.topology.apply(change)
        self.port.send(TOPOLOGY, change)
