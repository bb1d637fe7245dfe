"""How two interface plates mate, and the offsets between two faces (pure numpy).

Frames. A plate (face) frame has its origin at the plate's centre, x along
its outward normal, y and z in the plate. Plate b mated on plate a in
orientation k (0..3) sits at

    T_a @ Tx(gap) @ Rx(k * 90 deg) @ Rz(180 deg)       (:func:`mated_pose`)

so origins coincide at gap 0, normals are opposite, and k counts quarter
turns about a's normal (the plates are hermaphroditic and mate at 90 degree
steps, paper III). The relation is symmetric: the same k holds for a on b,
and a chain's own connection of twist alpha is a mating in k = alpha / 90.

Two 6-D offsets describe a face relative to another:

* the **RPY offset** (:func:`face_offset`): translation and roll, pitch, yaw
  (``R = Rz(yaw) Ry(pitch) Rx(roll)``) of a face in a target frame, zero at
  the target; what the judge reports as an end error;
* the **optics offset** (:func:`offset_transform`, :func:`offset_of`): the
  paper's ``<x, y, z, alpha, beta, gamma>`` of plate 2 in plate 1's frame,
  ``T = Trans(x, y, z) Ry(alpha) Rx(beta) Rz(gamma)``, aligned facing at
  ``<gap, 0, 0, pi, 0, 0>`` (:func:`aligned_offset`; paper III-B). The paper
  names the angles but not their axes; this assignment is the one under which
  each of the paper's five pairs of centering equations is invariant in its
  own dimension (``tests/test_optics.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from physics.parts.geometry import (FLIP, QUARTER, invert, quarter_rot_x, rpy_from_matrix,
                                    transform, wrap_angle)

_MATED = tuple(quarter_rot_x(90 * k) @ FLIP for k in range(4))
for _m in _MATED:
    _m.setflags(write=False)


def mated_transform(orientation: int, gap: float = 0.0) -> np.ndarray:
    """4x4 transform plate a <- plate b when mated in ``orientation``, ``gap`` apart.

    ``gap = 0`` is the seated pose (plate faces touching, pin axes coaxial):
    the pose a weld holds (``physics.weld``).
    """
    m = _MATED[orientation % 4].copy()
    m[0, 3] = gap
    return m


def mated_rotation(orientation: int) -> np.ndarray:
    """Rotation (3x3, read-only) of plate b's frame in plate a's when mated in ``orientation``."""
    return _MATED[orientation % 4][:3, :3]


def mated_pose(t_other: np.ndarray, orientation: int = 0, gap: float = 0.0) -> np.ndarray:
    """Pose a face must take to mate with face ``t_other`` in ``orientation`` k, ``gap`` apart.

    Symmetric: ``mated_pose(mated_pose(T, k), k) == T``.
    """
    return t_other @ mated_transform(orientation, gap)


def _twist(rel_rot: np.ndarray) -> float:
    """Twist (rad, in [-pi, pi)) about a's normal of b's frame in a's, ``rel_rot`` = R_a^T R_b.

    The twist of the swing-twist decomposition of ``rel_rot @ FLIP^T`` about x
    (``2 atan2(q_x, q_w)`` of its quaternion), well defined for any tilt below 180 degrees.
    """
    rel = rel_rot @ FLIP[:3, :3].T
    return wrap_angle(math.atan2(float(rel[2, 1] - rel[1, 2]), float(rel[1, 1] + rel[2, 2])))


def _nearest(twist: float) -> tuple[int, float]:
    """The nearest of the four orientations to a twist, and the roll left (in [-45, 45) deg)."""
    k = int(round(twist / QUARTER)) % 4
    roll = wrap_angle(twist - k * QUARTER)
    if roll >= math.pi / 4:            # exactly half way: keep roll in [-45, 45)
        roll -= QUARTER
        k = (k + 1) % 4
    return k, roll


def nearest_orientation(t_face: np.ndarray, t_other: np.ndarray) -> int:
    """The mating orientation k (0..3) closest to the faces' current relative roll."""
    return _nearest(_twist(t_other[:3, :3].T @ t_face[:3, :3]))[0]


@dataclass(frozen=True)
class PlatePose:
    """World pose of a plate frame (x = outward normal), e.g. a MuJoCo plate site."""

    position: np.ndarray   # (3,) metres, world
    rotation: np.ndarray   # (3, 3), columns are the plate axes in world coordinates

    @classmethod
    def of(cls, position: Sequence[float], rotation: Sequence[float] | np.ndarray) -> PlatePose:
        """Build from a position and a 3x3 (or flat 9, like ``data.site_xmat``) rotation."""
        return cls(np.array(position, dtype=float).reshape(3),
                   np.array(rotation, dtype=float).reshape(3, 3))

    @property
    def normal(self) -> np.ndarray:
        """Outward normal in world coordinates."""
        return self.rotation[:, 0]

    def transform(self) -> np.ndarray:
        """4x4 homogeneous transform world <- plate."""
        t = np.eye(4)
        t[:3, :3] = self.rotation
        t[:3, 3] = self.position
        return t


def seated_pose(a: PlatePose, orientation: int, gap_m: float = 0.0) -> PlatePose:
    """World pose plate b would have if mated to ``a`` in ``orientation``, ``gap_m`` apart."""
    t = mated_pose(a.transform(), orientation, gap_m)
    return PlatePose(t[:3, 3].copy(), t[:3, :3].copy())


@dataclass(frozen=True)
class MatingError:
    """How far plate b is from being mated with plate a (all in plate a's frame).

    ``gap_m`` is positive when the plates are apart (negative: interpenetrating,
    as soft contacts do a little). ``tilt_rad`` is the angle between b's normal
    and a's reversed normal. ``roll_rad`` is the signed twist about a's normal
    away from the nearest orientation ``orientation`` (in [-45, 45) degrees).
    """

    offset_m: np.ndarray       # (3,) origin of b in a's frame: (gap, y, z)
    gap_m: float
    lateral_m: float           # |(y, z)|
    tilt_rad: float
    roll_rad: float
    orientation: int           # nearest of the four mating orientations, 0..3
    roll_total_rad: float      # full twist about a's normal, in [-pi, pi)

    @property
    def rotation_rad(self) -> float:
        """The larger of tilt and |roll error| (what the 8 degree limit applies to)."""
        return max(self.tilt_rad, abs(self.roll_rad))

    @classmethod
    def ideal(cls, orientation: int = 0, gap_m: float = 0.0, lateral_m: float = 0.0,
              tilt_rad: float = 0.0, roll_rad: float = 0.0) -> MatingError:
        """An error with the given components (for tests and the stateless press model)."""
        k = orientation % 4
        return cls(np.array([gap_m, lateral_m, 0.0]), gap_m, lateral_m, tilt_rad, roll_rad, k,
                   wrap_angle(k * QUARTER + roll_rad))


def mating_error(a: PlatePose, b: PlatePose) -> MatingError:
    """Mating error of plate b against plate a, and the nearest of the four orientations."""
    rel_rot = a.rotation.T @ b.rotation
    offset = a.rotation.T @ (b.position - a.position)
    # Tilt: angle between b's normal and a's reversed normal.
    tilt = math.acos(max(-1.0, min(1.0, -float(rel_rot[0, 0]))))
    twist = _twist(rel_rot)
    k, roll = _nearest(twist)
    return MatingError(offset, float(offset[0]), float(math.hypot(offset[1], offset[2])),
                       float(tilt), float(roll), k, float(twist))


# --------------------------------------------------------------------------- RPY offset

def face_offset(t_face: np.ndarray, t_target: np.ndarray) -> np.ndarray:
    """6-D offset (x, y, z, roll, pitch, yaw) of ``t_face`` in the frame of ``t_target``.

    Translation in metres along the target's axes (x: its normal), angles in
    radians with R = Rz(yaw) Ry(pitch) Rx(roll) of the face's rotation in the
    target frame. Zero when the face is at the target, e.g. at
    ``mated_pose(other, k)``; :func:`pose_from_offset` is the inverse map.
    """
    rel = invert(t_target) @ t_face
    roll, pitch, yaw = rpy_from_matrix(rel[:3, :3])
    return np.array([rel[0, 3], rel[1, 3], rel[2, 3], roll, pitch, yaw])


def pose_from_offset(offset: Sequence[float]) -> np.ndarray:
    """4x4 transform of a 6-D offset (x, y, z, roll, pitch, yaw), the inverse of :func:`face_offset`."""
    return transform(offset[:3], offset[3:6])


def incremental_goal(t: np.ndarray, t_o: np.ndarray | Sequence[float]) -> np.ndarray:
    """The paper's T_g = T . T_o: the goal for a small move by T_o in the face's own frame.

    ``t_o`` is a 4x4 transform or a 6-D RPY offset. To move a face at T onto a
    target, T_o = T^-1 T_target; a fraction of it gives the paper's small
    incremental steps (III-B).
    """
    arr = np.asarray(t_o, dtype=float)
    if arr.shape == (6,):
        arr = pose_from_offset(arr)
    if arr.shape != (4, 4):
        raise ValueError(f"T_o must be a 4x4 transform or a 6-D offset, got shape {arr.shape}")
    return t @ arr


# --------------------------------------------------------------------------- optics offset

def _rotations(axis: int, angle: np.ndarray) -> np.ndarray:
    """Batched 3x3 rotations about ``axis`` (0 x, 1 y, 2 z) by ``angle`` (any shape)."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(np.shape(angle) + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def offset_transform(offset: Sequence[float] | np.ndarray) -> np.ndarray:
    """Transform of plate 2's frame in plate 1's frame for an optics offset (module doc).

    ``offset`` is ``(x, y, z, alpha, beta, gamma)`` or a batch ``(..., 6)``;
    returns ``(4, 4)`` or ``(..., 4, 4)``: ``Trans(x, y, z) Ry(alpha) Rx(beta) Rz(gamma)``.
    """
    p = np.asarray(offset, dtype=float)
    if p.shape[-1] != 6:
        raise ValueError(f"an offset has 6 components (x, y, z, alpha, beta, gamma), got {p.shape}")
    out = np.zeros(p.shape[:-1] + (4, 4))
    out[..., :3, :3] = _rotations(1, p[..., 3]) @ _rotations(0, p[..., 4]) @ _rotations(2, p[..., 5])
    out[..., :3, 3] = p[..., :3]
    out[..., 3, 3] = 1.0
    return out


def offset_of(rel: np.ndarray) -> np.ndarray:
    """The inverse of :func:`offset_transform`: the optics offset of a 4x4 transform."""
    r = rel[:3, :3]
    beta = math.asin(max(-1.0, min(1.0, -float(r[1, 2]))))
    gamma = math.atan2(float(r[1, 0]), float(r[1, 1]))
    alpha = math.atan2(float(r[0, 2]), float(r[2, 2]))
    return np.array([rel[0, 3], rel[1, 3], rel[2, 3], alpha, beta, gamma])


def aligned_offset(gap: float) -> np.ndarray:
    """Offset of two plates centred and facing each other ``gap`` metres apart: ``<gap,0,0,pi,0,0>``."""
    return np.array([gap, 0.0, 0.0, math.pi, 0.0, 0.0])
