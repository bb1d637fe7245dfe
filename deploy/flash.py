"""Turn a scenario into what each module is flashed with (:mod:`bus.flash`).

Only what a real board would be flashed with: the robot's declared
configuration and the task. Nothing of the trial (jitter, frame errors,
hardware draws) goes in, so every trial of a scenario flashes the same
images (``tests/test_no_ground_truth.py``).
"""

from __future__ import annotations

import math

from bus.flash import DeclaredChain, DeclaredLink, FirmwareConfig, ModuleConfig
from physics.scenario import Scenario

SETTLE_BAND_DEG = 0.5


def declared_chains(scenario: Scenario) -> tuple[DeclaredChain, ...]:
    """The chains as declared: base poses without their frame errors, links without angles."""
    return tuple(DeclaredChain(c.name, tuple(c.base_position), tuple(c.base_rpy_deg), c.mount,
                               tuple(DeclaredLink(link.kind, link.module_id or None, link.alpha_deg)
                                     for link in c.links))
                 for c in scenario.chains)


def module_configs(scenario: Scenario, lockstep: bool = True) -> list[ModuleConfig]:
    """One flash image per segment."""
    gen = scenario.generation
    chains = declared_chains(scenario)
    return [ModuleConfig(FirmwareConfig(
                robot=scenario.robot, module_id=module_id, generation=gen.name,
                encoder_counts_per_rev=gen.encoder_counts_per_rev,
                joint_limit_rad=math.radians(scenario.joint_limit_deg),
                torque_limit_nm=gen.torque_limit,
                settle_band_rad=math.radians(SETTLE_BAND_DEG),
                robot_module_ids=tuple(scenario.module_ids), lockstep=lockstep,
                task=scenario.task, module_length_m=gen.length, planar=scenario.planar,
                chains=chains))
            for module_id in scenario.module_ids]
