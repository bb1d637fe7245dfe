"""The coordinator's kinematic model of the docking: the moving and the target chain.

Built from the flashed configuration (never from the world) and the sensed
joint angles: where the kinematic model puts the two docking faces, and the
optics offset between them that the medium-range methods work in.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from bus.flash import Face, FirmwareConfig
from coordinator.kinematics import DHChain
from physics.parts.geometry import invert, quarter_rot_x, transform
from physics.parts.mating import offset_of


class RobotModel:
    """The two chains of a docking (by their tip module), DH models of the declared chains."""

    def __init__(self, config: FirmwareConfig, moving: int, target: int, target_face: Face
                 ) -> None:
        self.config, self.moving, self.target, self.target_face = config, moving, target, target_face
        self.chains = {end: self._chain_of(end, set(), {}) for end in (moving, target)}
        self._poses: tuple[bytes, tuple[np.ndarray, np.ndarray]] | None = None

    def _chain_of(self, tip: int, dead: set[int], angles: Mapping[int, float]) -> DHChain:
        cfg = self.config.chain_of(tip)
        base = transform(cfg.base_position_m, [math.radians(v) for v in cfg.base_rpy_deg])
        chain = DHChain.from_topology([(link.kind, link.module_id, link.alpha_deg)
                                       for link in cfg.links],
                                      self.config.module_length_m, base,
                                      self.config.joint_limit_rad)
        # A module that died holds its last angle (its brake): IK must not move it.
        lo, hi = chain.lower.copy(), chain.upper.copy()
        for j, m in enumerate(chain.module_ids):
            if m in dead and m in angles:
                lo[j] = hi[j] = angles[m]
        chain._set_limits((lo, hi))
        return chain

    def brake(self, dead: set[int], angles: Mapping[int, float]) -> None:
        """Rebuild the chains with the dead modules' joints fixed where they stopped."""
        self.chains = {end: self._chain_of(end, dead, angles) for end in (self.moving, self.target)}
        self._poses = None

    @property
    def mover(self) -> DHChain:
        return self.chains[self.moving]

    @property
    def needed(self) -> set[int]:
        """Every module whose joint the model needs."""
        return set(self.mover.module_ids) | set(self.chains[self.target].module_ids)

    @staticmethod
    def theta(chain: DHChain, angles: Mapping[int, float]) -> list[float]:
        return [angles[m] for m in chain.module_ids]

    def poses(self, angles: Mapping[int, float]) -> tuple[np.ndarray, np.ndarray]:
        """World poses of the moving and the target plate, from the sensed angles (read-only).

        The last answer is kept: a tick asks several times for the same angles.
        """
        mover, target = self.chains[self.moving], self.chains[self.target]
        # By the bits (0.0 and -0.0 give different signs of zero downstream).
        key = np.array(self.theta(mover, angles) + self.theta(target, angles),
                       dtype=float).tobytes()
        if self._poses is not None and self._poses[0] == key:
            return self._poses[1]
        if self.target_face[1] == 0:    # a chain's first plate A: its base, facing back
            out = (mover.fk(self.theta(mover, angles)),
                   target.base @ transform((0, 0, 0), (0, 0, math.pi)))
        else:
            out = mover.fk(self.theta(mover, angles)), target.fk(self.theta(target, angles))
        for pose in out:
            pose.setflags(write=False)
        self._poses = key, out
        return out

    def offset(self, angles: Mapping[int, float], orientation: int) -> np.ndarray:
        """Where the model puts the moving face: the optics offset in the target's frame,
        through the virtual frame that makes orientation k look like the aligned pose."""
        t_m, t_t = self.poses(angles)
        return offset_of(invert(t_t @ quarter_rot_x(90 * (orientation - 2))) @ t_m)

    def grown(self, orientation: int) -> DHChain:
        """The moving chain joined through the dock to the target chain: one longer arm."""
        return self.chains[self.moving].join(self.chains[self.target], orientation)
