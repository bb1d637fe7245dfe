"""The coordinator's kinematic model of a docking: its poses are the chains' FK, kept per angles."""

from __future__ import annotations

import numpy as np
import pytest

from coordinator.docking.robot_model import RobotModel
from tests.docking_fakes import flashed


def _model(scenario: str) -> RobotModel:
    _, config = flashed(scenario)
    task = config.task
    return RobotModel(config, task.moving, task.target, (task.target, task.target_face))


def test_poses_are_the_chains_fk_for_the_angles_asked_and_cannot_be_changed() -> None:
    model = _model("g2_grow_arm")
    ids = sorted(model.needed)
    rng = np.random.default_rng(3)
    for _ in range(3):
        angles = {m: float(a) for m, a in zip(ids, rng.uniform(-1.0, 1.0, len(ids)))}
        for _ in range(2):           # asked again: the kept answer, the same bits
            t_m, t_t = model.poses(angles)
            assert np.array_equal(t_m, model.mover.fk(model.theta(model.mover, angles)))
            target = model.chains[model.target]
            assert np.array_equal(t_t, target.fk(model.theta(target, angles)))
            with pytest.raises(ValueError):
                t_m[0, 3] = 1.0


def test_a_sign_of_zero_is_a_different_angle() -> None:
    """0.0 and -0.0 are equal as numbers but may give different bits downstream."""
    model = _model("g2_grow_arm")
    ids = sorted(model.needed)
    plus = {m: 0.0 for m in ids}
    minus = {m: -0.0 for m in ids}
    t_plus, _ = model.poses(plus)
    t_minus, _ = model.poses(minus)
    assert t_minus.tobytes() == model.mover.fk(model.theta(model.mover, minus)).tobytes()
    assert t_plus.tobytes() == model.mover.fk(model.theta(model.mover, plus)).tobytes()
