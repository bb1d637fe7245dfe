"""The hardware interface a segment's firmware is written against.

It is deliberately small, like a board support package: the joint (encoder
in, motor drive out), the module's own clock, the faces' IR parts, latches
and face-to-face IR link. The emulator implements it
over the hardware plane (:mod:`modules.emulated`); a real board would
implement it over its drivers, and the firmware would not change.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass


class Joint(ABC):
    """The hinge: an incremental encoder and a position-servo motor drive."""

    @property
    @abstractmethod
    def counts_per_rev(self) -> int:
        """Encoder counts per output-shaft revolution."""

    @abstractmethod
    def read_encoder(self) -> int:
        """Encoder counts since power-up (0 = the angle at power-up calibration)."""

    @abstractmethod
    def drive(self, setpoint_rad: float, torque_limit_nm: float) -> None:
        """Command the motor drive board's servo for the coming tick."""


class Clock(ABC):
    """The module's own oscillator: its own offset and drift, never the sim clock."""

    @abstractmethod
    def now(self) -> float:
        """Local time in seconds."""


class IrHardware(ABC):
    """The faces' IR parts: emitters lit on a schedule, detectors sampled at set times.

    Times are the module's local clock, in nanoseconds. A level requested
    during one control tick is returned at the start of the next.
    """

    @abstractmethod
    def pulse(self, face: int, emitter: int, on_local_ns: int, off_local_ns: int) -> None:
        """Light ``emitter`` of ``face`` from ``on`` to ``off``."""

    @abstractmethod
    def sample(self, request_id: int, face: int, detector: int, at_local_ns: int) -> None:
        """Read ``detector`` of ``face`` (10-bit ADC) at ``at``."""

    @abstractmethod
    def levels(self) -> list[tuple[int, int]]:
        """(request id, ADC counts) of the samples taken since the last tick."""


@dataclass(frozen=True)
class LatchReading:
    position: float        # 0 closed .. 1 fully open
    temperature_c: float   # SMA wire
    current_a: float
    engaged: bool          # electrical contact through the pins: the plates are held


class LatchHardware(ABC):
    """Each face's SMA latch: a current source in, the latch's sensors out."""

    @abstractmethod
    def drive(self, face: int, current_a: float) -> None:
        """Set the SMA current of ``face`` for the coming tick."""

    @abstractmethod
    def read(self, face: int) -> LatchReading:
        """The latch of ``face`` as sensed at the start of this tick."""


class FaceLink(ABC):
    """Short face-to-face IR messages (G3): to a face that touches this one."""

    @abstractmethod
    def send(self, face: int, payload: bytes) -> None:
        """Send up to 4 bytes on ``face``'s emitter 0 during the coming tick."""

    @abstractmethod
    def heard(self) -> list[tuple[int, bytes, int]]:
        """(face, payload, detector that heard it best) since the last tick."""


class SegmentHardware(ABC):
    """Everything one segment's firmware may touch."""

    joint: Joint
    clock: Clock
    ir: IrHardware
    latches: LatchHardware
    link: FaceLink
