"""Can the moving chain get its tip face to a goal? Checked before anything moves.

A goal fails here, with the figure, when it is beyond the chain's reach,
when only angles past the joint limits reach it, when no angles within the
limits reach it, when the way there passes through the robot itself (the
chain's own modules, modelled as capsules), or when a joint would hold more
against gravity than its drive can and still move. When the first solution
(the one :func:`~coordinator.kinematics.ik.solve_ik` finds from the current
angles, the same as the move will) fails the last two, other branches are
tried from seeded starts and the one nearest the current angles kept.

A goal counts as reached when IK ends within ``tolerance`` of it, not only
at Newton's convergence: a chain with fewer joints than the goal constrains
(a 3-D chain of five segments and two nodes for a 6-D pose), or one near a
singular pose, reaches a goal a sensor bias has moved only to within a
fraction of a millimetre, which is all a long-range move needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bus.proto import polybot_pb2 as pb
from coordinator.kinematics.dh import DHChain
from coordinator.kinematics.ik import IKOptions, IKResult, solve_ik, solve_ik_nearest
from coordinator.kinematics.residuals import Mode


@dataclass(frozen=True)
class Body:
    """What the check knows of the modules: their shape and their drives."""

    radius_m: float
    """Capsule radius about each piece's centre line (a segment half, a node)."""
    mass_kg: float
    """One segment (a node weighs half as much, as one half)."""
    max_load_nm: float
    """The most static torque against gravity a move may ask of a joint."""
    samples: int = 12
    """Poses checked along the way from the current angles to the goal's."""


@dataclass(frozen=True)
class Verdict:
    """The check's outcome: ``reason`` is ``REASON_NONE`` when the goal can be reached."""

    reason: int
    value: float = 0.0
    limit: float = 0.0
    result: IKResult | None = None
    alternative: np.ndarray | None = None
    """Angles to go to first when the first solution passes through the robot (else None)."""
    detail: str = field(default="", compare=False)

    @property
    def ok(self) -> bool:
        return self.reason == pb.REASON_NONE


def body_of(length: float, width: float, height: float, mass: float, torque_limit: float,
            overload: float) -> Body:
    """The model of modules ``length`` x ``width`` x ``height`` of ``mass`` whose drives give
    ``torque_limit``; a static load above ``overload`` times that is refused.

    The capsules are thinner than the shells (a fraction of the half length): they catch
    a chain passing through itself and leave room for the docking faces, an approach gap
    apart.
    """
    return Body(0.4 * min(length / 2, width, height), mass, overload * torque_limit)


def pieces(chain: DHChain, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends), each (k, 3): the chain's straight pieces in chain order.

    A segment gives two (plate A to hinge, hinge to plate B), a passive node one
    (through the cube). Each piece lies along the x axis of a link frame.
    """
    L = chain.length
    before = chain.hinge_frames(theta)
    after = chain.frames(theta)
    starts: list[np.ndarray] = []
    ends: list[np.ndarray] = []

    def run(frame: np.ndarray, x0: float, x1: float) -> None:
        starts.append(frame[:3, 3] + x0 * frame[:3, 0])
        ends.append(frame[:3, 3] + x1 * frame[:3, 0])

    j = 0
    nodes_before = 0
    for link in chain.links:
        if link.kind == "node":
            nodes_before += 1
            continue
        # Nodes before this segment lie along its incoming frame, behind plate A.
        frame = before[j]
        for k in range(nodes_before, 0, -1):
            run(frame, -L / 2 - k * L, -L / 2 - (k - 1) * L)
        nodes_before = 0
        run(frame, -L / 2, 0.0)
        run(after[j], 0.0, L / 2)
        j += 1
    for k in range(nodes_before):          # trailing nodes, past the last plate B
        run(after[-1], L / 2 + k * L, L / 2 + (k + 1) * L)
    return np.array(starts), np.array(ends)


def _segment_distances(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray
                       ) -> np.ndarray:
    """Closest distances between segments p0-p1 and q0-q1, row by row (m, 3)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    den = a * e - b * b
    s = np.where(den > 1e-15, np.clip((b * f - c * e) / np.where(den > 1e-15, den, 1.0), 0, 1), 0.0)
    t = (b * s + f) / e
    s = np.where(t < 0, np.clip(-c / a, 0, 1), np.where(t > 1, np.clip((b - c) / a, 0, 1), s))
    t = np.clip(t, 0, 1)
    gap = (p0 + s[:, None] * d1) - (q0 + t[:, None] * d2)
    return np.sqrt(np.einsum("ij,ij->i", gap, gap))


def clearance(chain: DHChain, theta: np.ndarray, body: Body) -> tuple[float, int, int]:
    """Smallest surface distance (m, negative: overlap) between pieces of the chain that
    are not neighbours (three or more pieces apart), and which two pieces."""
    a, b = pieces(chain, np.asarray(theta, dtype=float))
    k = a.shape[0]
    i, j = np.triu_indices(k, 3)
    if i.size == 0:
        return math.inf, -1, -1
    d = _segment_distances(a[i], b[i], a[j], b[j]) - 2 * body.radius_m
    w = int(np.argmin(d))
    return float(d[w]), int(i[w]), int(j[w])


def path_clearance(chain: DHChain, start: np.ndarray, end: np.ndarray, body: Body) -> float:
    """Smallest clearance on the way from ``start`` to ``end``: every joint at the same
    speed, each stopping when it arrives (as the drives move)."""
    return min(clearance(chain, theta, body)[0] for theta in _path(start, end, body.samples))


def _path(start: np.ndarray, end: np.ndarray, samples: int) -> list[np.ndarray]:
    """Poses along a move: every joint at the same speed, each stopping when it arrives."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    delta = end - start
    span = float(np.abs(delta).max())
    return [start + np.clip(delta, -f * span, f * span)
            for f in np.linspace(0.0, 1.0, samples + 1)[1:]]


def gravity_loads(chain: DHChain, theta: np.ndarray, mass: float) -> np.ndarray:
    """Static torque (N m) each joint holds against gravity (world -z) at ``theta``: every
    segment half (``mass / 2``) at its middle, every node (``mass / 2``) at its centre."""
    a, b = pieces(chain, np.asarray(theta, dtype=float))
    centres = (a + b) / 2
    weight = mass / 2 * 9.81
    hinge = chain.hinge_frames(theta)
    first = _first_piece_moved(chain)
    loads = np.empty(chain.n)
    for j in range(chain.n):
        c = centres[first[j]:] - hinge[j, :3, 3]
        # z_j . sum(c x (0, 0, -weight)): the weights' torque about the hinge axis
        moment = weight * np.array([-c[:, 1].sum(), c[:, 0].sum(), 0.0])
        loads[j] = float(hinge[j, :3, 2] @ moment)
    return loads


def _first_piece_moved(chain: DHChain) -> list[int]:
    """Per joint, the index of the first piece it moves (its half B)."""
    out, k, nodes = [], 0, 0
    for link in chain.links:
        if link.kind == "node":
            nodes += 1
            continue
        k += nodes + 1
        out.append(k)
        k += 1
        nodes = 0
    return out


def path_load(chain: DHChain, start: np.ndarray, end: np.ndarray, mass: float,
              samples: int = 12) -> float:
    """The largest static joint load (N m) on the way from ``start`` to ``end``."""
    return max(float(np.abs(gravity_loads(chain, theta, mass)).max())
               for theta in _path(start, end, samples))


def check(chain: DHChain, goal: np.ndarray, theta: np.ndarray, mode: Mode, body: Body,
          tolerance_m: float, tolerance_rad: float, options: IKOptions | None = None
          ) -> Verdict:
    """Whether ``chain`` can take its tip face from angles ``theta`` to ``goal`` (see the
    module doc); the first failing check gives the reason and its figures."""
    theta = np.asarray(theta, dtype=float)
    distance = float(np.linalg.norm(goal[:3, 3] - chain.first_hinge))
    if distance > chain.reach:
        return Verdict(pb.REASON_OUT_OF_REACH, distance * 1e3, chain.reach * 1e3)
    first = solve_ik(chain, goal, theta, mode=mode, options=options)
    if not _reached(first, tolerance_m, tolerance_rad):
        return _unreached(chain, goal, theta, mode, first, tolerance_m, options)
    if _clear(chain, theta, first.theta, body):
        return Verdict(pb.REASON_NONE, result=first)
    # The first branch passes through the robot or overloads a drive: the nearest one that
    # does neither.
    for other in solve_ik_nearest(chain, goal, theta, mode=mode, options=options):
        if _reached(other, tolerance_m, tolerance_rad) and _clear(chain, theta, other.theta, body):
            return Verdict(pb.REASON_NONE, result=other, alternative=other.theta.copy())
    depth = path_clearance(chain, theta, first.theta, body)
    if depth < 0.0:
        return Verdict(pb.REASON_SELF_COLLISION, -depth * 1e3, 0.0, first)
    return Verdict(pb.REASON_DRIVE_OVERLOAD, path_load(chain, theta, first.theta, body.mass_kg,
                                                       body.samples), body.max_load_nm, first)


def _clear(chain: DHChain, start: np.ndarray, end: np.ndarray, body: Body) -> bool:
    """The way from ``start`` to ``end`` keeps clear of the robot and within the drives."""
    return (path_clearance(chain, start, end, body) >= 0.0
            and path_load(chain, start, end, body.mass_kg, body.samples) <= body.max_load_nm)


def _reached(result: IKResult, tolerance_m: float, tolerance_rad: float) -> bool:
    return result.converged or (result.residual_translation <= tolerance_m
                                and result.residual_rotation <= tolerance_rad)


def _unreached(chain: DHChain, goal: np.ndarray, theta: np.ndarray, mode: Mode,
               result: IKResult, tolerance_m: float, options: IKOptions | None) -> Verdict:
    """Why no angles within the limits reach the goal: the limits, if angles past them do."""
    free = DHChain(chain.links, chain.length, chain.base, None, chain.tip_alpha_deg)
    unlimited = solve_ik(free, goal, theta, mode=mode, options=options)
    if unlimited.converged:
        over = np.maximum(unlimited.theta - chain.upper, chain.lower - unlimited.theta)
        j = int(np.argmax(over))
        needed = math.degrees(abs(float(unlimited.theta[j])))
        limit = math.degrees(float(chain.upper[j] if unlimited.theta[j] > 0 else -chain.lower[j]))
        return Verdict(pb.REASON_BEYOND_JOINT_LIMITS, needed, limit, result)
    return Verdict(pb.REASON_IK_NO_SOLUTION, result.residual_translation * 1e3,
                   tolerance_m * 1e3, result)
