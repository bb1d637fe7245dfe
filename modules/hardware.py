"""The hardware interface a segment's firmware is written against.

It is deliberately small, like a board support package: the joint (encoder
in, motor drive out) and the module's own clock. The emulator implements it
over the hardware plane (:mod:`modules.emulated`); a real board would
implement it over its drivers, and the firmware would not change.
"""

from __future__ import annotations

from abc import ABC, abstractmethod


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


class SegmentHardware(ABC):
    """Everything one segment's firmware may touch."""

    joint: Joint
    clock: Clock
    ir: IrHardware
