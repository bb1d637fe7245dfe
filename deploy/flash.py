"""Turn a scenario into what each module is flashed with (and its emulated hardware)."""

from __future__ import annotations

import math

import numpy as np

from modules.config import FirmwareConfig, HardwareConfig, ModuleConfig
from physics.scenario import Scenario

# "Each module has a local clock with its own offset and drift (tens of ppm)"
# (brief, section 4). Offsets are up to one second of power-up skew.
CLOCK_DRIFT_PPM = 50.0
CLOCK_OFFSET_S = 1.0
SETTLE_BAND_DEG = 0.5


def module_configs(scenario: Scenario, lockstep: bool = True) -> list[ModuleConfig]:
    """One config per segment, hardware variation drawn from the scenario's seed."""
    gen = scenario.generation
    task = {"kind": scenario.task.kind,
            "targets_deg": {str(k): v for k, v in scenario.task.targets_deg.items()},
            "tolerance_deg": scenario.task.tolerance_deg,
            "max_speed_deg_s": scenario.task.max_speed_deg_s}
    configs = []
    for module_id in scenario.module_ids:
        rng = np.random.default_rng([scenario.seed, module_id, 0xC10C])
        configs.append(ModuleConfig(
            FirmwareConfig(
                robot=scenario.robot, module_id=module_id, generation=gen.name,
                encoder_counts_per_rev=gen.encoder_counts_per_rev,
                joint_limit_rad=math.radians(scenario.joint_limit_deg),
                torque_limit_nm=gen.torque_limit,
                default_speed_rad_s=math.radians(scenario.task.max_speed_deg_s),
                settle_band_rad=math.radians(SETTLE_BAND_DEG),
                robot_module_ids=tuple(scenario.module_ids), lockstep=lockstep, task=task),
            HardwareConfig(clock_offset_s=float(rng.uniform(0, CLOCK_OFFSET_S)),
                           clock_drift_ppm=float(rng.uniform(-CLOCK_DRIFT_PPM, CLOCK_DRIFT_PPM))),
        ))
    return configs
