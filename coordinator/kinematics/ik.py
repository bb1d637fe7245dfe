"""Inverse kinematics: Newton's method with an SVD of the Jacobian at each step.

Damped least squares with small singular values truncated, projected onto
the joint limits (:func:`solve_ik` for a goal of the tip face,
:func:`solve_loop` for a loop closed within one chain; settings in
:class:`IKOptions`). Works for any number of joints, under- or
over-constrained (paper III-A).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from coordinator.kinematics.dh import DHChain, Face
from coordinator.kinematics.residuals import Mode, Residual, task_rows, tip_residual
from physics.parts.mating import mated_pose

_EYE4 = np.eye(4)


@dataclass
class IKOptions:
    """Settings of the Newton/SVD solver.

    Each step solves J dtheta = e through the SVD J = U S V^T as
    dtheta = V diag(s / (s^2 + lambda)) U^T e, with singular values below
    ``rcond * s_max`` dropped (truncated pseudo-inverse: no motion along
    directions the chain cannot move in) and lambda = mu * s_max^2 adapted
    Levenberg-Marquardt style: a step that does not lower the weighted
    squared error is rejected and retried with 10x mu, an accepted one
    divides mu by 10 (down to ``mu_min``, pure Newton in practice).
    """

    max_iterations: int = 100        # Newton steps (one SVD each) per start
    tol_translation: float = 1e-5    # m: converged when the constrained translation error is below
    tol_rotation: float = 1e-4       # rad: ... and the constrained rotation error is below
    max_step: float = 0.4            # rad: largest change of any joint in one step (scales the step)
    rcond: float = 1e-9              # singular values below rcond * s_max are dropped
    mu_initial: float = 1e-6         # initial damping, relative to s_max^2
    mu_min: float = 1e-12
    mu_max: float = 1e4              # damping above this without progress: stationary point
    rot_weight: float | None = None  # m per rad: weight of rotation errors (None: the chain's L)
    stall_window: int = 8            # stalled when the last this many steps together
    stall_gain: float = 1e-4         # ... lowered the squared error by less than this fraction
    restarts: int = 16               # stalled short of the goal: retry from up to this many seeded starts
    seed: int = 0                    # seed of those starts


@dataclass
class IKResult:
    """Outcome of an IK solve. ``pose`` is the face pose reached (the closest found if not converged).

    ``residual_translation`` (m) and ``residual_rotation`` (rad) cover only
    what the task constrains: 3-D position and rotation angle for ``pose``;
    in-plane distance and |yaw error| for ``planar``; 3-D position and 0.0 for
    ``position``. ``status`` is one of ``converged``, ``out_of_reach``,
    ``least_squares`` (over-constrained, no exact solution: the least-squares
    best), ``stalled`` (a stationary point short of the goal: out of reach
    within the joint limits, or a local minimum) and ``max_iterations``;
    ``reason`` says it in words with the figures.
    """

    theta: np.ndarray                # joint angles (rad), within the limits
    converged: bool
    status: str
    reason: str
    iterations: int                  # Newton steps (SVDs) over all starts
    evaluations: int                 # FK + Jacobian evaluations (rejected trial steps included)
    residual_translation: float      # m
    residual_rotation: float         # rad
    pose: np.ndarray                 # tip (or loop) face pose reached
    cost: float = 0.0                # final weighted squared error (m^2)
    at_limit: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    starts: int = 1                  # Newton runs: 1 + restarts used


def _newton(residual: Residual, theta0: np.ndarray, lower: np.ndarray, upper: np.ndarray,
            opt: IKOptions) -> tuple[np.ndarray, str, int, int, tuple]:
    """Newton's method with an SVD per step, projected onto the joint limits.

    Joint limits: a joint at a limit whose step points further out is frozen
    for that step (its column zeroed, the SVD redone: the other joints take
    over its share); the step is then scaled so no joint moves more than
    ``max_step``, and the new angles are clipped onto the limits (projection).
    Returns (theta, status, iterations, evaluations, last residual tuple).
    """
    svd = np.linalg.svd
    th = np.minimum(np.maximum(theta0, lower), upper)
    ev = 1
    cur = residual(th)
    e, jac = cur[0], cur[1]
    cost = float(e @ e)
    mu = opt.mu_initial
    history = [cost]
    it = 0
    eps = 1e-12
    while True:
        if cur[2] <= opt.tol_translation and cur[3] <= opt.tol_rotation:
            return th, "converged", it, ev, cur
        if it >= opt.max_iterations:
            return th, "max_iterations", it, ev, cur
        it += 1
        u, s, vt = svd(jac, full_matrices=False)
        smax = float(s[0])
        if smax <= 0.0:
            return th, "stalled", it, ev, cur
        lam0 = smax * smax
        s2 = s * s
        drop = s <= opt.rcond * smax       # truncated: no motion along these directions
        ue = u.T @ e
        frozen = None
        at_hi = th >= upper - eps
        at_lo = th <= lower + eps
        if at_hi.any() or at_lo.any():
            frozen = np.zeros(th.shape[0], dtype=bool)
            for _ in range(4):
                f = s / (s2 + mu * lam0)
                f[drop] = 0.0
                step = vt.T @ (f * ue)
                out = ((at_hi & (step > 0)) | (at_lo & (step < 0))) & ~frozen
                if not out.any():
                    break
                frozen |= out
                j_free = jac.copy()
                j_free[:, frozen] = 0.0
                u, s, vt = svd(j_free, full_matrices=False)
                smax = float(s[0])
                if smax <= 0.0:
                    return th, "stalled", it, ev, cur
                lam0, s2 = smax * smax, s * s
                drop = s <= opt.rcond * smax
                ue = u.T @ e
        while True:
            f = s / (s2 + mu * lam0)
            f[drop] = 0.0
            step = vt.T @ (f * ue)
            if frozen is not None:
                step[frozen] = 0.0
            big = float(np.abs(step).max())
            if big > opt.max_step:
                step *= opt.max_step / big
            new = np.minimum(np.maximum(th + step, lower), upper)
            nxt = residual(new)
            ev += 1
            new_cost = float(nxt[0] @ nxt[0])
            if new_cost < cost:
                break
            mu *= 10.0
            if mu > opt.mu_max:    # no descent even for tiny steps: a stationary point
                return th, "stalled", it, ev, cur
        th, cur, cost = new, nxt, new_cost
        e, jac = cur[0], cur[1]
        mu = max(mu * 0.1, opt.mu_min)
        # Crawling (against limits, or towards a least-squares optimum that is
        # not the goal): stop instead of spending every remaining iteration.
        history.append(cost)
        if len(history) > opt.stall_window:
            if cost > (1.0 - opt.stall_gain) * history[-1 - opt.stall_window]:
                return th, "stalled", it, ev, cur


def _range(chain: DHChain) -> tuple[np.ndarray, np.ndarray]:
    """The joints' range for random starts (a free joint: one turn)."""
    return (np.where(np.isfinite(chain.lower), chain.lower, -math.pi),
            np.where(np.isfinite(chain.upper), chain.upper, math.pi))


def _starts(chain: DHChain, theta0: np.ndarray, opt: IKOptions) -> list[np.ndarray]:
    """Seeded starts for the other branches of a goal (no global RNG): alternately near
    ``theta0``, spreading wider each time, and uniform over the joint range."""
    rng = np.random.default_rng(opt.seed)
    lo, hi = _range(chain)
    out = []
    for k in range(opt.restarts):
        if k % 2:
            out.append(rng.uniform(lo, hi))
        else:
            spread = math.pi * (k + 2) / (opt.restarts + 2)
            out.append(np.clip(theta0 + rng.uniform(-spread, spread, theta0.shape), lo, hi))
    return out


def _solve(residual: Residual, theta0: np.ndarray, chain: DHChain, opt: IKOptions,
           describe: Callable[[str, np.ndarray, tuple], tuple[str, str]],
           restart: bool = True) -> IKResult:
    """Run Newton from ``theta0``; when it stops short, from seeded random starts until one
    converges; keep the best."""
    th, status, it, ev, cur = _newton(residual, theta0, chain.lower, chain.upper, opt)
    total_it, total_ev, starts = it, ev, 1
    if status != "converged" and restart and opt.restarts > 0:
        rng = np.random.default_rng(opt.seed)
        lo, hi = _range(chain)
        best = (float(cur[0] @ cur[0]), th, status, cur)
        for _ in range(opt.restarts):
            start = rng.uniform(lo, hi)
            th2, st2, it2, ev2, cur2 = _newton(residual, start, chain.lower, chain.upper, opt)
            starts += 1
            total_it += it2
            total_ev += ev2
            c2 = float(cur2[0] @ cur2[0])
            if st2 == "converged" or c2 < best[0]:
                best = (c2, th2, st2, cur2)
            if st2 == "converged":
                break
        _, th, status, cur = best
    return _result(chain, th, status, cur, describe, total_it, total_ev, starts)


def _result(chain: DHChain, th: np.ndarray, status: str, cur: tuple,
            describe: Callable[[str, np.ndarray, tuple], tuple[str, str]],
            iterations: int, evaluations: int, starts: int) -> IKResult:
    code, reason = describe(status, th, cur)
    at_limit = (th >= chain.upper - 1e-12) | (th <= chain.lower + 1e-12)
    return IKResult(theta=th, converged=code == "converged", status=code, reason=reason,
                    iterations=iterations, evaluations=evaluations,
                    residual_translation=cur[2], residual_rotation=cur[3],
                    pose=cur[4].copy(), cost=float(cur[0] @ cur[0]), at_limit=at_limit,
                    starts=starts)


_CONSTRAINTS = {"pose": 6, "planar": 3, "position": 3}


def _describe_factory(chain: DHChain, mode: str, n_constraints: int,
                      reach_excess: float | None) -> Callable[[str, np.ndarray, tuple], tuple[str, str]]:
    def describe(status: str, th: np.ndarray, cur: tuple) -> tuple[str, str]:
        figures = (f"residual {cur[2] * 1000:.3f} mm, {math.degrees(cur[3]):.4f} deg")
        if status == "converged":
            return "converged", f"converged ({figures})"
        if reach_excess is not None and reach_excess > 0:
            return "out_of_reach", (f"goal out of reach: it is "
                                    f"{(chain.reach + reach_excess) * 1000:.1f} mm from the first "
                                    f"joint, the tip reaches at most {chain.reach * 1000:.1f} mm; "
                                    f"returned the closest pose found ({figures})")
        if status == "max_iterations":
            return "max_iterations", f"no convergence within the iteration limit ({figures})"
        if chain.n < n_constraints:
            return "least_squares", (f"over-constrained ({chain.n} joints for {n_constraints} "
                                     f"{mode} constraints) and no exact solution: returned the "
                                     f"least-squares best ({figures})")
        limited = int(np.sum((th >= chain.upper - 1e-12) | (th <= chain.lower + 1e-12)))
        s = np.linalg.svd(cur[1], compute_uv=False)
        rank = int(np.sum(s > 1e-6 * s[0])) if s.size and s[0] > 0 else 0
        return "stalled", (f"no further progress: goal out of reach within the joint limits "
                           f"({limited} joints at a limit) or a local minimum (the chain moves "
                           f"in {rank} of the {n_constraints} constrained directions here); "
                           f"returned the closest pose found ({figures})")
    return describe


def _options(chain: DHChain, options: IKOptions | None) -> tuple[IKOptions, float]:
    opt = options or IKOptions()
    weight = chain.length if opt.rot_weight is None else float(opt.rot_weight)
    return opt, weight


def solve_ik(chain: DHChain, goal: np.ndarray | Sequence[float],
             theta0: Sequence[float] | None = None, mode: Mode = "pose",
             plane: np.ndarray | None = None, options: IKOptions | None = None) -> IKResult:
    """Joint angles that put the chain's tip face at ``goal`` (Newton/SVD, analytic Jacobian).

    ``goal``: 4x4 face pose in the reference frame (for ``position`` also a
    3-vector). ``mode``: ``pose`` (6 constraints: position and orientation),
    ``planar`` (3: x, y and yaw of the face's x axis in ``plane``'s xy plane,
    default normal to the first hinge axis, as every hinge of a planar robot),
    or ``position`` (3). Works for any number of joints: under-constrained
    problems take the minimum-norm step, over-constrained ones converge to
    the least-squares best (rotation weighted by ``options.rot_weight``
    metres per radian). ``theta0``: start angles (default all zero, the
    straight chain; clipped onto the limits).

    Joint limits are respected at every step (projected Newton with an
    active set): a joint at a limit whose step would push it further out is
    frozen for that step (its Jacobian column zeroed and the SVD redone, so
    the other joints take over its share); the step is scaled so that no
    joint moves more than ``options.max_step``; the new angles are clipped
    onto the limits. When Newton stalls short of the goal (a local minimum,
    often against a limit), it is rerun from up to ``options.restarts``
    seeded random starts and the best result kept, except when the goal is
    proven beyond the chain's reach (status ``out_of_reach``). The other
    branches of a goal, nearest ``theta0`` first: :func:`solve_ik_nearest`.
    """
    residual, th0, describe, beyond, opt = _tip_problem(chain, goal, theta0, mode, plane, options)
    # Restarts cannot help a goal proven beyond reach: the first run's closest pose stands.
    return _solve(residual, th0, chain, opt, describe, restart=not beyond)


def solve_ik_nearest(chain: DHChain, goal: np.ndarray | Sequence[float],
                     theta0: Sequence[float] | None = None, mode: Mode = "pose",
                     plane: np.ndarray | None = None, options: IKOptions | None = None
                     ) -> list[IKResult]:
    """Every distinct converged solution found from :func:`solve_ik`'s seeded starts,
    nearest ``theta0`` first (largest joint change): the other branches of a goal."""
    residual, th0, describe, beyond, opt = _tip_problem(chain, goal, theta0, mode, plane, options)
    if beyond:
        return []
    found: list[IKResult] = []
    for start in _starts(chain, th0, opt):
        th, status, it, ev, cur = _newton(residual, start, chain.lower, chain.upper, opt)
        if status == "converged" and all(float(np.abs(th - r.theta).max()) > 1e-3 for r in found):
            found.append(_result(chain, th, status, cur, describe, it, ev, 1))
    return sorted(found, key=lambda r: float(np.abs(r.theta - th0).max()))


def _tip_problem(chain: DHChain, goal: np.ndarray | Sequence[float],
                 theta0: Sequence[float] | None, mode: str, plane: np.ndarray | None,
                 options: IKOptions | None) -> tuple[Residual, np.ndarray, Callable, bool, IKOptions]:
    """The residual, start, describer and reach verdict of a tip goal (shared by the solvers)."""
    opt, weight = _options(chain, options)
    if mode not in _CONSTRAINTS:
        raise ValueError(f"unknown mode {mode!r}: use 'pose', 'planar' or 'position'")
    g = np.asarray(goal, dtype=float)
    if g.shape == (3,) and mode == "position":
        gg = np.eye(4)
        gg[:3, 3] = g
        g = gg
    if g.shape != (4, 4):
        raise ValueError(f"goal must be a 4x4 transform, got shape {g.shape}")
    pl = chain._pre if plane is None else np.asarray(plane, dtype=float)
    th0 = np.zeros(chain.n) if theta0 is None else chain._check(theta0)
    residual = tip_residual(chain, mode, g, pl, weight)
    # The tip stays within `reach` of the first hinge: beyond that, no angles can do it.
    d = g[:3, 3] - chain._pre[:3, 3]
    if mode == "planar":
        d = (pl[:3, :3].T @ d)[:2]
    excess = float(np.linalg.norm(d)) - chain.reach
    beyond = excess > opt.tol_translation
    describe = _describe_factory(chain, mode, _CONSTRAINTS[mode], excess if beyond else None)
    return residual, th0, describe, beyond, opt


def solve_loop(chain: DHChain, theta0: Sequence[float] | None = None, orientation: int = 0,
               first: Face = "base", second: Face = "tip", gap: float = 0.0,
               mode: Mode = "pose", plane: np.ndarray | None = None,
               options: IKOptions | None = None) -> IKResult:
    """Close a loop within one chain: face ``second`` mated on face ``first`` in ``orientation``.

    The constraint is the relative pose of two faces of the same chain,
    ``T_second = mated_pose(T_first, orientation, gap)``; both faces may
    move with the joints (the Jacobian is the difference of the two faces'
    Jacobians), so it is the closed-chain case: by default the snake's head
    (tip: plate B of the last segment) meets its tail (the first plate A,
    ``"base"``). Same Newton/SVD core, options and result as :func:`solve_ik`.
    """
    opt, weight = _options(chain, options)
    if mode not in _CONSTRAINTS:
        raise ValueError(f"unknown mode {mode!r}: use 'pose', 'planar' or 'position'")
    th0 = np.zeros(chain.n) if theta0 is None else chain._check(theta0)
    pl = chain._pre if plane is None else np.asarray(plane, dtype=float)
    rel = mated_pose(_EYE4, orientation, gap)

    def residual(th: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float, np.ndarray]:
        w = chain._cumulative(th)
        z, p = chain._axes(w)
        pose, n2 = chain._face(w, second)
        anchor, n1 = chain._face(w, first)
        goal = anchor @ rel
        jv, jw = chain._columns(z, p, pose[:3, 3], n2)
        gjv, gjw = chain._columns(z, p, goal[:3, 3], n1)   # the goal moves with the first face
        e, j, rt, rr = task_rows(mode, pose, jv, jw, goal, gjv, gjw, pl, weight)
        return e, j, rt, rr, pose

    describe = _describe_factory(chain, mode, _CONSTRAINTS[mode], None)
    return _solve(residual, th0, chain, opt, describe)
