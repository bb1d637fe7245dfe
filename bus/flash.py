"""What a module is flashed with: the robot's declared configuration and its task.

The launcher writes one :class:`ModuleConfig` per module (JSON, in the run
folder's ``flash/``), as a user would flash a board; the module boots from
it (``modules/process.py``) and its coordinator role reads the same types.
It holds only what a real board would be flashed with: no true hardware
parameter (the emulated oscillator's offset and drift reach the emulated
hardware over the hardware plane, ``Sense``), no trial jitter and no frame
error (the robot is told the declared frames).

Every field is typed and every default is written once, here: the scenario's
``[task]`` table parses into the same :class:`Task` (``physics/scenario.py``).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

TASK_KINDS = ("scripted_motion", "dock", "cycle")
DOCKING_KINDS = ("dock", "cycle")
"""Tasks that run the docking phases (and are judged by the dock's checks)."""
DOCK_PHASES = ("long_range", "medium_range", "short_range", "latch", "release")
MEDIUM_METHODS = ("auto", "centering", "computed_offset")
MODULE_LOSS = ("end", "continue")

Face = tuple[int, int]   # (module id, face: 0 = plate A, 1 = plate B)


@dataclass(frozen=True)
class Task:
    """What the coordinator is asked to do: ``scripted_motion`` (joints to targets), ``dock``,
    or ``cycle`` (dock, latch, undock, again)."""

    kind: str = "scripted_motion"
    targets_deg: dict[int, float] = field(default_factory=dict)
    # dock: the chain tip of module `moving` docks on the chain tip of `target`.
    moving: int = 0
    target: int = 0
    # Which plate of `target` the moving plate B docks on: 1 (its plate B, a
    # chain tip) or 0 (plate A of a chain's first segment on a cradle: a loop).
    target_face: int = 1
    phases: tuple[str, ...] = ("long_range",)
    approach_gap_mm: float = 0.0    # 0: the docking profile's (the middle of the IR band)
    tolerance_deg: float = 1.0
    max_speed_deg_s: float = 45.0
    # Medium range (paper III-B, IV-B): "centering", "computed_offset" or
    # "auto" (computed offset inside its well-conditioned band, else centering).
    medium_method: str = "auto"
    # What to release once latched: (module, face). The moving/target faces
    # undo the dock; the first plate of a "latched" chain leaves its frame.
    release: Face | None = None
    # A release that would split the robot in two is refused unless named here.
    allow_split: bool = False
    # What happens when a module's process dies: "end" the run (report and
    # stop), or "continue" (the robot elects a new coordinator if it must, and
    # goes on without that module).
    on_module_loss: str = "end"
    # cycle: rounds of dock, latch and undock (release of the moving face) before the
    # task succeeds; 0: round after round until the run ends (bench/soak.py).
    cycles: int = 0

    @property
    def docking_faces(self) -> tuple[Face, Face]:
        """The moving plate and the plate it docks on, as (module, face)."""
        return (self.moving, 1), (self.target, self.target_face)

    @property
    def max_speed_rad_s(self) -> float:
        return math.radians(self.max_speed_deg_s)

    def wants(self, phase: str) -> bool:
        """Whether ``phase`` is one of the task's docking phases."""
        return phase in self.phases

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> Task:
        """From the JSON form (:func:`dataclasses.asdict`; JSON keys are strings)."""
        raw = dict(raw)
        raw["targets_deg"] = {int(k): float(v) for k, v in raw.get("targets_deg", {}).items()}
        raw["phases"] = tuple(raw.get("phases", cls.phases))
        if raw.get("release") is not None:
            raw["release"] = (int(raw["release"][0]), int(raw["release"][1]))
        return cls(**raw)


@dataclass(frozen=True)
class DeclaredLink:
    """One element of a declared chain: a segment (module id) or a passive node (None)."""

    kind: str
    module_id: int | None
    alpha_deg: int      # DH twist of the connection to the previous element


@dataclass(frozen=True)
class DeclaredChain:
    """A chain as the user declares it: where its first plate is, and its elements."""

    name: str
    base_position_m: tuple[float, float, float]
    base_rpy_deg: tuple[float, float, float]
    mount: str
    links: tuple[DeclaredLink, ...]

    def holds(self, module: int) -> bool:
        return any(link.module_id == module for link in self.links)

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> DeclaredChain:
        links = tuple(DeclaredLink(*link) if isinstance(link, (list, tuple))   # before issue 14
                      else DeclaredLink(**link) for link in raw["links"])
        return cls(raw["name"], tuple(raw["base_position_m"]), tuple(raw["base_rpy_deg"]),
                   raw["mount"], links)


@dataclass(frozen=True)
class FirmwareConfig:
    robot: str
    module_id: int
    generation: str
    encoder_counts_per_rev: int
    joint_limit_rad: float
    torque_limit_nm: float
    settle_band_rad: float
    robot_module_ids: tuple[int, ...]
    lockstep: bool = True
    # Joint state goes out every this many control ticks: 5 x 20 ms = 10 Hz,
    # so that 100 modules stay near 1,000 frames/s on a 1 Mbit/s CAN bus.
    state_every_ticks: int = 5
    task: Task = field(default_factory=Task)
    # The robot's configuration, as a user flashes it (G2 cannot discover it):
    # module length, whether it moves in a plane, and its chains.
    module_length_m: float = 0.0
    planar: bool = False
    chains: tuple[DeclaredChain, ...] = ()

    @property
    def default_speed_rad_s(self) -> float:
        """A joint's speed when a command names none: the task's."""
        return self.task.max_speed_rad_s

    def chain_of(self, module: int) -> DeclaredChain:
        """The declared chain that holds ``module``."""
        return next(c for c in self.chains if c.holds(module))

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> FirmwareConfig:
        fw = dict(raw)
        task = dict(fw.get("task", {}))
        # Flash images written before issue 14 kept `planar` in the task and a copy of the
        # task's speed: both are read from where they live now.
        fw.setdefault("planar", bool(task.pop("planar", False)))
        fw.pop("default_speed_rad_s", None)
        fw["task"] = Task.from_dict(task)
        fw["robot_module_ids"] = tuple(fw["robot_module_ids"])
        fw["chains"] = tuple(DeclaredChain.from_dict(c) for c in fw.get("chains", ()))
        return cls(**fw)


@dataclass(frozen=True)
class ModuleConfig:
    """A module's flash image."""

    firmware: FirmwareConfig

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> ModuleConfig:
        return cls(FirmwareConfig.from_dict(json.loads(text)["firmware"]))

    def write(self, path: Path) -> None:
        path.write_text(self.to_json())

    @classmethod
    def read(cls, path: Path) -> ModuleConfig:
        return cls.from_json(path.read_text())
