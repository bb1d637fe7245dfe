"""What Newton's method minimises: a task's error and its Jacobian, for the tip or a loop.

A residual function maps the joint angles to ``(e, J, translation residual,
rotation residual, pose)``: ``e`` the weighted task error (goal - current)
and ``J`` its weighted Jacobian, so that ``J dtheta ~ e``. Modes: ``pose``
(6 constraints), ``planar`` (x, y and the yaw of the face's x axis in a
plane), ``position`` (3).
"""

from __future__ import annotations

import math
from typing import Callable, Literal

import numpy as np

from coordinator.kinematics.dh import DHChain
from physics.parts.geometry import rotation_vector

Mode = Literal["pose", "planar", "position"]

Residual = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, float, float, np.ndarray]]
"""theta -> (e, J, translation residual, rotation residual, pose): see the module doc."""


def yaw_rate(u: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """d(yaw)/d(theta) of the direction ``u`` (plane coordinates) under angular columns ``omega`` (3, n).

    yaw = atan2(u_y, u_x) and du = omega x u give
    d(yaw) = omega_z - u_z (u_x omega_x + u_y omega_y) / (u_x^2 + u_y^2):
    exact even when u leaves the plane (then not just the normal component).
    """
    den = float(u[0] * u[0] + u[1] * u[1])
    if abs(float(u[2])) < 1e-15:
        return omega[2]
    return omega[2] - (float(u[2]) / max(den, 1e-12)) * (u[0] * omega[0] + u[1] * omega[1])


def task_rows(mode: str, pose: np.ndarray, jv: np.ndarray, jw: np.ndarray,
               goal: np.ndarray, gjv: np.ndarray | None, gjw: np.ndarray | None,
               plane: np.ndarray, weight: float
               ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Task error (goal - current) and its Jacobian for one task mode.

    ``gjv``/``gjw``: Jacobian of the goal itself when the goal moves with the
    joints (closed chains), None for a fixed goal. The returned J is
    d(current - goal)/d(theta), the Newton system's matrix.
    """
    dp = goal[:3, 3] - pose[:3, 3]
    jv_rel = jv if gjv is None else jv - gjv
    if mode == "position":
        return dp, jv_rel, float(math.sqrt(dp @ dp)), 0.0
    if mode == "pose":
        jw_rel = jw if gjw is None else jw - gjw
        rv = rotation_vector(goal[:3, :3] @ pose[:3, :3].T)
        e = np.concatenate([dp, weight * rv])
        j = np.vstack([jv_rel, weight * jw_rel])
        return e, j, float(math.sqrt(dp @ dp)), float(math.sqrt(rv @ rv))
    # planar: x, y in the plane frame and the yaw of the face's x axis about the plane's normal.
    rp = plane[:3, :3].T
    dpl = rp @ dp
    u = rp @ pose[:3, 0]
    ug = rp @ goal[:3, 0]
    yaw_err = math.atan2(ug[1], ug[0]) - math.atan2(u[1], u[0])
    yaw_err = (yaw_err + math.pi) % (2 * math.pi) - math.pi
    jyaw = yaw_rate(u, rp @ jw)
    if gjw is not None:
        jyaw = jyaw - yaw_rate(ug, rp @ gjw)
    jpl = rp @ jv_rel
    e = np.array([dpl[0], dpl[1], weight * yaw_err])
    j = np.vstack([jpl[:2], weight * jyaw])
    return e, j, float(math.hypot(dpl[0], dpl[1])), abs(yaw_err)


def tip_residual(chain: DHChain, mode: str, goal: np.ndarray, plane: np.ndarray,
                  weight: float) -> Residual:
    """The residual of a fixed goal for the tip face, fused for speed.

    Same rows as :func:`task_rows` (which the closed-chain case uses), but
    goal-side quantities are computed once and the Jacobian is written
    straight into its final array: this runs at every Newton step.
    """
    n = chain.n
    pre_z, pre_p = chain._pre[:3, 2].copy(), chain._pre[:3, 3].copy()
    gp, gr = goal[:3, 3].copy(), goal[:3, :3].copy()
    rp = plane[:3, :3].T.copy()
    ug = rp @ goal[:3, 0]
    yaw_goal = math.atan2(ug[1], ug[0])
    rows = 6 if mode == "pose" else 3

    def residual(th: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float, np.ndarray]:
        w = chain._cumulative(th)
        pose = w[-1]
        pe = pose[:3, 3]
        # Hinge i's axis and origin are those of W_{i-1} (Rz keeps both).
        z = np.empty((3, n))
        d = np.empty((3, n))
        z[:, 0] = pre_z
        d[:, 0] = pe - pre_p
        if n > 1:
            z[:, 1:] = w[:-1, :3, 2].T
            d[:, 1:] = pe[:, None] - w[:-1, :3, 3].T
        j = np.empty((rows, n))
        jv = j[:3] if rows == 6 or mode == "position" else np.empty((3, n))
        np.multiply(z[1], d[2], out=jv[0])
        jv[0] -= z[2] * d[1]
        np.multiply(z[2], d[0], out=jv[1])
        jv[1] -= z[0] * d[2]
        np.multiply(z[0], d[1], out=jv[2])
        jv[2] -= z[1] * d[0]
        dp = gp - pe
        if mode == "position":
            return dp, j, math.sqrt(float(dp @ dp)), 0.0, pose
        if mode == "pose":
            np.multiply(z, weight, out=j[3:])
            rv = rotation_vector(gr @ pose[:3, :3].T)
            e = np.empty(6)
            e[:3] = dp
            e[3:] = weight * rv
            return e, j, math.sqrt(float(dp @ dp)), math.sqrt(float(rv @ rv)), pose
        dpl = rp @ dp
        u = rp @ pose[:3, 0]
        yaw_err = (yaw_goal - math.atan2(u[1], u[0]) + math.pi) % (2 * math.pi) - math.pi
        j[:2] = rp[:2] @ jv
        j[2] = weight * yaw_rate(u, rp @ z)
        e = np.array([dpl[0], dpl[1], weight * yaw_err])
        return e, j, math.hypot(dpl[0], dpl[1]), abs(yaw_err), pose

    return residual
