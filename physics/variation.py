"""Seeded hardware variation: every part of the robot gets its own errors.

One function per kind of part, each drawing from its own stream
``default_rng([seed, part id, tag])``, so adding a module or a kind of error
never changes another part's draw. Only the physics server draws them; the
emulated oscillator's figures reach each module's emulated hardware in its
``Sense`` (never its firmware or its flash image).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from physics.scenario import Scenario

_CLOCK, _JOINT, _SLOP = 0xC10C, 0x101E, 0x5109


@dataclass(frozen=True)
class ModuleHardware:
    """What one segment's hardware is like (never shown to its firmware)."""

    module_id: int
    encoder_bias_rad: float
    backlash_rad: float
    clock_offset_s: float
    clock_drift_ppm: float


@dataclass(frozen=True)
class ConnectionSlop:
    """The static misalignment where one link is bolted to the next."""

    rpy_rad: tuple[float, float, float]
    offset_m: tuple[float, float, float]


def module_hardware(scenario: Scenario) -> dict[int, ModuleHardware]:
    e = scenario.errors
    out = {}
    for m in scenario.module_ids:
        clock = np.random.default_rng([scenario.seed, m, _CLOCK])
        joint = np.random.default_rng([scenario.seed, m, _JOINT])
        out[m] = ModuleHardware(
            module_id=m,
            encoder_bias_rad=float(joint.normal(0.0, math.radians(e.encoder_bias_deg))),
            backlash_rad=math.radians(e.backlash_deg),
            clock_offset_s=float(clock.uniform(0.0, e.clock_offset_s)),
            clock_drift_ppm=float(clock.uniform(-e.clock_drift_ppm, e.clock_drift_ppm)),
        )
    return out


def connection_slop(scenario: Scenario, chain_index: int, link_index: int) -> ConnectionSlop:
    """Slop of the connection between link ``link_index - 1`` and ``link_index`` of a chain."""
    e = scenario.errors
    rng = np.random.default_rng([scenario.seed, chain_index, link_index, _SLOP])
    rpy = rng.normal(0.0, math.radians(e.slop_deg), 3)
    off = rng.normal(0.0, e.slop_mm / 1000.0, 3)
    if scenario.planar:  # play within the plane only: the axes stay parallel
        rpy[0] = rpy[1] = 0.0
        off[2] = 0.0
    return ConnectionSlop(tuple(float(v) for v in rpy), tuple(float(v) for v in off))  # type: ignore[arg-type]
