"""Fakes for the docking's unit tests: the robot bus in one process, a clock the test advances,
and modules that answer as nominal firmware would.

* :class:`FakeClock`: the control tick's time, advanced by the test (20 ms a tick).
* :class:`FakeBus`: the coordinator's real :class:`~bus.port.RobotBusPort` on a private
  ``local`` channel. Every frame on the bus is kept decoded (``frames``), as a bus log
  would show it; tests read what the coordinator sent with :meth:`FakeBus.sent` and
  inject typed messages with :meth:`FakeBus.inject` (stamped by the fake clock, sent
  under the module's own key, so the catalogue's checks apply as on the real bus).
* :class:`FakeModules`: what the modules would answer, with nothing of the world but
  the declared chains: joints that move to their commands at the commanded speed
  (or stick), latches that open and close, and the nominal IR between the two
  docking plates. Tests choose when the pins seat and what the IR sees.
* :func:`setup` builds a :class:`~coordinator.docking.context.DockContext` from a
  shipped scenario exactly as a module's coordinator role does (the flash image of
  ``deploy/flash.py``, the port, a debug channel); :func:`run_phase` steps one phase
  a tick at a time until it ends.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from google.protobuf.message import Message

from bus.catalogue import (IR_SAMPLES, JOINT_COMMAND, JOINT_STATE, LATCH_COMMAND, LATCH_REPORT,
                           SLOT_ASSIGN, Topic, topic_of_key)
from bus.decoding import decode
from bus.flash import Face, FirmwareConfig
from bus.node import Node
from bus.port import RobotBusPort
from bus.proto import polybot_pb2 as pb
from bus.transport import Transport, open_transport
from coordinator.debug import DebugChannel
from coordinator.docking import Dock
from coordinator.docking.context import DockContext
from coordinator.docking.phase import Phase, PhaseResult, Running, Tick
from coordinator.docking.robot_model import RobotModel
from coordinator.kinematics import solve_ik
from deploy.flash import module_configs
from physics.parts.datasheet import datasheet
from physics.parts.geometry import invert, matrix_from_quat, transform
from physics.parts.ir_model import intensity_matrix, nominal_plate
from physics.parts.ir_parts import adc
from physics.parts.mating import mated_pose, nearest_orientation, offset_of, offset_transform
from physics.scenario import Scenario, load_scenario
from physics.trial import trial_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
CONTROL_PERIOD_S = 0.02     # the modules' control tick (scenario [time] control_period_ms)
_channels = itertools.count()


class FakeClock:
    """The control tick's time (s), advanced only by the test."""

    def __init__(self, period_s: float = CONTROL_PERIOD_S) -> None:
        self.period_s = period_s
        self.ticks = 0

    @property
    def now(self) -> float:
        return self.ticks * self.period_s

    @property
    def now_ns(self) -> int:
        return self.ticks * int(round(self.period_s * 1e9))

    def advance(self) -> float:
        self.ticks += 1
        return self.now


class FakeBus:
    """The robot bus in one process (see the module doc); ``coordinator`` is the role's module."""

    def __init__(self, robot: str, coordinator: int, clock: FakeClock) -> None:
        self.robot, self.clock = robot, clock
        self._channel = f"docking-fake-{next(_channels)}"
        self._transports: list[Transport] = []
        self.node = Node(self._open(), robot, coordinator, name="coordinator")
        self.port = RobotBusPort(self.node, lockstep=True)
        self.frames: list[tuple[Topic, Message]] = []
        self.debug: list[pb.CoordinatorDebug] = []
        self.debug_stamps_ns: list[int] = []     # when each debug message came (fake clock)
        self._modules: dict[int, Node] = {}
        self._open().subscribe(f"polybot/{robot}/bus/**", self._record)

    def _open(self) -> Transport:
        transport = open_transport("local", channel=self._channel)
        self._transports.append(transport)
        return transport

    def _record(self, key: str, payload: bytes) -> None:
        topic = topic_of_key(key)
        assert topic is not None, f"a frame outside the catalogue: {key}"
        self.frames.append((topic, decode(topic, payload)))

    def record_debug(self, msg: pb.CoordinatorDebug) -> None:
        """The debug channel's sink (beside the bus in real runs)."""
        self.debug.append(msg)
        self.debug_stamps_ns.append(self.clock.now_ns)

    def inject(self, topic: Topic, msg: Message, src: int, **ids: int) -> None:
        """Send ``msg`` as module ``src`` would, stamped now: the port takes it next tick."""
        node = self._modules.get(src)
        if node is None:
            node = self._modules[src] = Node(self._open(), self.robot, src, name=f"module{src}")
        node.stamp_ns = self.clock.now_ns
        node.publish(topic, msg, **ids)

    def take(self) -> list[tuple[Topic, Message]]:
        """This tick's messages for the coordinator, as its firmware loop reads them."""
        self.node.stamp_ns = self.clock.now_ns
        return self.port.receive(self.clock.now_ns)

    def sent(self, topic: Topic) -> list[Message]:
        """Every ``topic`` frame on the bus so far, in order."""
        return [msg for t, msg in self.frames if t is topic]

    def ik_goals(self) -> list[np.ndarray]:
        """The face poses the coordinator asked IK for (its debug channel's moves)."""
        out = []
        for d in self.debug:
            if d.event == pb.DEBUG_MOVE:
                g = d.ik_goal
                pose = np.eye(4)
                pose[:3, :3] = matrix_from_quat((g.qw, g.qx, g.qy, g.qz))
                pose[:3, 3] = (g.px, g.py, g.pz)
                out.append(pose)
        return out

    def close(self) -> None:
        for transport in self._transports:
            transport.close()


@dataclass
class FakeModules:
    """The modules' answers (see the module doc), every control tick through :meth:`step`.

    ``world`` is the robot as the fake modules have it: the flashed configuration,
    or one whose frames differ from it (the target where the robot does not believe it).
    Each joint moves at its command's speed, one joint independently of the others
    (a face swings off the line between two goals, as on the real modules).
    ``seated(offset)`` says, from the plates' true optics offset (target frame), when
    the pins are home once the face rests there (a closed or passive latch then
    latches); ``sees(offset)`` when the IR gets through; ``ir`` whether sets come at all.
    ``rests``: a closing G2 latch whose legs meet pins pressed into the holes but not home
    rests on them (reports closing) until they seat, as the real latch does. ``blocks``:
    a body in the way; a tick's motion that would put the moving plate where
    ``blocks(offset)`` is undone, so the joints stall there.
    """

    bus: FakeBus
    world: FirmwareConfig
    angles: dict[int, float]
    stuck: set[int] = field(default_factory=set)
    latch_open_s: float = 1.0
    latch_close_s: float = 0.5
    opens: bool = True
    seated: Callable[[np.ndarray], bool] = lambda offset: pressed(offset)
    sees: Callable[[np.ndarray], bool] = lambda offset: True
    ir: bool = True
    rests: bool = False
    blocks: Callable[[np.ndarray], bool] | None = None

    def __post_init__(self) -> None:
        task = self.world.task
        self.moving, self.target = (task.moving, 1), (task.target, task.target_face)
        self.model = RobotModel(self.world, task.moving, task.target, self.target)
        self.passive = datasheet(self.world.generation).latch.passive
        self.targets = dict(self.angles)
        self.speeds = {m: self.world.task.max_speed_rad_s for m in self.angles}
        self.slots: dict[Face, int] = {}
        self.latches: dict[Face, int] = {}
        self._latch_due: dict[Face, tuple[float, int]] = {}
        self._seen = 0
        self._ticks = 0
        self._plate = nominal_plate(self.world.generation)

    # ---------------------------------------------------------------- truth
    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """The moving and the target plate's true world poses."""
        return self.model.poses(self.angles)

    def offset(self) -> np.ndarray:
        """The moving plate's true optics offset in the target plate's frame (physical)."""
        t_m, t_t = self.poses()
        return offset_of(invert(t_t) @ t_m)

    def place(self, gap: float, lateral: tuple[float, float] = (0.0, 0.0)) -> None:
        """Put the moving face mated on the target, ``gap`` apart (the joints are there)."""
        t_m, t_t = self.poses()
        goal = mated_pose(t_t @ transform((0.0, *lateral)), nearest_orientation(t_m, t_t), gap)
        chain = self.model.mover
        result = solve_ik(chain, goal, [self.angles[m] for m in chain.module_ids],
                          mode="planar" if self.world.planar else "pose")
        assert result.converged, "the fake cannot place the face there"
        self.angles.update(zip(chain.module_ids, (float(t) for t in result.theta)))
        self.targets = dict(self.angles)

    def at_rest(self) -> bool:
        """Every joint where it was sent (or stuck): the face no longer moves."""
        return all(m in self.stuck or abs(self.angles[m] - t) < 1e-12
                   for m, t in self.targets.items())

    # ---------------------------------------------------------------- a tick
    def step(self, now: float) -> None:
        """Act on the commands the coordinator sent before now, move, and report."""
        new = self.bus.frames[self._seen:]
        self._seen = len(self.bus.frames)
        for topic, msg in new:
            if topic is JOINT_COMMAND:
                self.targets[msg.target_module] = msg.angle_rad
                self.speeds[msg.target_module] = msg.max_speed_rad_s
            elif topic is SLOT_ASSIGN:
                self.slots[(msg.target_module, msg.face)] = msg.slot
            elif topic is LATCH_COMMAND:
                self._command_latch((msg.target_module, msg.face), msg.action, now)
        dt = self.bus.clock.period_s
        before = dict(self.angles) if self.blocks is not None else None
        for m, target in self.targets.items():
            if m not in self.stuck:
                step = self.speeds[m] * dt
                self.angles[m] += max(-step, min(step, target - self.angles[m]))
        if before is not None and self.blocks(self.offset()):
            self.angles = before
        if self._ticks % self.world.state_every_ticks == 0:
            for m in sorted(self.angles):
                self.bus.inject(JOINT_STATE, pb.JointState(
                    angle_rad=self.angles[m], target_rad=self.targets[m]), src=m)
        self._latch_tick(now)
        self._ir()
        self._ticks += 1

    def _command_latch(self, face: Face, action: int, now: float) -> None:
        if action == pb.LATCH_ACTION_OPEN and self.opens:
            self._report(face, pb.LATCH_OPENING)
            self._latch_due[face] = (now + self.latch_open_s, pb.LATCH_OPEN)
        elif action == pb.LATCH_ACTION_CLOSE:
            self._report(face, pb.LATCH_CLOSING)
            self._latch_due[face] = (now + self.latch_close_s, pb.LATCH_CLOSED_EMPTY)

    def _latch_tick(self, now: float) -> None:
        for face in (self.moving, self.target):
            if face not in self.latches:
                self._report(face, pb.LATCH_CLOSED_EMPTY)
        for face, (due, state) in list(self._latch_due.items()):
            if now >= due:
                del self._latch_due[face]
                if not (state == pb.LATCH_CLOSED_EMPTY and self.rests
                        and self.offset()[0] <= 0.0 and not self.seated(self.offset())):
                    self._report(face, state)
        # A closed (or passive) latch holds the pins once they rest home.
        closed = {pb.LATCH_CLOSED_EMPTY, pb.LATCH_CLOSING} if not self.passive else {
            pb.LATCH_CLOSED_EMPTY}
        if self.at_rest() and self.seated(self.offset()):
            for face in (self.moving, self.target):
                if self.latches.get(face) in closed and face not in self._latch_due:
                    self._report(face, pb.LATCH_LATCHED)

    def _report(self, face: Face, state: int) -> None:
        if self.latches.get(face) != state:
            self.latches[face] = state
            self.bus.inject(LATCH_REPORT, pb.LatchReport(face=face[1], state=state), src=face[0])

    def _ir(self) -> None:
        """Each slotted docking face's sample set of the other face's slot (nominal plates)."""
        if not self.ir or self.moving not in self.slots or self.target not in self.slots:
            return
        t_m, t_t = self.poses()
        offset = offset_of(invert(t_t) @ t_m)
        visible = self.sees(offset)
        # No contact forces here: a face pressed past contact reads as at contact.
        t_m = t_t @ offset_transform([max(0.0, offset[0]), *offset[1:]])
        for receiver, t_r, emitter, t_e in ((self.moving, t_m, self.target, t_t),
                                            (self.target, t_t, self.moving, t_m)):
            light = intensity_matrix(self._plate, t_e, self._plate, t_r) if visible else 0.0
            values = adc(np.zeros((4, self._plate.layout.n_detectors)) + light)
            self.bus.inject(IR_SAMPLES, pb.IrSampleSet(
                face=receiver[1], slot=self.slots[emitter], n_detectors=values.shape[1],
                values=[int(v) for v in values.reshape(-1)]), src=receiver[0])


@dataclass
class Rig:
    """One docking's fakes: the clock, the bus, the modules and the coordinator's context."""

    clock: FakeClock
    bus: FakeBus
    modules: FakeModules
    ctx: DockContext
    config: FirmwareConfig
    dock: Dock | None = None

    def tick(self) -> Tick:
        """One control tick: the modules act and report, the coordinator takes its messages in."""
        now = self.clock.advance()
        self.modules.step(now)
        tick = Tick(now, self.bus.take())
        self.ctx.observe(tick)
        return tick

    def run(self, timeout_s: float = 120.0) -> int:
        """Tick the whole docking script (``dock``) until its mission ends; its MissionState."""
        assert self.dock is not None, "setup(..., script=True) builds the script"
        end = self.clock.now + timeout_s
        while self.dock.state == pb.MISSION_RUNNING and self.clock.now < end:
            now = self.clock.advance()
            self.modules.step(now)
            self.dock.tick(now, self.bus.take())
        return self.dock.state

    def warm_up(self) -> None:
        """Until the coordinator has every joint it needs (the script waits for this too)."""
        while not self.ctx.model.needed <= set(self.ctx.angles):
            self.tick()

    def resume(self) -> None:
        """What the script does when it resumes past long range: the mating orientation
        from the model, and the faces' slots."""
        self.ctx.orientation = nearest_orientation(*self.ctx.poses())
        self.ctx.ir.start(self.ctx.now, self.ctx.orientation)

    def close(self) -> None:
        self.bus.close()


def pressed(offset: np.ndarray, within_m: float = 0.002) -> bool:
    """Plates pressed 2 mm past contact, centred within ``within_m``: the pins are home.

    (The fake has no contact forces: a press past contact goes on through.)"""
    return bool(offset[0] <= -0.002 and math.hypot(offset[1], offset[2]) <= within_m)


def flashed(scenario: str, trial: int | None = None, **task: object
            ) -> tuple[Scenario, FirmwareConfig]:
    """A shipped scenario (or its tuning-stream ``trial``: the start's joint jitter and frame
    draws) and its coordinator's flash image (``task`` overrides the [task])."""
    sc = load_scenario(SCENARIOS / f"{scenario}.toml")
    if trial is not None:
        sc = trial_scenario(sc, trial, "tuning")
    if task:
        sc = dataclasses.replace(sc, task=dataclasses.replace(sc.task, **task))
    return sc, module_configs(sc)[0].firmware


def setup(scenario: str, *, world: Callable[[FirmwareConfig], FirmwareConfig] | None = None,
          declared: Callable[[FirmwareConfig], FirmwareConfig] | None = None,
          profile: dict[str, object] | None = None, task: dict[str, object] | None = None,
          script: bool = False, trial: int | None = None, **modules: object) -> Rig:
    """The fakes and a DockContext for a shipped scenario, built as the coordinator role does.

    ``declared`` changes the flash image itself (the robot and the fake modules alike);
    ``world`` turns it into the fake modules' robot alone (e.g. a target frame off its
    declared pose); ``profile`` overrides docking-profile constants (shorter waits for
    speed; the context and its IR link read the one profile); ``script``: the whole :class:`~coordinator.docking.Dock` (its ``ctx`` is
    the rig's); ``trial``: start where that tuning-stream trial starts (:func:`flashed`);
    ``modules`` are :class:`FakeModules` options.
    """
    sc, config = flashed(scenario, trial, **(task or {}))
    if declared:
        config = declared(config)
    clock = FakeClock(sc.time.control_period_ms / 1000)
    bus = FakeBus(config.robot, config.module_id, clock)
    angles = {link.module_id: math.radians(link.joint_deg) for c in sc.chains
              for link in c.segments}
    fake = FakeModules(bus, world(config) if world else config, angles, **modules)
    bus.port.listen(JOINT_STATE)        # the coordinator role listens to the joint states
    debug = DebugChannel(bus.record_debug)
    dock = Dock(config, 1, bus.port, debug=debug) if script else None
    if dock is not None:
        ctx = dock.ctx
    else:
        ctx = DockContext(config, epoch=1, port=bus.port, debug=debug)
        ctx.listen()
    if profile:
        ctx.profile = dataclasses.replace(ctx.profile, **profile)
        ctx.ir.profile = ctx.profile
    return Rig(clock, bus, fake, ctx, config, dock)


@pytest.fixture
def rigs() -> Iterator[Callable[..., Rig]]:
    """``rigs(scenario, **setup options)``: a warmed-up rig, closed after the test."""
    made: list[Rig] = []

    def make(scenario: str, **options: object) -> Rig:
        rig = setup(scenario, **options)
        made.append(rig)
        rig.warm_up()
        return rig

    yield make
    for rig in made:
        rig.close()


def at_medium_end(rigs: Callable[..., Rig], scenario: str, **options: object) -> Rig:
    """A rig whose faces are centred at the profile's medium-range end gap (G3: 1 mm)."""
    rig = rigs(scenario, **options)
    rig.modules.place(max(rig.ctx.profile.medium_end_gap_m, 0.001))
    for _ in range(rig.config.state_every_ticks):
        rig.tick()
    rig.resume()
    return rig


def run_phase(rig: Rig, phase: Phase, timeout_s: float = 120.0) -> PhaseResult:
    """Step ``phase`` once a control tick (as the script does) until it ends or time runs out."""
    ctx = rig.ctx
    ctx.begin(phase.phase, phase.method(ctx))
    end = rig.clock.now + timeout_s
    while rig.clock.now < end:
        result = phase.step(ctx, rig.tick())
        if not isinstance(result, Running):
            return result
    raise AssertionError(f"phase {phase.phase} still running after {timeout_s} s "
                         f"(waiting for {ctx.waiting})")


def shifted(chain: str, by: np.ndarray | tuple[float, float, float]
            ) -> Callable[[FirmwareConfig], FirmwareConfig]:
    """A robot whose chain ``chain`` sits ``by`` (metres, world axes) off its base."""
    def apply(config: FirmwareConfig) -> FirmwareConfig:
        chains = tuple(dataclasses.replace(c, base_position_m=tuple(
                           float(p + d) for p, d in zip(c.base_position_m, by)))
                       if c.name == chain else c for c in config.chains)
        return dataclasses.replace(config, chains=chains)
    return apply



__all__ = ["FakeBus", "FakeClock", "FakeModules", "Rig", "flashed",
           "pressed", "rigs", "run_phase", "setup", "shifted"]
