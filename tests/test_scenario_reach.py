"""A misplaced target frame must leave the docked pose within the moving chain's reach.

The frame error (``frame_error_*``, plus each trial's jitter) moves the target
plate away from where the robot is told it is; medium range finds it with the
IR, but no controller can dock where the moving chain's joints cannot put its
face. This checks the true docked pose of a tuning trial against the chain's
own DH model (the coordinator's, joint limits included) within the judge's
seated bound.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.docking.robot_model import RobotModel
from coordinator.kinematics import solve_ik
from physics.bounds import SEATED
from physics.model import frame_pose
from physics.parts.geometry import invert, matrix_from_quat
from physics.parts.mating import mated_pose
from physics.trial import trial_scenario
from tests.docking_fakes import flashed


def docked_pose_residual(scenario: str, trial: int) -> tuple[float, float]:
    """(m, rad): how far the best IK pose of the moving face stays from the true docked pose
    of tuning ``trial`` (the target's joints at their start angles), over the four
    orientations."""
    sc, config = flashed(scenario)
    task = config.task
    model = RobotModel(config, task.moving, task.target, (task.target, task.target_face))
    world = trial_scenario(sc, trial, "tuning")
    angles = {link.module_id: math.radians(link.joint_deg)
              for chain in world.chains for link in chain.segments}
    target_chain = model.chains[task.target]
    frame = next(c for c in world.chains
                 if any(link.module_id == task.target for link in c.segments))
    position, quat = frame_pose(frame)
    true_frame = np.eye(4)
    true_frame[:3, :3] = matrix_from_quat(quat)
    true_frame[:3, 3] = position
    _, believed = model.poses({m: angles[m] for m in model.needed})
    target = true_frame @ invert(target_chain.base) @ believed
    chain = model.mover
    best = min((solve_ik(chain, mated_pose(target, k), [0.0] * chain.n, mode="pose")
                for k in range(4)), key=lambda r: r.residual_translation)
    return best.residual_translation, best.residual_rotation


@pytest.mark.parametrize("scenario", ["g3_two_nodes_3d", "g3_dock_3d"])
def test_the_true_docked_pose_is_within_the_moving_chains_reach(scenario: str) -> None:
    translation, rotation = docked_pose_residual(scenario, 0)
    assert translation * 1e3 < SEATED.lateral_mm and math.degrees(rotation) < SEATED.roll_deg, (
        f"{scenario}: the docked pose is {translation * 1e3:.2f} mm / "
        f"{math.degrees(rotation):.2f} deg beyond the moving chain's reach")
