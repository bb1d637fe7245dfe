"""Rigid transforms: rotations, roll-pitch-yaw, quaternions, inverses (pure numpy).

Conventions, once for the whole project:

* 4x4 homogeneous transforms ``T`` map a child frame to its parent
  (``p_parent = T @ p_child``); rotations about x, y, z are :func:`rot_x`,
  :func:`rot_y`, :func:`rot_z`.
* Roll, pitch, yaw (radians) mean ``R = Rz(yaw) Ry(pitch) Rx(roll)``: the
  scenario's ``base_rpy_deg``, :func:`transform`, :func:`rpy_from_matrix`,
  :func:`quat_from_rpy`.
* Quaternions are ``(w, x, y, z)``, MuJoCo's order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

QUARTER = math.pi / 2

Pose = np.ndarray | tuple[np.ndarray, np.ndarray]
"""A frame's pose: a 4x4 homogeneous transform or ``(position, rotation matrix)``."""


def rot_x(angle: float) -> np.ndarray:
    """4x4 rotation about x by ``angle`` radians."""
    c, s = math.cos(angle), math.sin(angle)
    t = np.eye(4)
    t[1, 1], t[1, 2], t[2, 1], t[2, 2] = c, -s, s, c
    return t


def rot_y(angle: float) -> np.ndarray:
    """4x4 rotation about y by ``angle`` radians."""
    c, s = math.cos(angle), math.sin(angle)
    t = np.eye(4)
    t[0, 0], t[0, 2], t[2, 0], t[2, 2] = c, s, -s, c
    return t


def rot_z(angle: float) -> np.ndarray:
    """4x4 rotation about z by ``angle`` radians."""
    c, s = math.cos(angle), math.sin(angle)
    t = np.eye(4)
    t[0, 0], t[0, 1], t[1, 0], t[1, 1] = c, -s, s, c
    return t


def trans_x(distance: float) -> np.ndarray:
    """4x4 translation along x."""
    t = np.eye(4)
    t[0, 3] = distance
    return t


def quarter_rot_x(alpha_deg: int) -> np.ndarray:
    """Rx(alpha) for alpha a multiple of 90 degrees, with exact 0/1 entries.

    Exact entries keep twisted chains and mated poses free of 1e-17 cross
    terms (``cos(pi/2)`` is 6e-17).
    """
    k = (alpha_deg // 90) % 4
    c, s = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[k]
    t = np.eye(4)
    t[1, 1], t[1, 2], t[2, 1], t[2, 2] = c, -s, s, c
    return t


FLIP = rot_z(math.pi)
FLIP[:2, :2] = [[-1.0, 0.0], [0.0, -1.0]]   # exact: x -> -x, y -> -y
"""Rz(pi), exact: turns a frame to face back (a link frame at a plate into that plate's
face frame; one plate's frame into the frame of the plate facing it)."""


def transform(position: Sequence[float] = (0.0, 0.0, 0.0),
              rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 pose from a position and roll, pitch, yaw (radians): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    t = rot_z(rpy[2]) @ rot_y(rpy[1]) @ rot_x(rpy[0])
    t[:3, 3] = position
    return t


def rpy_from_matrix(rot: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a rotation matrix, R = Rz(yaw) Ry(pitch) Rx(roll); pitch in [-pi/2, pi/2]."""
    pitch = math.asin(max(-1.0, min(1.0, -float(rot[2, 0]))))
    if abs(float(rot[2, 0])) < 1.0 - 1e-12:
        roll = math.atan2(float(rot[2, 1]), float(rot[2, 2]))
        yaw = math.atan2(float(rot[1, 0]), float(rot[0, 0]))
    else:  # gimbal lock: only roll - yaw (or roll + yaw) is defined; put it all in yaw
        roll = 0.0
        yaw = math.atan2(-float(rot[0, 1]), float(rot[1, 1]))
    return roll, pitch, yaw


def invert(t: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    out = np.eye(4)
    rt = t[:3, :3].T
    out[:3, :3] = rt
    out[:3, 3] = -rt @ t[:3, 3]
    return out


def as_transform(pose: Pose) -> np.ndarray:
    """Return ``pose`` as a float 4x4 (or batched ``(..., 4, 4)``) homogeneous transform."""
    if isinstance(pose, tuple):
        pos, rot = (np.asarray(p, dtype=float) for p in pose)
        out = np.zeros(rot.shape[:-2] + (4, 4))
        out[..., :3, :3] = rot
        out[..., :3, 3] = pos
        out[..., 3, 3] = 1.0
        return out
    out = np.asarray(pose, dtype=float)
    if out.shape[-2:] != (4, 4):
        raise ValueError(f"a pose is a 4x4 transform or (position, rotation), got shape {out.shape}")
    return out


def within(a: Sequence[float], b: Sequence[float], limit: float) -> bool:
    """``np.linalg.norm(a - b) <= limit`` for two 3-vectors, decided as numpy decides it.

    Plain floats (no numpy call) away from the boundary, where any order of
    summation gives the same answer; numpy's own norm within 1e-12 of it.
    """
    d0, d1, d2 = a[0] - b[0], a[1] - b[1], a[2] - b[2]
    squared, bound = d0 * d0 + d1 * d1 + d2 * d2, limit * limit
    if abs(squared - bound) > 1e-12 * bound:
        return squared <= bound
    return bool(np.linalg.norm(np.asarray(a, dtype=float) - np.asarray(b, dtype=float)) <= limit)


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def rotation_angle(rot: np.ndarray) -> float:
    """Angle (radians, 0..pi) of a rotation matrix."""
    c = (np.trace(rot) - 1.0) / 2.0
    return float(math.acos(max(-1.0, min(1.0, c))))


def rotation_vector(rot: np.ndarray) -> np.ndarray:
    """Axis times angle (radians, in [0, pi]) of a rotation matrix: the SO(3) logarithm.

    Pure-Python arithmetic on the nine entries: for a 3x3 matrix this is
    several times faster than numpy calls, and it runs at every Newton step.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rot.tolist()
    wx, wy, wz = r21 - r12, r02 - r20, r10 - r01          # 2 sin(angle) * axis
    cos = max(-1.0, min(1.0, (r00 + r11 + r22 - 1.0) * 0.5))
    sin2 = math.sqrt(wx * wx + wy * wy + wz * wz)          # 2 sin(angle)
    angle = math.atan2(0.5 * sin2, cos)
    if angle < 1e-9:
        return np.array([0.5 * wx, 0.5 * wy, 0.5 * wz])
    if cos > -0.5:                                         # angle < 120 deg: axis from the skew part
        f = angle / sin2
        return np.array([wx * f, wy * f, wz * f])
    # Near pi the skew part vanishes: take the axis from the symmetric part,
    # (R + R^T)/2 - cos I = (1 - cos) a a^T, using its largest diagonal entry.
    one_c = 1.0 - cos
    d = (r00 - cos, r11 - cos, r22 - cos)
    k = max(range(3), key=lambda i: d[i])
    s = ((r00 - cos, 0.5 * (r01 + r10), 0.5 * (r02 + r20)),
         (0.5 * (r01 + r10), r11 - cos, 0.5 * (r12 + r21)),
         (0.5 * (r02 + r20), 0.5 * (r12 + r21), r22 - cos))[k]
    norm = math.sqrt(max(d[k], 1e-300) * one_c)
    axis = np.array([s[0], s[1], s[2]]) / norm
    if axis[0] * wx + axis[1] * wy + axis[2] * wz < 0.0:  # the skew part gives the sign
        axis = -axis
    return axis * angle


def rotation_from_vector(v: np.ndarray) -> np.ndarray:
    """The rotation matrix of axis times angle ``v`` (Rodrigues): the SO(3) exponential."""
    angle = float(np.linalg.norm(v))
    k = np.zeros((3, 3)) if angle < 1e-12 else np.cross(np.eye(3), v / angle)
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def interpolate_pose(a: np.ndarray, b: np.ndarray, fraction: float) -> np.ndarray:
    """The pose ``fraction`` of the way from transform ``a`` to ``b``: along the straight
    line, turning about one axis."""
    out = np.eye(4)
    out[:3, :3] = a[:3, :3] @ rotation_from_vector(
        rotation_vector(a[:3, :3].T @ b[:3, :3]) * fraction)
    out[:3, 3] = a[:3, 3] + fraction * (b[:3, 3] - a[:3, 3])
    return out


def quat_from_matrix(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3x3, or a 4x4's rotation), w >= 0."""
    m = np.asarray(rot, dtype=float)
    m = m[:3, :3] if m.shape == (4, 4) else m.reshape(3, 3)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s,
                      (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s,
                      (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s,
                      (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s,
                      (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def matrix_from_quat(quat: Sequence[float]) -> np.ndarray:
    """Rotation matrix (3x3) of a quaternion (w, x, y, z); need not be normalised."""
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll), angles in radians."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of two quaternions (w, x, y, z): rotation b, then a."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
