"""Turn a scenario into what each module is flashed with.

Only what a real board would be flashed with: the robot's declared
configuration and the task. Nothing of the trial (jitter, frame errors,
hardware draws) goes in, so every trial of a scenario flashes the same
images (``tests/test_no_ground_truth.py``).
"""

from __future__ import annotations

import math

from modules.config import FirmwareConfig, ModuleConfig
from physics.scenario import Scenario

SETTLE_BAND_DEG = 0.5


def module_configs(scenario: Scenario, lockstep: bool = True) -> list[ModuleConfig]:
    """One flash image per segment."""
    gen = scenario.generation
    t = scenario.task
    task = {"kind": t.kind,
            "targets_deg": {str(k): v for k, v in t.targets_deg.items()},
            "tolerance_deg": t.tolerance_deg,
            "max_speed_deg_s": t.max_speed_deg_s,
            "moving": t.moving, "target": t.target, "target_face": t.target_face,
            "phases": list(t.phases),
            "approach_gap_mm": t.approach_gap_mm, "planar": scenario.planar,
            "medium_method": t.medium_method, "allow_split": t.allow_split,
            "release": list(t.release) if t.release else None,
            "on_module_loss": t.on_module_loss}
    chains = tuple({"name": c.name, "base_position_m": list(c.base_position),
                    "base_rpy_deg": list(c.base_rpy_deg), "mount": c.mount,
                    "links": [[link.kind, link.module_id or None, link.alpha_deg]
                              for link in c.links]} for c in scenario.chains)
    configs = []
    for module_id in scenario.module_ids:
        configs.append(ModuleConfig(
            FirmwareConfig(
                robot=scenario.robot, module_id=module_id, generation=gen.name,
                encoder_counts_per_rev=gen.encoder_counts_per_rev,
                joint_limit_rad=math.radians(scenario.joint_limit_deg),
                torque_limit_nm=gen.torque_limit,
                default_speed_rad_s=math.radians(scenario.task.max_speed_deg_s),
                settle_band_rad=math.radians(SETTLE_BAND_DEG),
                robot_module_ids=tuple(scenario.module_ids), lockstep=lockstep, task=task,
                module_length_m=gen.length, chains=chains)))
    return configs
