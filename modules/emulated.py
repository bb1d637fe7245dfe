"""The hardware interface implemented over the hardware plane.

Each control tick this module's part of the physics server's
:data:`~bus.catalogue.SENSES` frame fills the wires (encoder counts, the sim
clock that drives the local oscillator); :meth:`EmulatedSegment.flush` sends
the motor drive back.
"""

from __future__ import annotations

from operator import attrgetter

from bus.catalogue import DRIVE
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from modules.hardware import (Clock, FaceLink, IrHardware, Joint, LatchHardware, LatchReading,
                              SegmentHardware)

# A module's part of the frame read by one C call, not an attribute load a field
_SENSE_FIELDS = attrgetter("clock_offset_s", "clock_rate", "encoder_counts", "photo_id",
                           "photo_counts", "latches", "ir_rx")


class EmulatedClock(Clock):
    """local = offset + rate * sim time; the oscillator's figures come in each tick's wires."""

    def __init__(self) -> None:
        self.offset_s = 0.0
        self.rate = 1.0
        self.sim_s = 0.0

    def now(self) -> float:
        return self.offset_s + self.rate * self.sim_s

    def local_ns_at(self, sim_ns: int) -> int:
        """What this clock read at sim time ``sim_ns`` (the CAN controller's rx stamp)."""
        return int(round(self.offset_s * 1e9 + self.rate * sim_ns))


class EmulatedJoint(Joint):
    def __init__(self, counts_per_rev: int) -> None:
        self._cpr = counts_per_rev
        self.counts = 0
        self.setpoint_rad = 0.0
        self.torque_limit_nm = 0.0
        self.driven = False

    @property
    def counts_per_rev(self) -> int:
        return self._cpr

    def read_encoder(self) -> int:
        return self.counts

    def drive(self, setpoint_rad: float, torque_limit_nm: float) -> None:
        self.setpoint_rad, self.torque_limit_nm, self.driven = setpoint_rad, torque_limit_nm, True


class EmulatedIr(IrHardware):
    """Pulses and requests wait as plain tuples; the tick's :class:`~bus.proto.polybot_pb2.Drive`
    takes them once, as its packed arrays (one ``extend`` an array, not a message each)."""

    def __init__(self) -> None:
        self.pulses: list[tuple[int, int, int, int]] = []     # face, emitter, on, off (local ns)
        self.requests: list[tuple[int, int, int, int]] = []   # id, face, detector, at (local ns)
        self.returned: list[tuple[int, int]] = []

    def pulse(self, face: int, emitter: int, on_local_ns: int, off_local_ns: int) -> None:
        self.pulses.append((face, emitter, on_local_ns, off_local_ns))

    def sample(self, request_id: int, face: int, detector: int, at_local_ns: int) -> None:
        self.requests.append((request_id, face, detector, at_local_ns))

    def levels(self) -> list[tuple[int, int]]:
        return self.returned


class EmulatedLatches(LatchHardware):
    def __init__(self) -> None:
        self.currents = {0: 0.0, 1: 0.0}
        self.readings = {f: LatchReading(0.0, 25.0, 0.0, False) for f in (0, 1)}

    def drive(self, face: int, current_a: float) -> None:
        self.currents[face] = current_a

    def read(self, face: int) -> LatchReading:
        return self.readings[face]


class EmulatedLink(FaceLink):
    def __init__(self) -> None:
        self.outgoing: list[pb.IrMessage] = []
        self.incoming: list[tuple[int, bytes, int]] = []

    def send(self, face: int, payload: bytes) -> None:
        self.outgoing.append(pb.IrMessage(face=face, payload=payload[:4]))

    def heard(self) -> list[tuple[int, bytes, int]]:
        return self.incoming


class EmulatedSegment(SegmentHardware):
    def __init__(self, node: Node, module_id: int, counts_per_rev: int) -> None:
        self.node, self.module_id = node, module_id
        self.joint = EmulatedJoint(counts_per_rev)
        self.clock = EmulatedClock()
        self.ir = EmulatedIr()
        self.latches = EmulatedLatches()
        self.link = EmulatedLink()
        self.tick = 0
        self._frames_counted = 0

    def load(self, frame: pb.SenseFrame, sense: pb.Sense) -> None:
        """Latch this tick's wires: this module's part of the tick's frame."""
        self.tick = frame.tick
        clock = self.clock
        (clock.offset_s, clock.rate, self.joint.counts, photo_id, photo_counts, latches,
         ir_rx) = _SENSE_FIELDS(sense)
        clock.sim_s = frame.header.stamp_ns / 1e9
        self.ir.returned = list(zip(photo_id, photo_counts)) if photo_id else []
        for ls in latches:
            if ls.face <= 1:
                self.latches.readings[ls.face] = LatchReading(ls.position, ls.temperature_c,
                                                              ls.current_a, ls.engaged)
        self.link.incoming = [(m.face, bytes(m.payload), m.detector) for m in ir_rx]

    def flush(self) -> None:
        """Send the motor drive for this tick (last, after the module's bus traffic).

        It also carries how many CAN frames the module's transceiver sent
        during the tick, which lockstep over CAN counts on (bus/can/lockstep.py).
        """
        j = self.joint
        frames = self.node.transport.frames_sent()
        bus_frames, self._frames_counted = frames - self._frames_counted, frames
        # Field by field, repeated fields only when they have items: the same bytes as
        # Drive(**fields), at a fraction of upb's cost for keywords.
        drive = pb.Drive()
        drive.tick, drive.setpoint_rad, drive.torque_limit_nm = (
            self.tick, j.setpoint_rad, j.torque_limit_nm)
        drive.bus_frames = bus_frames
        if self.link.outgoing:
            drive.ir_tx.extend(self.link.outgoing)
        if self.ir.pulses:      # the tuples turned into the four arrays, entry i pulse i
            face, emitter, on, off = zip(*self.ir.pulses)
            drive.pulse_face.extend(face)
            drive.pulse_emitter.extend(emitter)
            drive.pulse_on_local_ns.extend(on)
            drive.pulse_off_local_ns.extend(off)
        if self.ir.requests:
            sid, face, detector, at = zip(*self.ir.requests)
            drive.sample_id.extend(sid)
            drive.sample_face.extend(face)
            drive.sample_detector.extend(detector)
            drive.sample_at_local_ns.extend(at)
        for face, current in sorted(self.latches.currents.items()):
            if current:
                drive.latches.add(face=face, sma_current_a=current)
        self.node.publish(DRIVE, drive, module=self.module_id)
        self.ir.pulses, self.ir.requests, self.link.outgoing = [], [], []
