"""What a module is flashed with.

The launcher writes one :class:`ModuleConfig` per module (JSON, in the run
folder's ``flash/``), as a user would flash a board. It holds only what a
real board would be flashed with: no true hardware parameter (the emulated
oscillator's offset and drift reach the emulated hardware over the hardware
plane, ``Sense``), no trial jitter and no frame error (the robot is told the
declared frames).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class FirmwareConfig:
    robot: str
    module_id: int
    generation: str
    encoder_counts_per_rev: int
    joint_limit_rad: float
    torque_limit_nm: float
    default_speed_rad_s: float
    settle_band_rad: float
    robot_module_ids: tuple[int, ...]
    lockstep: bool = True
    # Joint state goes out every this many control ticks: 5 x 20 ms = 10 Hz,
    # so that 100 modules stay near 1,000 frames/s on a 1 Mbit/s CAN bus.
    state_every_ticks: int = 5
    task: dict[str, Any] = field(default_factory=dict)
    # The robot's configuration, as a user flashes it (G2 cannot discover it):
    # module length and, per chain, its base pose and links (kind, id, alpha).
    module_length_m: float = 0.0
    chains: tuple[dict[str, Any], ...] = ()


@dataclass(frozen=True)
class ModuleConfig:
    """A module's flash image."""

    firmware: FirmwareConfig

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> ModuleConfig:
        raw = json.loads(text)
        fw = dict(raw["firmware"])
        fw["robot_module_ids"] = tuple(fw["robot_module_ids"])
        fw["chains"] = tuple(fw.get("chains", ()))
        return cls(FirmwareConfig(**fw))

    def write(self, path: Path) -> None:
        path.write_text(self.to_json())

    @classmethod
    def read(cls, path: Path) -> ModuleConfig:
        return cls.from_json(path.read_text())
