"""Every plate's latch, every candidate plate pair's pins, and the welds that hold them.

Candidate plates are the free ends of the chains (a chain's first and last
plate); every pair of them has a pin set (:class:`physics.connector.Connector`)
and an inactive weld declared in the model. Each control tick the bank
steps, for each pair close enough for the pins to meet, the pins and both
plates' latches with the pair's mating error and contact force; it switches
the weld on when a latch engages (snapping the plates into the seated pose
of the nearest of the four orientations) and off when it lets go. Every
other latch is stepped on its own. Face-to-face IR messages (G3) travel
between plates of a connected pair or within ``IR_MESSAGE_GAP_M``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from bus.proto import polybot_pb2 as pb
from physics.connector import Connector, ConnectorStatus
from physics.latch import SmaLatch, make_latch
from physics.model import ModelIndex, mount_weld_name
from physics.parts.geometry import within
from physics.parts.ir_model import PlacedPlate, place, placed_intensity
from physics.parts.mating import PlatePose, mated_rotation, mating_error
from physics.pins import CaptureModel, PinState
from physics.plates import Plate, bolted_pairs, candidate_pairs, plate_body, plate_site
from physics.scenario import Scenario
from physics.weld import WeldManager, body_geoms, normal_force_between, weld_name

log = logging.getLogger("polybot.physics")

IR_MESSAGE_GAP_M = 0.005        # "within a few millimetres" (issue 3); assumed 5 mm
OVERLAP_M = 0.005               # a negative gap beyond this is a plate behind the other, not on it
NEAR_LATERAL_M = 0.02           # pins only meet the other plate within this lateral offset
IR_MESSAGE_LATERAL_M = 0.010
IR_MESSAGE_TILT_RAD = math.radians(20)
# Pins in their chamfers guide the plates: a spring-damper toward the seated
# pose, across the plate and in rotation (assumed: 1 mm off pulls with 2 N).
# Pins past any jam slide down their bores, which pull harder (assumed: 1 mm
# off pushes back with 20 N). Seated pins are held by the bores themselves:
# the pair's weld stands in for them (a spring stiff enough for a bore is
# unstable at the 2 ms physics step), until the plates are pulled apart.
GUIDE = {"chamfer": (2000.0, 20.0, 2.0, 0.05), "bore": (20000.0, 100.0, 20.0, 0.2)}
# Pressed into the chamfers, the pins turn the press into a push toward
# seated: at the capture edge (3 mm, 8 degrees) as hard as the press itself.
PRESS_LEVER_M = 0.02            # pins about 20 mm off the plate's centre (assumed)
_GUIDED = (PinState.ENTERING, PinState.JAMMED, PinState.SLIDING)   # seated pins: the weld
_PINS_IN = (PinState.JAMMED, PinState.SLIDING, PinState.SEATED,
            PinState.STRAINED)   # engaged in each other's holes: a connection in the truth

_TRUTH_PINS = {PinState.APART: pb.PINS_APART, PinState.BLOCKED: pb.PINS_BLOCKED,
               PinState.ENTERING: pb.PINS_ENTERING, PinState.JAMMED: pb.PINS_JAMMED,
               PinState.SLIDING: pb.PINS_SLIDING, PinState.SEATED: pb.PINS_SEATED,
               PinState.STRAINED: pb.PINS_STRAINED}
_PINS = 0x9175

@dataclass
class _Pair:
    a: Plate
    b: Plate
    weld: str
    connector: Connector
    geoms_a: list[int]
    geoms_b: list[int]


class ConnectorBank:
    def __init__(self, scenario: Scenario, model: mujoco.MjModel, data: mujoco.MjData,
                 index: ModelIndex, plates_optics: dict) -> None:
        self.model, self.data, self.index = model, data, index
        self.sheet = scenario.generation
        self.generation = self.sheet.name
        self.dt = scenario.time.control_period_ms / 1000.0
        self.optics = plates_optics
        self.capture = CaptureModel()
        self.latches: dict[Plate, SmaLatch] = {
            (m, f): make_latch(self.generation) for m in scenario.module_ids for f in (0, 1)}
        self.currents: dict[Plate, float] = {p: 0.0 for p in self.latches}
        self.welds = WeldManager(model, data)
        self.pairs: list[_Pair] = []
        for a, b in candidate_pairs(scenario):
            rng = np.random.default_rng([scenario.seed, *a, *b, _PINS])
            self.pairs.append(_Pair(
                a, b, weld_name(plate_site(a), plate_site(b)),
                Connector(self.generation, rng, self.capture, self.latches[a], self.latches[b]),
                body_geoms(model, plate_body(a)), body_geoms(model, plate_body(b))))
        self._sent: dict[Plate, tuple[float, float, float, bool]] = {}
        self._raw: dict[Plate, tuple[float, float, float, bool]] = {}   # unrounded, last read
        # Latched chains' first plates, held on their frames' pins until their
        # latch opens; a released plate never re-mounts (the frame has no latch).
        self.mounts: dict[Plate, int] = {}
        for chain in scenario.chains:
            if chain.mount == "latched":
                plate = (chain.segments[0].module_id, 0)
                self.mounts[plate] = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY,
                                                       mount_weld_name(chain))
                self.latches[plate].hold_pins()
        self.guided: list[tuple[_Pair, int, PinState, float]] = []
        self._guide_prev: dict[int, np.ndarray] = {}
        self._pushed: set[int] = set()
        self.bolted: dict[Plate, Plate] = {}
        for a, b, _ in bolted_pairs(scenario):
            self.bolted[a], self.bolted[b] = b, a

    def _pose(self, plate: Plate) -> PlatePose:
        sid = self.index.plate_sites[plate]
        return PlatePose.of(self.data.site_xpos[sid], self.data.site_xmat[sid])

    def set_currents(self, module: int, latches: list[pb.LatchDrive]) -> None:
        for face in (0, 1):
            self.currents[(module, face)] = 0.0
        for drive in latches:
            if drive.face <= 1 and math.isfinite(drive.sma_current_a):
                self.currents[(module, drive.face)] = max(0.0, float(drive.sma_current_a))

    def step(self, stamp_s: float) -> None:
        """One control tick, after the physics steps: pins, latches, welds."""
        stepped: set[Plate] = set()
        guided: list[tuple[_Pair, int, PinState, float]] = []
        errors = {}
        reach = self.capture.params.pin_length_m + NEAR_LATERAL_M
        for pair in self.pairs:
            c = pair.connector
            if c.connected or c.held or within(
                    self.data.site_xpos[self.index.plate_sites[pair.a]].tolist(),
                    self.data.site_xpos[self.index.plate_sites[pair.b]].tolist(), reach):
                errors[id(pair)] = mating_error(self._pose(pair.a), self._pose(pair.b))
        for pair in sorted((p for p in self.pairs if id(p) in errors),
                           key=lambda p: errors[id(p)].gap_m):
            if pair.a in stepped or pair.b in stepped:
                continue
            e = errors[id(pair)]
            c = pair.connector
            near = (-OVERLAP_M <= e.gap_m <= self.capture.params.pin_length_m
                    and e.lateral_m < NEAR_LATERAL_M)
            if not (near or c.connected or c.held):
                continue
            # With the pins in their bores the weld carries part of the press: it counts.
            pull = self.welds.tension(pair.weld, self._pose(pair.a).normal)
            force = (normal_force_between(self.model, self.data, pair.geoms_a, pair.geoms_b)
                     + max(0.0, -pull))
            st = c.step(self.dt, e, force, (self.currents[pair.a], self.currents[pair.b]),
                        pull_n=pull)
            stepped.update((pair.a, pair.b))
            if st.pins in _GUIDED and not st.held:
                guided.append((pair, st.orientation, st.pins, force))
            self._hold(pair, st, stamp_s)
        self.guided = guided
        for plate, eq in list(self.mounts.items()):
            if plate in stepped:
                continue
            stepped.add(plate)
            if not self.latches[plate].step(self.dt, self.currents[plate], True).engaged:
                self.data.eq_active[eq] = 0
                del self.mounts[plate]
                log.info("%.2f s: plate %s released from its frame", stamp_s, plate)
        for plate, latch in self.latches.items():
            if plate in stepped or (self.currents[plate] == 0.0 and latch.at_rest):
                continue
            latch.step(self.dt, self.currents[plate], False)

    def _hold(self, pair: _Pair, st: ConnectorStatus, stamp_s: float) -> None:
        """The pair's weld is on while a latch holds the plates or the pins sit in their
        bores, at the seated pose of the orientation they entered in."""
        want = st.held or st.pins is PinState.SEATED
        if want and not self.welds.is_active(pair.weld):
            self.welds.activate(pair.weld, orientation=st.error.orientation)
            log.info("%.2f s: plate %s %s %s (orientation %d)", stamp_s, pair.a,
                     "latched to" if st.held else "seated on", pair.b, st.error.orientation)
        elif not want and self.welds.is_active(pair.weld):
            self.welds.deactivate(pair.weld)
            log.info("%.2f s: plate %s free of %s", stamp_s, pair.a, pair.b)

    def guide(self, dt: float) -> None:
        """Before each physics step: pins in their chamfers pull the plates toward seated.

        Without it nothing but friction holds pressed plates in line before a
        latch engages, and a hard press slides one off the other.
        """
        if not self.guided and not self._pushed:
            self._guide_prev.clear()
            return          # nothing pushed, nothing to push: most steps of a run
        for body in self._pushed:
            self.data.xfrc_applied[body] = 0.0
        self._pushed.clear()
        p = self.capture.params
        for pair, k, pins, press in self.guided:
            k_lin, c_lin, k_rot, c_rot = GUIDE["bore" if pins is PinState.SLIDING else "chamfer"]
            if pins is not PinState.SLIDING:
                k_lin += press / p.max_lateral_m
                k_rot += press * PRESS_LEVER_M / p.max_rotation_rad
            sa, sb = self.index.plate_sites[pair.a], self.index.plate_sites[pair.b]
            pa, pb_ = self.data.site_xpos[sa], self.data.site_xpos[sb]
            ra = self.data.site_xmat[sa].reshape(3, 3)
            rb = self.data.site_xmat[sb].reshape(3, 3)
            normal = ra[:, 0]
            d = pb_ - pa
            lateral = d - normal * float(normal @ d)
            err_r = ra @ mated_rotation(k) @ rb.T       # world rotation that seats b
            angle_axis = np.array([err_r[2, 1] - err_r[1, 2], err_r[0, 2] - err_r[2, 0],
                                   err_r[1, 0] - err_r[0, 1]]) / 2.0   # ~ axis * angle
            state = np.concatenate([lateral, angle_axis])
            prev = self._guide_prev.get(id(pair), state)
            rate = (state - prev) / dt
            self._guide_prev[id(pair)] = state
            force = -k_lin * lateral - c_lin * rate[:3]
            torque = k_rot * angle_axis + c_rot * rate[3:]
            for site, sign in ((sb, 1.0), (sa, -1.0)):
                body = int(self.model.site_bodyid[site])
                a0, a1, a2 = (self.data.site_xpos[site] - self.data.xipos[body]).tolist()
                f = sign * force
                f0, f1, f2 = f.tolist()
                arm_x_f = np.array([a1 * f2 - a2 * f1, a2 * f0 - a0 * f2, a0 * f1 - a1 * f0])
                self.data.xfrc_applied[body, :3] += f
                self.data.xfrc_applied[body, 3:] += sign * torque + arm_x_f   # as np.cross
                self._pushed.add(body)
        if not self.guided:
            self._guide_prev.clear()

    def sense(self, module: int) -> list[pb.LatchSense]:
        """The latch sensors of ``module`` that changed since they were last sent.

        The wires hold their level: a module keeps the last reading of each
        face until a new one comes (so idle latches cost nothing per tick).
        """
        out = []
        for face in (0, 1):
            plate = (module, face)
            latch = self.latches[plate]
            raw = (latch.position, latch.wire.temperature_c, self.currents[plate], latch.engaged)
            if self._raw.get(plate) == raw:
                continue    # the same sensors as last time: the same reading, already sent
            self._raw[plate] = raw
            reading = (round(float(raw[0]), 4), round(float(raw[1]), 2), raw[2], bool(raw[3]))
            if self._sent.get(plate) == reading:
                continue
            self._sent[plate] = reading
            out.append(pb.LatchSense(face=face, position=reading[0], temperature_c=reading[1],
                                     current_a=reading[2], engaged=reading[3]))
        return out

    def connections(self) -> list[pb.Connection]:
        """Plate pairs whose pins are in each other's holes, or held; a plate still on its
        frame's pins has module_b 0."""
        out = [pb.Connection(module_a=p.a[0], face_a=p.a[1], module_b=p.b[0], face_b=p.b[1],
                             held=p.connector.held, orientation=p.connector.orientation,
                             pins=_TRUTH_PINS[p.connector.pins.state])
               for p in self.pairs
               if p.connector.connected or p.connector.pins.state in _PINS_IN]
        out += [pb.Connection(module_a=m, face_a=f, module_b=0, face_b=0, held=True,
                              pins=pb.PINS_SEATED) for m, f in self.mounts]
        return out

    # -- face-to-face IR messages (G3) -----------------------------------------
    def deliver(self, module: int, messages: list[pb.IrMessage]) -> dict[int, list[pb.IrMessage]]:
        """Hand each message to the plate that touches the sending face."""
        out: dict[int, list[pb.IrMessage]] = {}
        if not self.sheet.ir.face_talk:
            return out  # G2's recessed parts see nothing at contact (paper III-D)
        for msg in messages:
            sender = (module, msg.face)
            for other in self._touching(sender):
                light = placed_intensity(self._placed(sender), self._placed(other))
                if not light[0].any():
                    continue   # a message rides on emitter 0's light: where it lights nothing, unheard
                detector = int(np.argmax(light[0]))
                out.setdefault(other[0], []).append(
                    pb.IrMessage(face=other[1], payload=bytes(msg.payload[:4]), detector=detector))
        return out

    def _placed(self, plate: Plate) -> PlacedPlate:
        sid = self.index.plate_sites[plate]
        return place(self.optics[plate], self.data.site_xpos[sid].tolist(),
                     self.data.site_xmat[sid].tolist())

    def _touching(self, sender: Plate) -> list[Plate]:
        """Plates that hear ``sender``: bolted to it in its chain, connected, or within a few mm."""
        out = [self.bolted[sender]] if sender in self.bolted else []
        for pair in self.pairs:
            if sender not in (pair.a, pair.b):
                continue
            other = pair.b if sender == pair.a else pair.a
            e = mating_error(self._pose(sender), self._pose(other))
            close = (-OVERLAP_M <= e.gap_m <= IR_MESSAGE_GAP_M
                     and e.lateral_m <= IR_MESSAGE_LATERAL_M
                     and e.tilt_rad <= IR_MESSAGE_TILT_RAD)
            if close or pair.connector.connected:
                out.append(other)
        return out
