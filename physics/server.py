"""The physics server: steps MuJoCo and plays the real world for the modules.

Each control tick it sends every live module its wires in one frame
(:data:`SENSES`: each module's encoder and the sim clock), collects their
motor drives (:data:`DRIVE`), applies them in module-id order and steps
MuJoCo ``ticks_per_control`` times. In ``lockstep`` mode it waits for every
live module's drive before it advances; in ``realtime`` mode it keeps to the
wall clock and uses whatever drive arrived last. A module whose liveliness
token goes is dropped from the barrier and its motor holds the last setpoint
(a brake).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import mujoco
import numpy as np

from bus.catalogue import CAN_TICK, DRIVE, SENSES, SIM_CONTROL, SIM_STATUS, TRUTH, liveliness_key
from bus.errors import RunError
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from physics.connectors import ConnectorBank
from physics.light import LightField
from physics.model import build_model
from physics.scenario import Scenario
from physics.variation import module_hardware

log = logging.getLogger("polybot.physics")

MODES = ("lockstep", "realtime")
STATUS_PERIOD_S = 0.5
LATE_S = 1.0     # lockstep: a module this late for a tick is reported (it may be stalled)


class PhysicsServer:
    """One simulated world for one robot."""

    def __init__(self, node: Node, scenario: Scenario, mode: str = "lockstep",
                 *, expect_recorder: bool = False, expect_supervisor: bool = False,
                 can_ticks: bool = False, barrier_timeout_s: float = 20.0,
                 start_timeout_s: float = 60.0) -> None:
        if mode not in MODES:
            raise RunError(f"unknown mode {mode!r}; use one of: {', '.join(MODES)}")
        self.node, self.scenario, self.mode = node, scenario, mode
        self.built = build_model(scenario)
        self.model = self.built.model
        self.data = mujoco.MjData(self.model)
        self.index = self.built.index
        gen = scenario.generation
        self.counts_per_rad = gen.encoder_counts_per_rev / (2 * math.pi)
        self.hardware = module_hardware(scenario)
        # Gearbox backlash: the encoder sits on the motor (hall sensors), the
        # output follows the motor through a dead band of +-backlash/2.
        self.motor: dict[int, float] = {}
        self.output_target: dict[int, float] = {}
        for chain in scenario.chains:
            for seg in chain.segments:
                q = math.radians(seg.joint_deg)
                self.data.qpos[self.index.joint_qpos[seg.module_id]] = q
                self.data.ctrl[self.index.actuator[seg.module_id]] = q
                self.motor[seg.module_id] = self.output_target[seg.module_id] = q
        mujoco.mj_forward(self.model, self.data)
        # Per module, read each tick: its joint's qpos index, encoder bias and true clock.
        self._wires = {m: (self.index.joint_qpos[m], hw.encoder_bias_rad, hw.clock_offset_s,
                           1.0 + hw.clock_drift_ppm * 1e-6) for m, hw in self.hardware.items()}
        self.light = LightField(scenario, self.model, self.data, self.index, self.hardware)
        self.photo: dict[int, tuple[list[int], list[int]]] = {}   # module -> request ids, counts
        self.connectors = ConnectorBank(scenario, self.model, self.data, self.index,
                                        self.light.plates)
        self.ir_rx: dict[int, list[pb.IrMessage]] = {}
        self._limits: dict[int, float] = {}    # actuator -> the torque limit last written

        self.expected = set(scenario.module_ids)
        self.expect_recorder = expect_recorder
        self.expect_supervisor = expect_supervisor
        # Lockstep with the robot bus on CAN: say how many frames each module
        # sent during each tick (bus/can/lockstep.py).
        self.can_ticks = can_ticks and mode == "lockstep"
        # In lockstep the physics server runs at most `ack_lag` ticks ahead of
        # the supervisor's last ACK, so that a stop stamped `settle_s` after
        # the mission's end always arrives in time: the run then ends at the
        # same tick however the OS schedules the supervisor.
        self.ack_lag = max(1, int(scenario.time.settle_s * 1000 // scenario.time.control_period_ms))
        self.acked_tick = -1
        self.supervisor_live = False
        self.barrier_timeout_s = barrier_timeout_s
        self.start_timeout_s = start_timeout_s
        self.period_ns = int(round(scenario.time.control_period_ms * 1e6))
        self.substeps = scenario.ticks_per_control
        self.truth_every = max(1, round(scenario.time.truth_period_ms / scenario.time.control_period_ms))
        self.max_ticks = int(scenario.time.max_duration_s * 1e9 // self.period_ns)

        self.tick = 0
        self.live: set[int] = set()
        self.recorder_live = False
        self.drives: dict[int, pb.Drive] = {}
        self.last_drive: dict[int, pb.Drive] = {}
        self.stop_at_ns: int | None = None
        self.stop_reason = ""
        self.stop_late = False
        self.wall_start = 0.0
        self.state = pb.SIM_WAITING
        self._cond = threading.Condition()
        self._last_status = 0.0
        self.on_tick: Callable[[int], None] | None = None
        self.abort = threading.Event()   # set from a signal handler: stop at the next tick

        robot = scenario.robot
        node.guard_own(SENSES.key(robot), TRUTH.key(robot), SIM_STATUS.key(robot),
                       CAN_TICK.key(robot))
        node.subscribe(DRIVE, self._on_drive)
        node.subscribe(SIM_CONTROL, self._on_control)
        node.watch(liveliness_key(scenario.robot, "*", "*"), self._on_token)

    # -- inputs ---------------------------------------------------------------
    def _on_drive(self, msg: pb.Drive, key: str) -> None:
        module = msg.header.src
        with self._cond:
            if module not in self.expected:
                self.node.drop("drive", f"unknown module {module}", key)
                return
            self.last_drive[module] = msg
            if msg.tick == self.tick:
                self.drives[module] = msg
                # Wake the loop once the barrier is whole, not at every drive (a thread
                # switch each); a token that changes `live` wakes it on its own.
                if self.live <= self.drives.keys():
                    self._cond.notify_all()

    def _on_control(self, msg: pb.SimControl, key: str) -> None:
        if msg.command == pb.SIM_ACK:
            with self._cond:
                self.acked_tick = max(self.acked_tick, msg.tick)
                self._cond.notify_all()
            return
        if msg.command != pb.SIM_STOP:
            return
        with self._cond:
            now_ns = self.tick * self.period_ns
            at = msg.stop_at_ns if msg.stop_at_ns else now_ns
            if at < now_ns:
                self.stop_late, at = True, now_ns
            if self.stop_at_ns is None or at < self.stop_at_ns:
                self.stop_at_ns, self.stop_reason = at, msg.reason
            self._cond.notify_all()

    def _on_token(self, key: str, alive: bool) -> None:
        parts = key.split("/")
        role, ident = parts[-2], parts[-1]
        with self._cond:
            if role == "module" and ident.isdigit() and int(ident) in self.expected:
                if alive:
                    self.live.add(int(ident))
                else:
                    self.live.discard(int(ident))
                    if self.state == pb.SIM_RUNNING:
                        log.warning("module %s went away at tick %d; its motor holds its last "
                                    "setpoint", ident, self.tick)
            elif role == "recorder":
                self.recorder_live = alive
            elif role == "supervisor":
                self.supervisor_live = alive
            self._cond.notify_all()

    # -- outputs --------------------------------------------------------------
    def _publish_status(self, detail: str = "") -> None:
        sim_s = self.tick * self.period_ns / 1e9
        wall = time.monotonic() - self.wall_start if self.wall_start else 0.0
        self.node.publish(SIM_STATUS, pb.SimStatus(
            tick=self.tick, sim_time_s=sim_s, wall_time_s=wall,
            real_time_factor=sim_s / wall if wall > 0 else 0.0, state=self.state,
            live_modules=len(self.live), detail=detail, stop_late=self.stop_late))
        self._last_status = time.monotonic()

    def _publish_truth(self) -> None:
        msg = pb.Truth()
        quat = np.zeros(4)
        site_xpos, site_xmat = self.data.site_xpos.tolist(), self.data.site_xmat
        add_plate = msg.plates.add
        # Field by field (upb's add(**fields) costs twice that): the same bytes.
        for (module, face), sid in sorted(self.index.plate_sites.items()):
            plate = add_plate()
            plate.module_id, plate.face = module, face
            plate.px, plate.py, plate.pz = site_xpos[sid]
            mujoco.mju_mat2Quat(quat, site_xmat[sid])
            plate.qw, plate.qx, plate.qy, plate.qz = quat.tolist()
        qpos, qvel = self.data.qpos.tolist(), self.data.qvel.tolist()
        force = self.data.actuator_force.tolist()
        index = self.index
        add_joint = msg.joints.add
        for module in sorted(self.expected):
            joint = add_joint()
            joint.module_id, joint.angle_rad = module, qpos[index.joint_qpos[module]]
            joint.velocity_rad_s = qvel[index.joint_dof[module]]
            joint.torque_nm = force[index.actuator[module]]
        msg.connections.extend(self.connectors.connections())
        self.node.publish(TRUTH, msg)

    def _publish_senses(self) -> None:
        """Every live module's wires in one frame (one message a tick, not one a module)."""
        frame = pb.SenseFrame(tick=self.tick, period_ns=self.period_ns)
        qpos = self.data.qpos.tolist()
        add_sense, latches, counts_per_rad = frame.senses.add, self.connectors.sense, \
            self.counts_per_rad
        for module in sorted(self.live):
            qi, bias, offset_s, rate = self._wires[module]
            motor = qpos[qi] + self.motor[module] - self.output_target[module]
            sensed = motor + bias
            # Field by field, repeated fields only when they have items: upb's add(**fields)
            # costs several times that (the same bytes).
            part = add_sense()
            part.module, part.encoder_counts = module, int(round(sensed * counts_per_rad))
            part.clock_offset_s, part.clock_rate = offset_s, rate
            changed = latches(module)
            if changed:
                part.latches.extend(changed)
            heard = self.ir_rx.pop(module, None)
            if heard:
                part.ir_rx.extend(heard)
            photo = self.photo.pop(module, None)
            if photo is not None:
                part.photo_id.extend(photo[0])
                part.photo_counts.extend(photo[1])
        self.node.publish(SENSES, frame)

    def _publish_can_tick(self) -> None:
        """The frames each module put on the CAN bus during this tick, once all drives are in."""
        msg = pb.CanTick(tick=self.tick, offered_ns=self.tick * self.period_ns,
                         sent=[pb.CanSent(module=m, frames=d.bus_frames)
                               for m, d in sorted(self.drives.items()) if d.bus_frames])
        self.node.stamp_ns = (self.tick + 1) * self.period_ns   # the horizon of its release
        self.node.publish(CAN_TICK, msg)
        self.node.stamp_ns = self.tick * self.period_ns

    def _apply_light(self) -> None:
        """This tick's emitter pulses and detector samples (only this tick's drives)."""
        self.light.begin_tick(self.tick * self.period_ns / 1e9)
        drives = sorted(self.drives.items())
        for module, drive in drives:      # each array's entry i is pulse i (request i)
            if drive.pulse_face:
                self.light.add_pulses(module, zip(drive.pulse_face, drive.pulse_emitter,
                                                  drive.pulse_on_local_ns, drive.pulse_off_local_ns))
        for module, drive in drives:
            if drive.sample_id:
                self.photo[module] = self.light.sample(module, list(zip(
                    drive.sample_id, drive.sample_face, drive.sample_detector,
                    drive.sample_at_local_ns)))

    def _apply_faces(self) -> None:
        """This tick's SMA currents and face-to-face IR messages (only this tick's drives)."""
        for module in sorted(self.drives):
            drive = self.drives[module]
            self.connectors.set_currents(module, drive.latches)
            for receiver, heard in self.connectors.deliver(module, drive.ir_tx).items():
                self.ir_rx.setdefault(receiver, []).extend(heard)

    def _apply_drives(self) -> None:
        torque_max = self.scenario.generation.torque_limit
        self._apply_light()
        self._apply_faces()
        source = self.drives if self.mode == "lockstep" else self.last_drive
        ctrl, forcerange = self.data.ctrl, self.model.actuator_forcerange
        limits = self._limits
        for module in sorted(source):
            drive = source[module]
            act = self.index.actuator[module]
            # The drive board's servo closes on the (biased) encoder.
            motor = drive.setpoint_rad - self.hardware[module].encoder_bias_rad
            half = self.hardware[module].backlash_rad / 2
            out = self.output_target[module]
            out = min(max(out, motor - half), motor + half)
            self.motor[module], self.output_target[module] = motor, out
            ctrl[act] = out
            limit = min(drive.torque_limit_nm, torque_max)
            if limits.get(act) != limit:    # written only when it changes: most ticks it does not
                forcerange[act] = (-limit, limit)
                limits[act] = limit

    # -- the loop -------------------------------------------------------------
    def _wait(self, done: Callable[[], bool], timeout_s: float, timeout_error: Callable[[], str],
              while_waiting: Callable[[], None] | None = None) -> bool:
        """Wait under the lock until ``done()``; False if aborted, RunError on time-out."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not done():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RunError(timeout_error())
                if self.abort.is_set():
                    return False
                if while_waiting is not None:
                    self._cond.release()
                    try:
                        while_waiting()
                    finally:
                        self._cond.acquire()
                self._cond.wait(timeout=min(left, 0.1))
        return True

    def wait_for_participants(self) -> None:
        def everyone() -> bool:
            return (self.live >= self.expected
                    and (self.recorder_live or not self.expect_recorder)
                    and (self.supervisor_live or not self.expect_supervisor))

        def missing() -> str:
            others = [name for name, live, expected in (
                ("the recorder", self.recorder_live, self.expect_recorder),
                ("the supervisor", self.supervisor_live, self.expect_supervisor))
                if expected and not live]
            return (f"timed out after {self.start_timeout_s:.0f} s waiting for modules "
                    f"{sorted(self.expected - self.live)}"
                    f"{''.join(' and ' + o for o in others)}; check that their processes "
                    "started (see their log lines above)")

        def keep_telling() -> None:
            if time.monotonic() - self._last_status > STATUS_PERIOD_S:
                self._publish_status("waiting for modules")

        if not self._wait(everyone, self.start_timeout_s, missing, keep_telling):
            raise RunError("interrupted while waiting for modules")

    def _wait_supervisor(self) -> None:
        """Lockstep: stay within ``ack_lag`` ticks of the supervisor's last ACK."""
        self._wait(lambda: not self.supervisor_live or self.tick - self.acked_tick <= self.ack_lag,
                   self.barrier_timeout_s,
                   lambda: f"the supervisor did not acknowledge tick {self.tick - self.ack_lag} "
                           f"within {self.barrier_timeout_s:.0f} s")

    def _wait_barrier(self) -> None:
        since = time.monotonic()
        said = False

        def watchdog() -> None:
            """A module LATE_S late says so once (a stalled process; its token stays until
            its session's lease runs out)."""
            nonlocal said
            waited = time.monotonic() - since
            if waited >= LATE_S and not said:
                with self._cond:
                    late = sorted(self.live - set(self.drives))
                said = True
                log.warning("modules %s late for tick %d (%.1f s): waiting", late, self.tick,
                            waited)
                self._publish_status(f"late: modules {late} have not answered tick "
                                     f"{self.tick} for {waited:.1f} s")

        self._wait(lambda: self.live <= set(self.drives), self.barrier_timeout_s,
                   lambda: f"modules {sorted(self.live - set(self.drives))} did not answer tick "
                           f"{self.tick} within {self.barrier_timeout_s:.0f} s", watchdog)

    def _should_stop(self) -> bool:
        if self.abort.is_set():
            self.stop_reason = "interrupted"
            return True
        now_ns = self.tick * self.period_ns
        if self.stop_at_ns is not None and now_ns >= self.stop_at_ns:
            return True
        if self.tick >= self.max_ticks:
            self.stop_reason = self.stop_reason or "max_duration_s reached"
            return True
        return False

    def run(self) -> None:
        """Wait for every participant, then simulate until told to stop or out of time."""
        self.state = pb.SIM_WAITING
        self.wait_for_participants()
        self.state = pb.SIM_RUNNING
        self.wall_start = time.monotonic()
        self.node.stamp_ns = 0
        self._publish_status("running")
        self._publish_truth()
        while True:
            self.node.stamp_ns = self.tick * self.period_ns
            if self.mode == "lockstep" and self.expect_supervisor:
                self._wait_supervisor()
            with self._cond:
                self.drives = {}
            self._publish_senses()
            if self.mode == "lockstep":
                self._wait_barrier()
                if self.can_ticks:
                    self._publish_can_tick()
            else:
                target = self.wall_start + (self.tick + 1) * self.period_ns / 1e9
                delay = target - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            with self._cond:
                self._apply_drives()
            if self.connectors.guided:
                for _ in range(self.substeps):
                    self.connectors.guide(self.model.opt.timestep)
                    mujoco.mj_step(self.model, self.data)
            else:   # nothing to guide at any substep: clear last tick's push, step in one call
                self.connectors.guide(self.model.opt.timestep)
                mujoco.mj_step(self.model, self.data, self.substeps)
            self.connectors.step(self.tick * self.period_ns / 1e9)
            self.tick += 1
            self.node.stamp_ns = self.tick * self.period_ns
            if self.tick % self.truth_every == 0:
                self._publish_truth()
            if self.on_tick is not None:
                self.on_tick(self.tick)
            if time.monotonic() - self._last_status > STATUS_PERIOD_S:
                self._publish_status("running")
            with self._cond:
                stop = self._should_stop()
            if stop:
                break
        if self.tick % self.truth_every != 0:
            self._publish_truth()
        self.state = pb.SIM_FINISHED
        self._publish_status(self.stop_reason or "finished")

    @property
    def sim_time_s(self) -> float:
        return self.tick * self.period_ns / 1e9

