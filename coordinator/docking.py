"""Docking, phase by phase (paper III and IV): long, medium and short range, latch, release.

The coordinator's side of the paper's docking, from sensed information only
(joint encoders, IR sample sets, latch reports, G3 face contacts) and the
robot's flashed configuration. It runs as a script (a generator) advanced
once per control tick, so each phase reads as the sequence it is:

long range
    The kinematic model of both chains (configuration + sensed angles), the
    goal the mated pose backed off to the middle of the IR band, inverse
    kinematics (Newton/SVD), and the joints commanded there. The two docking
    faces get emitter slots, re-synced every second. It ends when each face
    sees the other; if they do not, a spiral search of goals around the first
    one, until they do.
medium range
    Small incremental moves ``T_g = T . T_o`` (paper III-B) from the IR
    readings, by computed offset, centering or ``auto`` (computed offset in
    its well-conditioned band, else centering), until the faces are centred
    at the generation's end gap (G2: just above its blind distance; G3:
    about a millimetre).
short range
    Open-loop forward moves along the face normal past contact, with
    left/right (and in 3-D up/down) perturbations: wiggling. On G2 both
    latches were opened at the start of medium range and short range waits
    for the SMA wires; on G3 latching is passive.
latch
    G2: close the latches over the pins (the spring), retry short range if
    they close empty. Confirmed from the latch reports and the IR readings
    (G3 also from the face-to-face contact), then the press is relaxed.
release
    Refused if it would split the robot and the task does not allow it; the
    latch opened, the chain moved apart, the latch closed again.

Safety: every move goes through the joint limits (IK respects them and the
firmware refuses anything outside); readings lost for a while, a vanished
module or a new coordinator stop the motion first (the firmware also holds
on a new term by itself).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Generator, Iterable
from typing import Any

import numpy as np
from google.protobuf.message import Message

from bus.catalogue import (FACE_CONTACT, IR_SAMPLES, JOINT_COMMAND, JOINT_STATE, LATCH_COMMAND,
                           LATCH_REPORT, MISSION, PHASE, SLOT_ASSIGN, SLOT_SYNC, TOPOLOGY, Topic)
from bus.proto import polybot_pb2 as pb
from bus.reasons import describe
from coordinator import medium_range as mr
from coordinator.debug import DebugChannel
from coordinator.ir_readings import ReadingAssembler
from coordinator.kinematics import DHChain, IKResult, solve_ik
from coordinator.memory import BusMemory
from coordinator.topology import Topology
from bus.flash import FirmwareConfig
from bus.port import RobotBusPort
from physics.parts.mating import aligned_offset, offset_transform
from physics.parts.geometry import invert, quarter_rot_x, transform, wrap_angle
from physics.parts.mating import mated_pose, nearest_orientation, offset_of

log = logging.getLogger("polybot.coordinator")

Face = tuple[int, int]
Script = Generator[None, None, Any]

# The middle of the band where the IR sees the other plate, where long range
# aims (paper III-A): G2 20-50 mm (blind below 20 mm, III-D), G3 10-50 mm
# (IV-B; the paper's G3 long range stopped about 30 mm apart).
APPROACH_GAP_M = {"G2": 0.035, "G3": 0.030}
SLOT_US = 8000           # one face's emitter slot: four 2 ms sub-slots
SYNC_PERIOD_S = 1.0      # re-sync often: clocks 100 ppm apart drift 0.1 ms a second
IR_SEEN_COUNTS = 20      # a reading this far above ambient: the faces see each other
DOCKED_COUNTS = 200      # G3 plates at contact read at least this (opposite pairs saturate)
ACQUIRE_S = 1.0          # how long to look for the other face after a long-range move
SPIRAL_STEP_M = 0.008    # spiral search: lateral spacing of the goals (G3 band ~ +-20 mm)
SPIRAL_RINGS = 4
STATUS_PERIOD_S = 1.0
# Medium range ends centred at this gap: G2 just above its blind distance
# (short range closes the rest blind); G3 at what its calibrated kinematic
# model believes is contact, which leaves about a millimetre (paper IV-D: ~1
# mm) since the learnt gap error is good to a millimetre and a tilted plate's
# edge leads its centre.
MEDIUM_END_GAP_M = {"G2": mr.G2_MIN_GAP + 0.001, "G3": 0.0}
MEDIUM_MAX_STEPS = 120
CENTRED_M, CENTRED_RAD = 0.0005, math.radians(1.0)
CENTRING_GATE_M, CENTRING_GATE_RAD = 0.0003, math.radians(0.3)   # as medium_range's gate
YAW_PRIOR_COUNTS_PER_DEG = {"G2": 200.0, "G3": 10.0}
MAX_CLOSE_M = 0.002      # one medium-range move closes the gap by at most this
# Within a tilted plate's edge of contact, asked to close this much and moved less than
# 30 % of it, twice running: touching.
BLOCKED_WITHIN_M, BLOCKED_MIN_M, BLOCKED_FRACTION, BLOCKED_STEPS = 0.005, 0.0002, 0.3, 2
IR_GAP_BAND_M = (0.011, 0.030)   # G3 readings measure the gap here (saturated closer in)
AMBIENT_COUNTS = 60.0    # assumed room ambient for saturation checks (readings are differences)
LOST_READINGS_S = 0.5    # no fresh IR for this long: stop moving
GIVE_UP_READINGS_S = 5.0
MOVE_TOLERANCE_RAD = math.radians(0.25)
LOADED_TOLERANCE_RAD = math.radians(2.0)   # a joint under gravity stops this short at most
SAG_PASSES = 2           # moves re-aimed once by what the joints fell short
IK_TOLERANCE_MM = 0.1    # solve_ik's default convergence, in the failure's figures
SETTLED_RAD, SETTLE_S = math.radians(0.05), 0.5   # no joint moved more than this for this long
SMALL_SPEED_RAD_S = math.radians(10.0)
PRESS_M = {"G2": 0.004, "G3": 0.012}   # past contact: G2 only to seat, G3 to snap its latch
# Further, while the face still moves freely: G2 cannot see the gap. Tuned on tuning
# trials 28 and 75 of g2_grow_arm (medium range stopped 31 mm away, the model said 26).
PRESS_SEARCH_M = {"G2": 0.012, "G3": 0.0}
WIGGLE_M = {"G2": 0.0012, "G3": 0.0008}
WIGGLE_RAD = math.radians(1.5)
FORWARD_STEP_M = 0.003
SMA_WAIT_S = 20.0        # the SMA opens in ~10 s (physics/latch.py)
LATCH_WAIT_S = 10.0      # the spring closes in ~7 s
CONFIRM_S = 3.0          # latch reports and IR must agree within this
SHORT_TRIES = 3
RELAX_S, RELAX_EVERY_S = 1.0, 0.1   # after latching: hold where the joints are, this often
BACK_OFF_M = 0.030



def _mm_deg(offset: np.ndarray) -> np.ndarray:
    """A 6-D offset in mm and degrees, for the debug log."""
    return np.round(offset * np.array([1e3, 1e3, 1e3, *(3 * [180 / math.pi])]), 3)


class PhaseFailed(Exception):
    """A phase cannot reach its goal: a ``FailureReason`` and the figure that fell short."""

    def __init__(self, reason: int, value: float = 0.0, limit: float = 0.0) -> None:
        super().__init__(describe(reason, value, limit))
        self.reason, self.value, self.limit = reason, value, limit


class Dock:
    """Dock the moving face on the target face and, if asked, release a plate (see module doc)."""

    def __init__(self, config: FirmwareConfig, epoch: int, port: RobotBusPort,
                 memory: BusMemory | None = None,
                 live: Callable[[], Iterable[int]] | None = None,
                 debug: DebugChannel | None = None) -> None:
        task = config.task
        self.debug = debug or DebugChannel()
        self.debug.epoch = epoch
        self._centering_error = (0.0, 0.0)
        self.config, self.epoch, self.port, self.task = config, epoch, port, task
        self.gen = config.generation
        self.moving, self.target = task.moving, task.target
        # The docking plates: the moving chain's tip B, and the target's B (a
        # chain tip) or A (a cradled chain's first plate: closing a loop).
        self.moving_face: Face = (self.moving, 1)
        self.target_face: Face = (self.target, task.target_face)
        self.faces = [self.moving_face, self.target_face]
        self.planar = config.planar
        self.mode = "planar" if self.planar else "pose"
        self.phases = list(task.phases)
        self.gap = task.approach_gap_mm / 1000 or APPROACH_GAP_M[self.gen]
        self.speed = task.max_speed_rad_s
        self.live = live or (lambda: config.robot_module_ids)
        self.memory = memory or BusMemory()
        self.angles: dict[int, float] = dict(self.memory.angles)
        self.latches: dict[Face, int] = dict(self.memory.latches)
        # How far each joint sits from its firmware's target (JointState): a
        # loaded joint sags short of it (the drive's position loop has no
        # integral term), so moves are commanded that much further.
        self.lag: dict[int, float] = {}
        self.contacts: dict[Face, tuple[int, int, int]] = {}
        self.dead: set[int] = set()
        self.chains = {end: self._chain_of(end) for end in (self.moving, self.target)}
        self.ir: ReadingAssembler | None = None
        self.cycle_start: float | None = None
        self.last_sync = -math.inf
        self.last_status = -math.inf
        self.now = 0.0
        self.phase: int = pb.DOCK_PHASE_NONE
        # What the running phase waits for: the reason it would fail with, the
        # figure so far and the one it needs (sent with every MissionStatus).
        self.waiting: tuple[int, float, float] = (pb.REASON_NONE, 0.0, 0.0)
        self.failed = self.ended = False
        self.orientation = 0
        self.gap_bias: float | None = None
        self.press_from: tuple[np.ndarray, float] = (np.eye(4), 0.0)
        self.pressed_at = np.eye(4)
        self.topology = self._configured_topology()
        for change in self.memory.topology_changes:     # what an earlier term joined or undid
            self.topology.apply(change)
        for topic in (IR_SAMPLES, LATCH_REPORT, FACE_CONTACT):
            port.listen(topic)
        self._script = self._run()

    # ------------------------------------------------------------------ model
    def _chain_of(self, tip: int) -> DHChain:
        cfg = self.config.chain_of(tip)
        base = transform(cfg.base_position_m, [math.radians(v) for v in cfg.base_rpy_deg])
        chain = DHChain.from_topology([(link.kind, link.module_id, link.alpha_deg)
                                       for link in cfg.links],
                                      self.config.module_length_m, base,
                                      self.config.joint_limit_rad)
        # A module that died holds its last angle (its brake): IK must not move it.
        lo, hi = chain.lower.copy(), chain.upper.copy()
        for j, m in enumerate(chain.module_ids):
            if m in self.dead and m in self.angles:
                lo[j] = hi[j] = self.angles[m]
        chain._set_limits((lo, hi))
        return chain

    def _configured_topology(self) -> Topology:
        topo = Topology(self.config.robot_module_ids)
        for cfg in self.config.chains:
            for prev, link in zip(cfg.links, cfg.links[1:]):
                if prev.kind == "segment" and link.kind == "segment":
                    topo.join((prev.module_id, 1), (link.module_id, 0), link.alpha_deg // 90)
        return topo

    def _change_topology(self, a: Face, b: Face, joined: bool) -> None:
        """Join or undo a connection, and say so on the bus (the deputy remembers it)."""
        change = pb.TopologyChange(epoch=self.epoch, module_a=a[0], face_a=a[1], module_b=b[0],
                                   face_b=b[1], orientation=self.orientation, joined=joined)
        self.topology.apply(change)
        self.port.send(TOPOLOGY, change)

    def _theta(self, chain: DHChain) -> list[float]:
        return [self.angles[m] for m in chain.module_ids]

    def _poses(self) -> tuple[np.ndarray, np.ndarray]:
        """World poses of the moving and the target plate, from the sensed angles."""
        mover, target = self.chains[self.moving], self.chains[self.target]
        if self.target_face[1] == 0:    # a chain's first plate A: its base, facing back
            return mover.fk(self._theta(mover)), target.base @ transform((0, 0, 0), (0, 0, math.pi))
        return mover.fk(self._theta(mover)), target.fk(self._theta(target))

    def _model_offset(self) -> np.ndarray:
        """Where the kinematic model puts the moving face: the optics offset in the target's frame."""
        t_m, t_t = self._poses()
        return offset_of(invert(t_t @ quarter_rot_x(90 * (self.orientation - 2))) @ t_m)

    # ---------------------------------------------------------------- the bus
    def _send_phase(self, event: int, ok: bool = False, method: int = 0,
                    failure: PhaseFailed | None = None, why: str = "") -> None:
        fields = {} if failure is None else {"reason": failure.reason, "value": failure.value,
                                             "limit": failure.limit}
        self.port.send(PHASE, pb.PhaseReport(epoch=self.epoch, phase=self.phase, event=event,
                                             ok=ok, method=method, **fields))
        self.debug.on_phase(self.phase, event == pb.PHASE_STARTED, method, ok,
                            why or (str(failure) if failure else ""),
                            failure.reason if failure else 0)

    def _debug_belief(self) -> None:
        """Debug channel: where the kinematic model puts the docking faces now."""
        if self.debug.enabled and all(m in self.angles for c in self.chains.values()
                                      for m in c.module_ids):
            t_m, t_t = self._poses()
            self.debug.on_belief({self.moving_face: t_m, self.target_face: t_t}, self.latches)

    def _mission(self, state: int, failure: PhaseFailed | None = None) -> None:
        reason, value, limit = ((failure.reason, failure.value, failure.limit) if failure
                                else self.waiting if state == pb.MISSION_RUNNING
                                else (pb.REASON_NONE, 0.0, 0.0))
        self.port.send(MISSION, pb.MissionStatus(epoch=self.epoch, state=state, phase=self.phase,
                                                 reason=reason, value=value, limit=limit))
        self.last_status = self.now

    def _wait_for(self, reason: int, value: float, limit: float) -> None:
        """Say what the phase waits for now (the next MissionStatus carries it)."""
        self.waiting = (reason, float(value), float(limit))

    def _command(self, targets: dict[int, float], speed: float | None = None) -> None:
        limit = self.config.joint_limit_rad
        for module, angle in sorted(targets.items()):
            if module in self.dead:
                continue
            self.port.send(JOINT_COMMAND, pb.JointCommand(
                target_module=module, epoch=self.epoch,
                angle_rad=max(-limit, min(limit, float(angle))),
                max_speed_rad_s=speed or self.speed), module=module)

    def _latch(self, face: Face, action: int) -> None:
        self.port.send(LATCH_COMMAND, pb.LatchCommand(epoch=self.epoch, target_module=face[0],
                                                      face=face[1], action=action),
                       module=face[0])

    def _hold(self, modules: Iterable[int]) -> None:
        """Stop moving: every joint to where it is now."""
        self._command({m: self.angles[m] for m in modules if m in self.angles})

    def _start_ir(self) -> None:
        """Give the two docking faces a slot each (paper III-B: "slot one or two")."""
        for slot, (module, face) in enumerate(self.faces):
            self.port.send(SLOT_ASSIGN, pb.SlotAssign(
                epoch=self.epoch, target_module=module, face=face, slot=slot, n_slots=2,
                slot_us=SLOT_US), module=module)
        self.cycle_start = self.now
        self.last_sync = -math.inf
        self._new_assembler()

    def _new_assembler(self) -> None:
        self.ir = ReadingAssembler(self.gen, self.target_face, self.moving_face, target_slot=1,
                                   moving_slot=0, orientation=self.orientation,
                                   cycle_s=2 * SLOT_US * 1e-6)

    def _sync(self) -> None:
        """Our cycle's phase now; every module aligns to it on reception."""
        assert self.cycle_start is not None
        cycle_us = 2 * SLOT_US
        phase_us = int(round((self.now - self.cycle_start) * 1e6)) % cycle_us
        self.port.send(SLOT_SYNC, pb.SlotSync(epoch=self.epoch, phase_us=phase_us))
        self.last_sync = self.now

    # ------------------------------------------------------------------ ticks
    @property
    def state(self) -> int:
        if self.failed:
            return pb.MISSION_FAILED
        return pb.MISSION_SUCCEEDED if self.ended else pb.MISSION_RUNNING

    def tick(self, now: float, messages: list[tuple[Topic, Message]]) -> None:
        self.now = now
        for topic, msg in messages:
            if topic is JOINT_STATE:
                self.angles[msg.header.src] = msg.angle_rad
                self.lag[msg.header.src] = msg.target_rad - msg.angle_rad
            elif topic is IR_SAMPLES and self.ir is not None:
                # Timed on arrival by this module's clock, as every `now` here.
                self.ir.add(msg, self.port.rx_local_ns(msg) / 1e9)
            elif topic is LATCH_REPORT:
                self.latches[(msg.header.src, msg.face)] = msg.state
            elif topic is FACE_CONTACT:
                self.contacts[(msg.header.src, msg.face)] = (msg.peer_module, msg.peer_face,
                                                             msg.orientation)
        if self.failed or self.ended:
            return
        if self.cycle_start is not None and now - self.last_sync >= SYNC_PERIOD_S:
            self._sync()
        if now - self.last_status >= STATUS_PERIOD_S:
            self._mission(pb.MISSION_RUNNING)
        self._watch_modules()
        if self.failed:
            return
        try:
            next(self._script)
        except StopIteration:
            self.ended = True
            self._mission(pb.MISSION_SUCCEEDED)
        except PhaseFailed as failure:
            self._fail(failure)
        if any(topic is JOINT_STATE for topic, _ in messages):
            self._debug_belief()

    def _fail(self, failure: PhaseFailed) -> None:
        """Stop moving; the phase and the mission end failed, saying why."""
        self.failed = True
        self._hold(self.angles)
        self._send_phase(pb.PHASE_ENDED, ok=False, failure=failure)
        self._mission(pb.MISSION_FAILED, failure)

    def _watch_modules(self) -> None:
        gone = set(self.config.robot_module_ids) - set(self.live()) - self.dead
        if not gone:
            return
        self.dead |= gone
        self._hold(self.angles)            # stop moving first
        needed = set(self.chains[self.moving].module_ids) | {self.moving, self.target}
        if gone & needed and self.task.on_module_loss != "continue":
            self._fail(PhaseFailed(pb.REASON_MODULE_LOST, min(gone & needed)))
            return
        # Go on with the dead joints braked where they were.
        self.chains = {end: self._chain_of(end) for end in (self.moving, self.target)}

    # ------------------------------------------------------------- primitives
    def _move(self, targets: dict[int, float], speed: float | None = None,
              tolerance: float = MOVE_TOLERANCE_RAD, patience_s: float = 2.0) -> Script:
        """Command ``targets``; wait until every joint is there or has stopped.

        True when every joint came within ``tolerance``, or stopped within
        :data:`LOADED_TOLERANCE_RAD` of its target (a joint under load stops
        short: the servo's position loop has no integral term); False when
        one stopped further off or the time ran out.
        """
        speed = speed or self.speed
        start = self.now
        travel = max((abs(a - self.angles.get(m, a)) for m, a in targets.items()), default=0.0)
        deadline = start + travel / speed + patience_s
        self._command(targets, speed)
        still_since, last = self.now, dict(self.angles)
        while True:
            yield
            live = {m: a for m, a in targets.items() if m not in self.dead}
            errors = {m: abs(self.angles[m] - a) for m, a in live.items()}
            self._wait_for(pb.REASON_JOINTS_STALLED, math.degrees(max(errors.values(), default=0)),
                           math.degrees(tolerance))
            # Two joint states after the command (10 Hz): the reading is not a stale one.
            if self.now - start < 0.25:
                continue
            if all(e <= tolerance for e in errors.values()):
                return True
            if any(abs(self.angles[m] - last.get(m, math.inf)) > SETTLED_RAD for m in live):
                still_since, last = self.now, dict(self.angles)
            elif self.now - still_since >= SETTLE_S and self.now - start >= travel / speed:
                return all(e <= LOADED_TOLERANCE_RAD for e in errors.values())
            if self.now > deadline:
                log.debug("%.2f s move timed out: errors %s", self.now,
                          {m: round(math.degrees(e), 3) for m, e in errors.items()})
                return False

    def _ik(self, chain: DHChain, goal: np.ndarray, theta: list[float]) -> IKResult:
        return solve_ik(chain, goal, theta, mode=self.mode)

    def _move_face(self, goal: np.ndarray, speed: float | None = None,
                   tolerance: float = MOVE_TOLERANCE_RAD, patience_s: float = 2.0,
                   required: bool = True) -> Script:
        """Inverse kinematics of the moving chain to put its tip face at ``goal``, then move."""
        chain = self.chains[self.moving]
        result = self._ik(chain, goal, self._theta(chain))
        self.debug.on_move(goal, self.moving_face, result.converged,
                           result.residual_translation, result.residual_rotation)
        if not result.converged and required:
            raise PhaseFailed(pb.REASON_IK_NO_SOLUTION, result.residual_translation * 1e3,
                              IK_TOLERANCE_MM)
        targets = {m: float(t) for m, t in zip(chain.module_ids, result.theta)}

        def clip(a: float) -> float:
            return max(-LOADED_TOLERANCE_RAD, min(LOADED_TOLERANCE_RAD, a))

        # Aim past the target by what each joint stops short of its command
        # now (nothing when unloaded); where it ends the load may differ, so
        # re-aim by what is still missing.
        pad = {m: clip(self.lag.get(m, 0.0)) for m in targets}
        for _ in range(SAG_PASSES):
            reached = yield from self._move({m: t + pad[m] for m, t in targets.items()}, speed,
                                            tolerance, patience_s)
            short = {m: t - self.angles[m] for m, t in targets.items() if m not in self.dead}
            if all(abs(e) <= tolerance for e in short.values()):
                break
            pad = {m: clip(pad[m] + short.get(m, 0.0)) for m in targets}
        return reached

    def _begin(self, phase: int, method: int = 0) -> None:
        self.phase = phase
        self._send_phase(pb.PHASE_STARTED, method=method)

    def _end(self, method: int = 0, why: str = "") -> None:
        self._send_phase(pb.PHASE_ENDED, ok=True, method=method, why=why)

    def _wants(self, name: str) -> bool:
        return name in self.phases

    # ----------------------------------------------------------------- script
    def _run(self) -> Script:
        needed = set(self.chains[self.moving].module_ids) | set(self.chains[self.target].module_ids)
        while not needed <= set(self.angles):
            yield                           # the first joint states are on their way
        self._hold(needed)                  # a new coordinator stops the motion first
        resume = self.memory.resume_phase()
        if resume is None or resume <= pb.LONG_RANGE:
            yield from self._long_range()
        else:
            t_m, t_t = self._poses()
            self.orientation = nearest_orientation(t_m, t_t)
            self._start_ir()
        if self._wants("medium_range") and (resume or 0) <= pb.MEDIUM_RANGE \
                and not self._latched():
            yield from self._medium_range()
        if self._wants("short_range") and not self._latched():
            yield from self._short_range()
        if self._wants("latch"):
            yield from self._latch_phase()
        if self._wants("release"):
            yield from self._release()

    # -------------------------------------------------------------- long range
    def _plan(self, lateral: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        t_m, t_t = self._poses()
        self.orientation = nearest_orientation(t_m, t_t)
        return mated_pose(t_t @ transform((0.0, lateral[0], lateral[1])), self.orientation,
                          self.gap)

    def _sees(self, since: float) -> bool:
        assert self.ir is not None
        peak = self.ir.peak(since)
        return len(peak) == 2 and min(peak.values()) >= IR_SEEN_COUNTS

    def _look(self) -> Script:
        since = self.now
        assert self.ir is not None
        while self.now - since < ACQUIRE_S:
            yield
            peak = self.ir.peak(since)
            self._wait_for(pb.REASON_IR_NOT_SEEN, min(peak.values()) if len(peak) == 2 else 0,
                           IR_SEEN_COUNTS)
            if self._sees(since):
                return True
        return False

    def _check_reach(self, goal: np.ndarray) -> None:
        """Before anything moves: a goal beyond the moving chain's reach fails now, with the figures."""
        chain = self.chains[self.moving]
        distance = float(np.linalg.norm(goal[:3, 3] - chain.first_hinge))
        if distance > chain.reach:
            raise PhaseFailed(pb.REASON_OUT_OF_REACH, distance * 1e3, chain.reach * 1e3)

    def _long_range(self) -> Script:
        self._begin(pb.LONG_RANGE, pb.METHOD_INVERSE_KINEMATICS)
        goal = self._plan()
        self._check_reach(goal)
        self._start_ir()
        if not (yield from self._move_face(goal, patience_s=10.0)):
            raise PhaseFailed(*self.waiting)
        if (yield from self._look()):
            self._end(pb.METHOD_INVERSE_KINEMATICS, "each face sees the other")
            return
        # Spiral search (paper IV-A): goals around the first, ring by ring.
        for point in self._spiral():
            goal = self._plan(point)
            if not (yield from self._move_face(goal, required=False)):
                continue
            if (yield from self._look()):
                self._end(pb.METHOD_SPIRAL_SEARCH, f"each face sees the other at spiral point "
                          f"{point[0] * 1e3:.0f}, {point[1] * 1e3:.0f} mm")
                return
        raise PhaseFailed(*self.waiting)

    def _spiral(self) -> list[tuple[float, float]]:
        """Lateral offsets (y, z in the target face's frame), ring by ring outwards."""
        points = []
        for ring in range(1, SPIRAL_RINGS + 1):
            r = ring * SPIRAL_STEP_M
            if self.planar:
                # In-plane only: a face's z is its hinge axis (DH), so its y lies in the plane.
                points += [(r, 0.0), (-r, 0.0)]
            else:
                n = 4 * ring
                points += [(r * math.cos(2 * math.pi * i / n), r * math.sin(2 * math.pi * i / n))
                           for i in range(n)]
        return points

    # ------------------------------------------------------------ medium range
    def _readings(self, since: float) -> Script:
        """Wait for a fresh, overlap-free set of both faces' readings; stop moving if they stop."""
        assert self.ir is not None
        held = False
        while True:
            r = self.ir.centering_readings(since)
            if r is not None:
                return r
            waited = self.now - since
            if waited > LOST_READINGS_S and not held:
                self._hold(self.chains[self.moving].module_ids)
                held = True
            if waited > GIVE_UP_READINGS_S:
                raise PhaseFailed(pb.REASON_IR_LOST, waited, GIVE_UP_READINGS_S)
            yield

    def _medium_range(self) -> Script:
        method_name = self.task.medium_method
        method_id = {"auto": pb.METHOD_AUTO, "centering": pb.METHOD_CENTERING,
                     "computed_offset": pb.METHOD_COMPUTED_OFFSET}[method_name]
        self._begin(pb.MEDIUM_RANGE, method_id)
        if self.gen == "G2" and self.orientation % 2:
            raise PhaseFailed(pb.REASON_ORIENTATION_UNGUIDED, self.orientation * 90)
        self._new_assembler()
        if self.gen == "G2" and self._wants("short_range"):
            # "The two latches are opened" (paper III-D): the SMA needs ~10 s; start now.
            for face in self.faces:
                self._latch(face, pb.LATCH_ACTION_OPEN)
        end_gap = MEDIUM_END_GAP_M[self.gen]
        last: mr.OffsetEstimate | None = None
        used = method_id
        since = self.now
        asked_close, model_gap, blocked = 0.0, math.inf, 0
        for steps in range(MEDIUM_MAX_STEPS):
            self._wait_for(pb.REASON_NOT_CENTRED, steps, MEDIUM_MAX_STEPS)
            readings = yield from self._readings(since)
            model = self._model_offset()
            chosen = method_name
            if method_name == "auto":
                chosen = mr.choose_method(self.gen, readings, last, ambient=AMBIENT_COUNTS).method
            step = None
            if chosen == "computed_offset":
                assert self.ir is not None
                r16 = self.ir.estimate_readings(since)
                est = mr.estimate_offset(self.gen, r16, last.offset if last and last.converged
                                         else model, ambient=AMBIENT_COUNTS)
                last = est
                if est.converged:
                    self._calibrate_gap(model, est.gap)
                    step = self._offset_step(est.offset, end_gap,
                                             translation_only=method_name == "auto")
                    used = pb.METHOD_COMPUTED_OFFSET
                elif method_name == "computed_offset":
                    raise PhaseFailed(pb.REASON_NOT_CENTRED, steps, MEDIUM_MAX_STEPS)
            if step is None:
                step = self._centering_step(readings, model, end_gap)
                used = pb.METHOD_CENTERING
            p, delta, done = step
            stuck = (float(p[0]) < BLOCKED_WITHIN_M and asked_close < -BLOCKED_MIN_M
                     and model[0] - model_gap > BLOCKED_FRACTION * asked_close)
            blocked = blocked + 1 if stuck else 0
            why = "centred at the end gap"
            if blocked >= BLOCKED_STEPS:
                why = "the face stopped moving in: the plates touch"
                # Steps asked to close in and the face barely moved: the plates
                # touch (an edge, when tilted). Short range takes it from here.
                log.debug("%.2f s medium: blocked at model gap %.2f mm", self.now, model[0] * 1e3)
                done = True
            log.debug("%.2f s medium %s: model %s est %s delta %s done %s", self.now, chosen,
                      _mm_deg(model), _mm_deg(p), _mm_deg(delta), done)
            self.debug.on_medium_step(used, readings, model, p, delta,
                                      self._centering_error if used == pb.METHOD_CENTERING
                                      else None)
            if done:
                self._hold(self.chains[self.moving].module_ids)
                self._end(used, why)
                return
            asked_close, model_gap = float(delta[0]), float(model[0])
            t_o = invert(offset_transform(p)) @ offset_transform(p + delta)
            t_m, _ = self._poses()
            yield from self._move_face(t_m @ t_o, speed=SMALL_SPEED_RAD_S, patience_s=0.6,
                                       required=False)
            since = self.now
        raise PhaseFailed(pb.REASON_NOT_CENTRED, MEDIUM_MAX_STEPS, MEDIUM_MAX_STEPS)

    def _calibrate_gap(self, model: np.ndarray, measured: float) -> None:
        """Learn the kinematic model's gap error while the IR can still measure the gap."""
        if IR_GAP_BAND_M[0] <= measured <= IR_GAP_BAND_M[1]:
            bias = float(model[0]) - measured
            self.gap_bias = bias if self.gap_bias is None else 0.7 * self.gap_bias + 0.3 * bias

    def _mask(self, d: np.ndarray) -> np.ndarray:
        """Planar robots cannot move out of their plane: drop z, alpha and beta."""
        if self.planar:
            d = d.copy()
            d[[2, 3, 4]] = 0.0
        return d

    def _centering_step(self, readings: np.ndarray, model: np.ndarray, end_gap: float
                        ) -> tuple[np.ndarray, np.ndarray, bool]:
        """The paper's centering step, gated on the directions this robot can move.

        The gap for the derivatives: G2 from the kinematic model (its readings
        cannot tell); G3 fitted from the readings while they are not
        saturated, then the model's gap corrected by the error learnt there.
        """
        if self.gen == "G3":
            st = mr.centering_step(self.gen, readings, ambient=AMBIENT_COUNTS)
            self._calibrate_gap(model, st.gap)
            if st.gap < IR_GAP_BAND_M[0]:
                gap = max(0.0, float(model[0]) - (self.gap_bias or 0.0))
                st = mr.centering_step(self.gen, readings, gap=gap, ambient=AMBIENT_COUNTS)
            else:
                gap = st.gap
        else:
            gap = max(float(model[0]), mr.G2_MIN_GAP)
            st = mr.centering_step(self.gen, readings, gap=gap, ambient=AMBIENT_COUNTS)
        d = (self._planar_centering(st, float(model[5]), YAW_PRIOR_COUNTS_PER_DEG[self.gen])
             if self.planar else st.delta)
        self._centering_error = (math.hypot(d[1], d[2]), float(np.max(np.abs(d[3:]))))
        off = max(math.hypot(d[1], d[2]) / CENTRING_GATE_M,
                  float(np.max(np.abs(d[3:]))) / CENTRING_GATE_RAD)
        if self.gen == "G3" and gap < IR_GAP_BAND_M[0]:
            dx = end_gap - gap          # saturated: close on the calibrated model
        elif st.dE_dx > 0.0 and st.d2E_dx2 > 1e-12:
            dx = -st.dE_dx / st.d2E_dx2 * 1e-3
        else:
            dx = -0.002                 # past the curves' peak (G2 ~36 mm): close in
        # Close in while centred, more slowly the further off centre the step says.
        dx = max(dx / (1.0 + off * off), end_gap - gap)
        dx = max(-MAX_CLOSE_M, min(MAX_CLOSE_M, dx))
        delta = d * st.step_scale
        delta[0] = dx
        done = off < 1.0 and gap <= end_gap + 2e-4
        return aligned_offset(gap), delta, done

    @staticmethod
    def _planar_centering(st: mr.CenteringStep, model_yaw: float, prior: float) -> np.ndarray:
        """The centering step solved for the in-plane directions alone (y and gamma).

        A planar robot cannot correct z, alpha or beta; solving for all five
        and dropping three would let their imbalance (a sagging plate, a
        tilted part) leak into the two it can move. The yaw also carries the
        kinematic model's belief (``model_yaw``, rad) as a prior of
        ``prior`` counts per degree (:data:`YAW_PRIOR_COUNTS_PER_DEG`): on G2 the part errors can balance
        the equations 10-15 degrees off (the IR sees yaw weakly), while the
        joint encoders know it to about a degree.
        """
        idx = [0, 4]                                   # y, gamma in (y, z, alpha, beta, gamma)
        h = st.H[np.ix_(idx, idx)].copy()
        j = st.J[idx].copy()
        s_max = float(st.singular_values[0]) if st.singular_values.size else 0.0
        lam = 0.3 ** 2 + (0.05 * s_max) ** 2           # centering_step's default damping
        w2 = prior ** 2
        h[1, 1] += w2
        j[1] += w2 * math.degrees(model_yaw)
        # Where centering_step holds the lateral and angles (past G2's peak, G3
        # saturated), so does this.
        held = not np.any(st.delta[1:])
        dp = (np.zeros(2) if held or not st.used.any()
              else -np.linalg.solve(h + lam * np.eye(2), j))
        d = np.zeros(6)
        d[0] = st.delta[0]
        d[1] = dp[0] * 1e-3                            # mm -> m
        d[5] = math.radians(float(dp[1]))              # deg -> rad
        return d

    def _offset_step(self, p: np.ndarray, end_gap: float, translation_only: bool = False
                     ) -> tuple[np.ndarray, np.ndarray, bool]:
        """Toward aligned at ``end_gap`` from a computed offset, in a small move.

        ``translation_only`` (auto): the angles are left to centering, which
        is far less sensitive to the plates' part errors.
        """
        goal = aligned_offset(end_gap)
        d = goal - p
        d[3:] = [wrap_angle(float(v)) for v in d[3:]]
        if translation_only:
            d[3:] = 0.0
            goal[0] = max(end_gap, IR_GAP_BAND_M[0])
            d[0] = goal[0] - p[0]
        d = self._mask(d)
        lateral = math.hypot(p[1], p[2])
        angle = float(np.max(np.abs(d[3:])))
        done = (abs(d[0]) < 3e-4 and lateral < CENTRED_M and angle < CENTRED_RAD
                and not translation_only)
        scale = min(0.6, 0.003 / max(float(np.linalg.norm(d[:3])), 1e-9),
                    math.radians(3.0) / max(angle, 1e-9))
        return p, scale * d, done

    # ------------------------------------------------------------- short range
    def _latched(self) -> bool:
        return any(self.latches.get(f) == pb.LATCH_LATCHED
                   for f in self.faces)

    def _wait_latches(self, state: int, faces: list[Face], timeout: float,
                      reason: int = pb.REASON_LATCH_NOT_OPEN) -> Script:
        start = self.now
        while not all(self.latches.get(f) == state for f in faces):
            self._wait_for(reason, self.now - start, timeout)
            if self.now - start > timeout:
                return False
            yield
        return True

    def _wiggle_offsets(self) -> list[np.ndarray]:
        w, a = WIGGLE_M[self.gen], WIGGLE_RAD
        moves = [(0, w, 0, 0, 0, 0), (0, -w, 0, 0, 0, 0), (0, 0, 0, 0, 0, a), (0, 0, 0, 0, 0, -a)]
        if not self.planar:
            moves += [(0, 0, w, 0, 0, 0), (0, 0, -w, 0, 0, 0), (0, 0, 0, 0, a, 0),
                      (0, 0, 0, 0, -a, 0)]
        moves.append((0, 0, 0, 0, 0, 0))
        return [transform(m[:3], m[3:]) for m in moves]

    def _press(self, t_m: np.ndarray, gap: float, wiggle: bool = True) -> Script:
        """From pose ``t_m``, ``gap`` from contact: forward along the face normal past
        contact, then (``wiggle``) wiggle while pressing until latched. Leaves the pressed
        pose in ``self.pressed_at``."""
        travel = gap + PRESS_M[self.gen]

        def along() -> float:          # how far the face has gone along the press
            return float((invert(t_m) @ self._poses()[0])[0, 3])

        # In short straight steps: one long joint-space move would swing the
        # face off the line between the plates.
        steps = max(1, math.ceil(travel / FORWARD_STEP_M))
        free = True
        for i in range(1, steps + 1):
            before = along()
            press = t_m @ transform((travel * i / steps, 0.0, 0.0))
            yield from self._move_face(press, speed=SMALL_SPEED_RAD_S,
                                       patience_s=1.0 if i == steps else 0.3, required=False)
            free = along() - before > 0.5 * travel / steps
        # Still moving freely at the end: the plates are further apart than the
        # model believes (G2 cannot see the gap). Go on until they touch.
        extra = 0.0
        while free and extra < PRESS_SEARCH_M[self.gen]:
            before = along()
            extra += FORWARD_STEP_M
            press = t_m @ transform((travel + extra, 0.0, 0.0))
            yield from self._move_face(press, speed=SMALL_SPEED_RAD_S, patience_s=0.5,
                                       required=False)
            free = along() - before > 0.5 * FORWARD_STEP_M
        self.pressed_at = press
        if wiggle:
            yield from self._wiggle(press)

    def _wiggle(self, press: np.ndarray) -> Script:
        """Orthogonal perturbations about the pressed pose, until latched (paper III-C, III-D)."""
        for offset in self._wiggle_offsets():
            if self._latched():
                return
            yield from self._move_face(press @ offset, speed=SMALL_SPEED_RAD_S, patience_s=0.3,
                                       required=False)

    def _short_range(self) -> Script:
        self._begin(pb.SHORT_RANGE, pb.METHOD_WIGGLE)
        faces = self.faces
        # Every press starts from where medium range left the face: a press
        # that went wrong (an edge caught, the plate turned) is not built on.
        self.press_from = self._poses()[0], max(0.0, float(self._model_offset()[0]))
        if self.gen == "G2":
            for face in faces:
                self._latch(face, pb.LATCH_ACTION_OPEN)
            if not (yield from self._wait_latches(pb.LATCH_OPEN, faces, SMA_WAIT_S)):
                raise PhaseFailed(*self.waiting)
            # Paper III-D: forward moves with the latches open; the wiggles come after the
            # latches are allowed to close (the latch phase).
            yield from self._press(*self.press_from, wiggle=False)
            self._end(pb.METHOD_INVERSE_KINEMATICS,
                      "pressed past contact with the latches open (G2 is blind here)")
            return
        for attempt in range(SHORT_TRIES):
            self._wait_for(pb.REASON_PINS_NOT_SEATED, attempt, SHORT_TRIES)
            if attempt:
                yield from self._move_face(self.press_from[0], required=False)
            yield from self._press(*self.press_from)
            if self._latched():
                self._end(pb.METHOD_WIGGLE, f"latched on press {attempt + 1}")
                return
        raise PhaseFailed(pb.REASON_PINS_NOT_SEATED, SHORT_TRIES, SHORT_TRIES)

    # ------------------------------------------------------------------ latch
    def _latch_phase(self) -> Script:
        self._begin(pb.LATCH, pb.METHOD_LATCHING)
        faces = self.faces
        if self.gen == "G2":
            for attempt in range(SHORT_TRIES):
                for face in faces:
                    self._latch(face, pb.LATCH_ACTION_CLOSE)
                start = self.now
                self._wait_for(pb.REASON_NOT_LATCHED, attempt, SHORT_TRIES)
                while self.now - start < LATCH_WAIT_S and not self._latched():
                    yield
                # Paper III-D: "after the latches are allowed to close, it is beneficial
                # to add orthogonal perturbations ("wiggling") to ensure a proper fit".
                if not self._latched():
                    yield from self._wiggle(self.pressed_at)
                if self._latched():
                    break
                # Still not latched: the pins were not home. Open, press again, close.
                for face in faces:
                    self._latch(face, pb.LATCH_ACTION_OPEN)
                if not (yield from self._wait_latches(pb.LATCH_OPEN, faces, SMA_WAIT_S)):
                    raise PhaseFailed(*self.waiting)
                yield from self._move_face(self.press_from[0], required=False)
                yield from self._press(*self.press_from, wiggle=False)
        start = self.now
        self._wait_for(pb.REASON_LATCH_UNCONFIRMED, 0.0, 0.0)
        while not self._confirmed():
            if self.now - start > CONFIRM_S:
                if not self._latched():
                    raise PhaseFailed(pb.REASON_NOT_LATCHED, SHORT_TRIES, SHORT_TRIES)
                raise PhaseFailed(pb.REASON_LATCH_UNCONFIRMED)
            yield
        # Latched: stop pressing, then give way to the latch for a moment (hold
        # where the joints are, again and again) so that the joints settle
        # where the closed chain puts them rather than fight it. The robot has
        # one more connection.
        start = next_hold = self.now
        while self.now - start < RELAX_S:
            if self.now >= next_hold:
                self._hold(self.chains[self.moving].module_ids)
                next_hold += RELAX_EVERY_S
            yield
        self._hold(self.chains[self.moving].module_ids)
        self._change_topology(self.moving_face, self.target_face, joined=True)
        self._end(pb.METHOD_LATCHING, "latched, confirmed by the latch sensors and the IR")

    def _confirmed(self) -> bool:
        """Latched by the latch sensors, and the IR agrees (paper III-C, IV-C)."""
        if not self._latched():
            return False
        assert self.ir is not None
        peak = self.ir.peak(self.now - 0.5)
        if self.gen == "G2":
            # G2's recessed parts are blind at contact: docked plates read nothing.
            return bool(peak) and max(peak.values()) < IR_SEEN_COUNTS
        # G3: docked plates see each other at full strength, and say who they are.
        peer = self.contacts.get(self.moving_face)
        return (bool(peak) and min(peak.values()) >= DOCKED_COUNTS
                and (peer is None or peer[0] == self.target))

    # ---------------------------------------------------------------- release
    def _release(self) -> Script:
        self._begin(pb.RELEASE, pb.METHOD_RELEASE)
        face = self.task.release
        undock = face in self.faces
        if undock and self.topology.would_split(self.moving_face) \
                and not self.task.allow_split:
            raise PhaseFailed(pb.REASON_RELEASE_SPLITS)
        faces = list(self.faces) if undock else [face]
        for f in faces:
            self._latch(f, pb.LATCH_ACTION_OPEN)
        if not (yield from self._wait_latches(pb.LATCH_OPEN, faces, SMA_WAIT_S,
                                              pb.REASON_LATCH_STUCK)):
            raise PhaseFailed(*self.waiting)
        if undock:
            t_m, _ = self._poses()
            yield from self._move_face(t_m @ transform((-BACK_OFF_M, 0.0, 0.0)), required=False)
            self._change_topology(self.moving_face, self.target_face, joined=False)
        else:
            # The released chain now hangs off the moving chain: one longer arm,
            # whose new tip (the released plate) backs away from its frame.
            grown = self._grown_chain()
            theta = DHChain.join_angles(self._theta(self.chains[self.moving]),
                                        self._theta(self.chains[self.target]))
            tip = grown.fk(theta)
            result = self._ik(grown, tip @ transform((-BACK_OFF_M, 0.0, 0.0)), list(theta))
            mover, target = self.chains[self.moving], self.chains[self.target]
            n_m = len(mover.module_ids)
            targets = dict(zip(mover.module_ids, (float(t) for t in result.theta[:n_m])))
            # The joined chain walks the target chain backwards (join_angles' inverse).
            targets.update(zip(target.module_ids,
                               (float(t) for t in DHChain.reverse_angles(result.theta[n_m:]))))
            yield from self._move(targets)
            self._change_topology(face, (0, 0), joined=False)
        for f in faces:
            self._latch(f, pb.LATCH_ACTION_CLOSE)
        self._end(pb.METHOD_RELEASE, "latch opened and the plate moved away")

    def _grown_chain(self) -> DHChain:
        mover, target = self.chains[self.moving], self.chains[self.target]
        return mover.join(target, self.orientation)
