"""The docking faces over a run, from the ground truth: what ``distance.png`` plots.

The supervisor keeps one as the run goes (it hears every truth for the
judge), so the plot needs no second pass over the log; ``polybot render``
fills one from the log. Each truth adds the two plates' poses, a few floats;
distance and angle are worked out once, when the plot asks for them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bus.proto import polybot_pb2 as pb
from physics.parts.geometry import matrix_from_quat
from physics.parts.mating import PlatePose, mating_error

Face = tuple[int, int]
_Pose = tuple[float, float, float, float, float, float, float]   # px py pz qw qx qy qz


@dataclass
class FaceTrack:
    """The ``moving`` face and its ``target``, posed at each truth's sim time."""

    moving: Face
    target: Face
    _stamps: list[float] = field(default_factory=list, repr=False)
    _poses: list[tuple[_Pose, _Pose]] = field(default_factory=list, repr=False)

    def add(self, stamp_s: float, truth: pb.Truth) -> None:
        """The faces in ``truth`` at ``stamp_s``; a truth without both of them is skipped."""
        moving = target = None
        for p in truth.plates:
            face = (p.module_id, p.face)
            if face == self.moving:
                moving = (p.px, p.py, p.pz, p.qw, p.qx, p.qy, p.qz)
            elif face == self.target:
                target = (p.px, p.py, p.pz, p.qw, p.qx, p.qy, p.qz)
        if moving is not None and target is not None:
            self._stamps.append(stamp_s)
            self._poses.append((target, moving))

    def __len__(self) -> int:
        return len(self._stamps)

    def series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(sim time s, face distance mm, face angle deg), in the order added."""
        dist, ang = [], []
        for target, moving in self._poses:
            a, b = (PlatePose.of(p[:3], matrix_from_quat(p[3:])) for p in (target, moving))
            e = mating_error(a, b)
            dist.append(math.hypot(e.gap_m, e.lateral_m) * 1000.0)
            ang.append(math.degrees(e.rotation_rad))
        return np.array(self._stamps), np.array(dist), np.array(ang)
