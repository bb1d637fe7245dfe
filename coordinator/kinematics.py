"""Chain kinematics for the coordinator: DH model built on the fly, FK, Jacobian, IK.

Pure numpy, no bus code. The model follows the paper (section III-A) and the
MuJoCo geometry of ``physics/model.py``:

* **Elements.** A chain is a sequence of elements from a base frame:
  segments (one hinge each) and passive nodes (cubes of side L that the
  chain continues straight through). Each element hangs off the previous
  one's far plate, twisted about the chain's x axis by the connection's
  alpha (0/90/180/270 degrees).
* **Link frames.** x along the chain, z along the hinge axis. A segment's
  half A has plate A at x = 0; the hinge is at x = L/2 about z; half B
  carries plate B at x = L. A node's far plate is at x = L.
* **DH form.** With the frame of joint i at its hinge, the transform to joint
  i + 1 is Rz(theta_i) Tx(a_i) Rx(alpha_i) (d = 0): a_i = (n + 1) L with n
  nodes between the two segments, alpha_i the sum of the twists of the
  connections in between. The docking face is T_e past the last joint
  (Tx(L/2), plus L per trailing node): face = base . T_pre . prod T_i . T_e.
* **Face frames.** A face (plate) frame has its origin at the plate centre
  and x along the plate's outward normal, as the model's plate sites: plate
  B = the link frame at x = L; plate A = the link frame at x = 0 turned
  Rz(pi) (x facing back), exactly the site ``m<id>_plate_a``.
* **Base.** ``base`` is the pose of the chain's first plate with x pointing
  *along* the chain and z along the first hinge axis: for a scenario chain,
  translation ``base_position`` and R = Rz(yaw) Ry(pitch) Rx(roll) of
  ``base_rpy``. (Plate A's own site faces backwards: ``base @ Rz(pi)``.)
* **Mating convention.** :mod:`physics.parts.mating`: a chain's own
  connection of twist alpha is exactly a mating in orientation k = alpha / 90.

Inverse kinematics is Newton's method with an SVD of the Jacobian at each
step (damped least squares, with small singular values truncated), see
:func:`solve_ik`, :func:`solve_loop` and :class:`IKOptions`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Iterable, Literal, Sequence, Union

import numpy as np

from physics.parts.geometry import FLIP, invert, quarter_rot_x, rotation_vector, trans_x
from physics.parts.mating import mated_pose

Kind = Literal["segment", "node"]
Mode = Literal["pose", "planar", "position"]
Face = Union[str, tuple[str, int]]
"""A face of a chain: ``"tip"`` (the docking face past the last element),
``"base"`` (the base frame turned to face back, ``base @ Rz(pi)``), or
``("a", j)`` / ``("b", j)`` for plate A / plate B of the j-th segment
(joint index j, 0-based, in chain order)."""

_EYE4 = np.eye(4)


# ---------------------------------------------------------------------------
# The chain model
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class ChainLink:
    """One element of a chain: a segment (with a hinge) or a passive node.

    ``alpha_deg`` is the twist (0/90/180/270) of the connection to the
    previous element (to the base frame for the first element).
    """

    kind: Kind
    module_id: int | None
    alpha_deg: int = 0

    def __post_init__(self) -> None:
        if self.kind not in ("segment", "node"):
            raise ValueError(f"unknown element kind {self.kind!r}: use 'segment' or 'node'")
        if int(self.alpha_deg) != self.alpha_deg or int(self.alpha_deg) % 90:
            raise ValueError(f"alpha {self.alpha_deg!r} is not a multiple of 90 degrees")
        object.__setattr__(self, "alpha_deg", int(self.alpha_deg) % 360)


@dataclass(frozen=True)
class DHParam:
    """DH parameters of one joint's transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""

    a: float
    alpha_deg: int
    d: float = 0.0


class DHChain:
    """Kinematic model of one chain, built on the fly from a topology description.

    Joint order is chain order from the base; ``theta`` arrays hold one angle
    (radians) per segment. Constant parts of every transform are precomputed
    at construction, so FK and the Jacobian are a few vectorised numpy calls
    (no Python loop over joints).
    """

    def __init__(self, links: Sequence[ChainLink], length: float,
                 base: np.ndarray | None = None,
                 joint_limits: float | tuple[Sequence[float], Sequence[float]] | None = math.pi / 2,
                 tip_alpha_deg: int = 0) -> None:
        """Build the model.

        ``links``: the elements in chain order; ``length``: the generation's L
        (metres); ``base``: 4x4 pose of the first plate (x along the chain),
        identity if None; ``joint_limits``: a symmetric limit in radians, a
        ``(lower, upper)`` pair of per-joint arrays, or None (no limit);
        ``tip_alpha_deg``: twist of the tip face frame about x relative to
        the last element's far plate (0 for a forward chain; used by
        :meth:`reversed` to stay exact for any first twist).
        """
        self.links: tuple[ChainLink, ...] = tuple(links)
        self.length = float(length)
        self.base = np.array(_EYE4 if base is None else base, dtype=float)
        if self.base.shape != (4, 4):
            raise ValueError(f"base must be a 4x4 transform, got shape {self.base.shape}")
        self.tip_alpha_deg = int(tip_alpha_deg) % 360
        if self.tip_alpha_deg % 90:
            raise ValueError(f"tip twist {tip_alpha_deg!r} is not a multiple of 90 degrees")
        seg = [i for i, link in enumerate(self.links) if link.kind == "segment"]
        if not seg:
            raise ValueError("a chain needs at least one segment (a joint)")
        self.n = len(seg)
        self.module_ids: list[int | None] = [self.links[i].module_id for i in seg]
        self._set_limits(joint_limits)
        L = self.length

        # Walk the elements once, folding every constant transform between two
        # hinges into one DH transform (Rx and Tx commute, so a connection's
        # twist and the straight runs through nodes combine into a single
        # Tx(a) Rx(alpha)).
        pre = self.base.copy()
        pending_a, pending_alpha = 0.0, 0
        dh: list[DHParam] = []
        first = True
        for link in self.links:
            pending_alpha += link.alpha_deg
            if link.kind == "node":
                pending_a += L
                continue
            pending_a += L / 2                      # plate A to the hinge
            if first:
                pre = pre @ quarter_rot_x(pending_alpha) @ trans_x(pending_a)
                first = False
            else:
                dh.append(DHParam(pending_a, pending_alpha % 360))
            pending_a, pending_alpha = L / 2, 0     # hinge to plate B
        pending_alpha += self.tip_alpha_deg
        dh.append(DHParam(pending_a, pending_alpha % 360))   # the last entry is T_e
        self.dh: tuple[DHParam, ...] = tuple(dh)
        self._pre = pre                  # base -> first hinge frame (before its rotation)
        self._pre_local = invert(self.base) @ pre
        const = np.stack([trans_x(p.a) @ quarter_rot_x(p.alpha_deg) for p in dh])
        self._const = const              # (n, 4, 4): Tx(a_i) Rx(alpha_i), T_e last
        self._const_inv = np.stack([invert(c) for c in const])
        self._template = const.copy()       # rows 2-3 of Rz(theta) C_i are those of C_i
        self._rows01 = const[:, :2, :].copy()
        # Plate B of joint j = (joint frame after Rz) @ Tx(L/2) = W_j @ inv(C_j) @ Tx(L/2).
        self._to_plate_b = self._const_inv @ trans_x(L / 2)
        self._plate_a = trans_x(-L / 2) @ FLIP   # hinge frame -> plate A face
        # Farthest the tip can be from the first hinge: every run straight.
        self.reach = float(sum(p.a for p in dh))
        self.planar = all(p.alpha_deg in (0, 180) for p in dh)
        """True when every hinge axis stays parallel to the first (twists 0 or 180 only)."""

    # ------------------------------------------------------------ construction
    @classmethod
    def from_topology(cls, description: Iterable[tuple[str, int | None, int] | ChainLink],
                      length: float, base: np.ndarray | None = None,
                      joint_limits: float | tuple[Sequence[float], Sequence[float]] | None
                      = math.pi / 2) -> DHChain:
        """Chain from a discovered topology: ``[("segment", 1, 0), ("node", None, 90), ...]``.

        Each entry is (kind, module id or None, alpha of the connection to the
        previous element, degrees).
        """
        links = [d if isinstance(d, ChainLink) else ChainLink(d[0], d[1], d[2])  # type: ignore[arg-type]
                 for d in description]
        return cls(links, length, base, joint_limits)

    def _set_limits(self, joint_limits: float | tuple[Sequence[float], Sequence[float]] | None
                    ) -> None:
        if joint_limits is None:
            lo, hi = np.full(self.n, -np.inf), np.full(self.n, np.inf)
        elif np.isscalar(joint_limits):
            lim = float(joint_limits)  # type: ignore[arg-type]
            lo, hi = np.full(self.n, -lim), np.full(self.n, lim)
        else:
            lo = np.asarray(joint_limits[0], dtype=float).reshape(-1)  # type: ignore[index]
            hi = np.asarray(joint_limits[1], dtype=float).reshape(-1)  # type: ignore[index]
        if lo.shape != (self.n,) or hi.shape != (self.n,) or np.any(lo > hi):
            raise ValueError(f"joint limits must give lower <= upper for each of {self.n} joints")
        self.lower, self.upper = lo, hi

    def with_base(self, base: np.ndarray) -> DHChain:
        """The same chain placed at another base pose."""
        return DHChain(self.links, self.length, base, (self.lower, self.upper), self.tip_alpha_deg)

    def reversed(self, base: np.ndarray | None = None) -> DHChain:
        """The same chain walked from its tip back to its base.

        The reversed chain's base is the forward tip face turned to point back
        into the chain (``fk(theta) @ Rz(pi)``; identity if ``base`` is None, so
        the reversed chain is then expressed in that frame).

        Geometry: each reversed link frame is the forward one at the same
        plate turned by Rz(pi) (x back along the chain, z the same hinge
        axis). Walking a connection backwards inverts it, Rx(alpha) ->
        Rx(-alpha), and the Rz(pi) turn conjugates that back to Rx(alpha):
        so every connection keeps its twist, only their order reverses. Each
        hinge now turns the forward half A relative to half B about the same
        z, so every joint angle changes sign: see :meth:`reverse_angles`.
        The reversed tip is the forward ``"base"`` face; plate A/B of reversed
        joint j are plate B/A of forward joint n - 1 - j. Limits are mirrored.
        """
        links = list(self.links)
        rev: list[ChainLink] = []
        for j, link in enumerate(reversed(links)):
            alpha = self.tip_alpha_deg if j == 0 else links[len(links) - j].alpha_deg
            rev.append(ChainLink(link.kind, link.module_id, alpha))
        return DHChain(rev, self.length, base, (-self.upper[::-1], -self.lower[::-1]),
                       tip_alpha_deg=links[0].alpha_deg)

    def reversed_at(self, theta: Sequence[float]) -> DHChain:
        """:meth:`reversed` placed at the tip's current pose: its base is ``fk(theta) @ Rz(pi)``."""
        return self.reversed(self.fk(theta) @ FLIP)

    @staticmethod
    def reverse_angles(theta: Sequence[float]) -> np.ndarray:
        """Joint angles of the reversed chain for forward angles ``theta``: negated, in reverse order."""
        return -np.asarray(theta, dtype=float)[::-1]

    def join(self, other: DHChain, orientation: int = 0) -> DHChain:
        """One chain: this one, then ``other`` walked back from its tip, the tips mated in ``orientation``.

        Its tip is ``other``'s ``"base"`` face, so with ``other`` fixed at its
        base, ``solve_ik(joined, other.base_face, ...)`` docks the two tips
        using the joints of both chains. Joint angles:
        ``join_angles(theta_self, theta_other)``. ``other``'s base is ignored.
        """
        rev = other.reversed()
        first = rev.links[0]
        alpha = self.tip_alpha_deg + 90 * (orientation % 4) + first.alpha_deg
        links = list(self.links) + [ChainLink(first.kind, first.module_id, alpha)] + list(rev.links[1:])
        return DHChain(links, self.length, self.base,
                       (np.concatenate([self.lower, rev.lower]),
                        np.concatenate([self.upper, rev.upper])),
                       tip_alpha_deg=rev.tip_alpha_deg)

    @staticmethod
    def join_angles(theta_self: Sequence[float], theta_other: Sequence[float]) -> np.ndarray:
        """Angles of :meth:`join`'s chain from each chain's own (forward) angles."""
        return np.concatenate([np.asarray(theta_self, dtype=float),
                               DHChain.reverse_angles(theta_other)])

    # ------------------------------------------------------------ kinematics
    @property
    def base_face(self) -> np.ndarray:
        """The base frame turned to face back (``base @ Rz(pi)``): the first plate A's site."""
        return self.base @ FLIP

    def dh_table(self) -> list[DHParam]:
        """(a, alpha, d) per joint: entries 0..n-2 lead to the next hinge, the last is T_e.

        ``fk(theta) = base . T_pre . prod_i [Rz(theta_i) Tx(a_i) Rx(alpha_i)]``
        with ``T_pre`` from :meth:`pre_transform`.
        """
        return list(self.dh)

    def pre_transform(self) -> np.ndarray:
        """Base frame -> the first hinge frame (before its rotation): Tx(L/2), plus leading nodes."""
        return self._pre_local.copy()

    @property
    def first_hinge(self) -> np.ndarray:
        """World position of the first hinge, from which :attr:`reach` is measured."""
        return self._pre[:3, 3].copy()

    def _check(self, theta: Sequence[float] | np.ndarray) -> np.ndarray:
        th = np.asarray(theta, dtype=float).reshape(-1)
        if th.shape != (self.n,):
            raise ValueError(f"expected {self.n} joint angles, got {th.shape[0]}")
        return th

    def _cumulative(self, th: np.ndarray) -> np.ndarray:
        """W (n, 4, 4): W_i = base . T_pre . T_0 ... T_i (W_{n-1} is the tip face).

        The product is a parallel prefix scan (Hillis-Steele): log2(n) batched
        4x4 matmuls instead of n Python-level ones.
        """
        c = np.cos(th)
        s = np.sin(th)
        rz = np.empty((self.n, 2, 2))
        rz[:, 0, 0] = c
        rz[:, 0, 1] = -s
        rz[:, 1, 0] = s
        rz[:, 1, 1] = c
        m = self._template.copy()
        # Rz(theta) @ C only mixes the first two rows of C: one batched 2x2 product.
        m[:, :2, :] = rz @ self._rows01
        m[0] = self._pre @ m[0]
        step = 1
        while step < self.n:
            m[step:] = m[:-step] @ m[step:]
            step *= 2
        return m

    def _axes(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hinge axes z_i and points p_i (n, 3) in the reference frame, from W."""
        z = np.empty((self.n, 3))
        p = np.empty((self.n, 3))
        z[0], p[0] = self._pre[:3, 2], self._pre[:3, 3]
        # Rz(theta_i) keeps z and the origin, so hinge i sits where W_{i-1} ends.
        z[1:], p[1:] = w[:-1, :3, 2], w[:-1, :3, 3]
        return z, p

    def fk(self, theta: Sequence[float]) -> np.ndarray:
        """4x4 pose of the docking (tip) face in the reference frame: x = outward normal."""
        return self._cumulative(self._check(theta))[-1].copy()

    def frames(self, theta: Sequence[float]) -> np.ndarray:
        """(n, 4, 4) joint frames: at each hinge, after its rotation (half B's frame, ``m<id>_b``)."""
        th = self._check(theta)
        w = self._cumulative(th)
        # W_i = (frame after joint i) @ C_i, so undo the constant part.
        return w @ self._const_inv

    def hinge_frames(self, theta: Sequence[float]) -> np.ndarray:
        """(n, 4, 4) joint frames before each rotation (half A's frame moved to the hinge)."""
        th = self._check(theta)
        w = self._cumulative(th)
        out = np.empty((self.n, 4, 4))
        out[0] = self._pre
        out[1:] = w[:-1]
        return out

    def _face(self, w: np.ndarray, face: Face) -> tuple[np.ndarray, int]:
        """Pose of ``face`` and the number of leading joints that move it."""
        if face == "tip":
            return w[-1], self.n
        if face == "base":
            return self.base_face, 0
        if isinstance(face, tuple) and len(face) == 2 and face[0] in ("a", "b"):
            j = int(face[1])
            if not 0 <= j < self.n:
                raise ValueError(f"joint index {j} out of range for {self.n} joints")
            if face[0] == "a":
                hinge = self._pre if j == 0 else w[j - 1]
                return hinge @ self._plate_a, j
            return w[j] @ self._to_plate_b[j], j + 1
        raise ValueError(f"unknown face {face!r}: use 'tip', 'base', ('a', j) or ('b', j)")

    def face_pose(self, theta: Sequence[float], face: Face = "tip") -> np.ndarray:
        """4x4 pose of any face (x = outward normal), see :data:`Face`."""
        pose, _ = self._face(self._cumulative(self._check(theta)), face)
        return pose.copy()

    @staticmethod
    def _columns(z: np.ndarray, p: np.ndarray, point: np.ndarray, count: int
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Linear (3, n) and angular (3, n) Jacobian columns of a point moved by the first ``count`` joints.

        The paper's dT/dtheta_i = [prod_{j<i} T_j] T_i' [prod_{j>i} T_j] with
        T_i' = E_z T_i (E_z: the generator of a rotation about z) equals
        (P E_z P^-1) T: a unit rotation about the world axis z_i through p_i.
        Its velocity at the face origin is z_i x (p_e - p_i), its angular
        velocity z_i. Joints past ``count`` do not move the face: zero columns.
        """
        n = z.shape[0]
        jv = np.zeros((3, n))
        jw = np.zeros((3, n))
        if count:
            zt = z[:count].T
            d = (point - p[:count]).T
            jv[0, :count] = zt[1] * d[2] - zt[2] * d[1]
            jv[1, :count] = zt[2] * d[0] - zt[0] * d[2]
            jv[2, :count] = zt[0] * d[1] - zt[1] * d[0]
            jw[:, :count] = zt
        return jv, jw

    def fk_jacobian(self, theta: Sequence[float], face: Face = "tip"
                    ) -> tuple[np.ndarray, np.ndarray]:
        """(pose, J): the face pose and its 6 x n spatial Jacobian.

        Rows 0-2: velocity of the face origin, rows 3-5: angular velocity of
        the face frame, both in the reference frame, per unit joint rate.
        """
        th = self._check(theta)
        w = self._cumulative(th)
        z, p = self._axes(w)
        pose, count = self._face(w, face)
        jv, jw = self._columns(z, p, pose[:3, 3], count)
        return pose.copy(), np.vstack([jv, jw])

    def jacobian(self, theta: Sequence[float], face: Face = "tip") -> np.ndarray:
        """6 x n analytic spatial Jacobian of ``face`` (see :meth:`fk_jacobian`)."""
        return self.fk_jacobian(theta, face)[1]

    def clip(self, theta: Sequence[float]) -> np.ndarray:
        """``theta`` projected onto the joint limits."""
        return np.clip(self._check(theta), self.lower, self.upper)

    def __repr__(self) -> str:
        kinds = "".join("S" if link.kind == "segment" else "N" for link in self.links)
        return f"DHChain(n={self.n}, L={self.length}, links={kinds!r})"


# ---------------------------------------------------------------------------
# Inverse kinematics
# ---------------------------------------------------------------------------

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
    restarts: int = 16               # stalled short of the goal: retry from up to this many random starts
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


# A residual function maps theta to (e, J, translation residual, rotation
# residual, pose): e the weighted task error (goal - current) and J its
# weighted Jacobian d(current)/d(theta), so that J dtheta ~ e.
Residual = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, float, float, np.ndarray]]


def _yaw_rate(u: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """d(yaw)/d(theta) of the direction ``u`` (plane coordinates) under angular columns ``omega`` (3, n).

    yaw = atan2(u_y, u_x) and du = omega x u give
    d(yaw) = omega_z - u_z (u_x omega_x + u_y omega_y) / (u_x^2 + u_y^2):
    exact even when u leaves the plane (then not just the normal component).
    """
    den = float(u[0] * u[0] + u[1] * u[1])
    if abs(float(u[2])) < 1e-15:
        return omega[2]
    return omega[2] - (float(u[2]) / max(den, 1e-12)) * (u[0] * omega[0] + u[1] * omega[1])


def _task_rows(mode: str, pose: np.ndarray, jv: np.ndarray, jw: np.ndarray,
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
    jyaw = _yaw_rate(u, rp @ jw)
    if gjw is not None:
        jyaw = jyaw - _yaw_rate(ug, rp @ gjw)
    jpl = rp @ jv_rel
    e = np.array([dpl[0], dpl[1], weight * yaw_err])
    j = np.vstack([jpl[:2], weight * jyaw])
    return e, j, float(math.hypot(dpl[0], dpl[1])), abs(yaw_err)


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


def _solve(residual: Residual, theta0: np.ndarray, chain: DHChain, opt: IKOptions,
           describe: Callable[[str, np.ndarray, tuple], tuple[str, str]],
           restart: bool = True) -> IKResult:
    """Run Newton from ``theta0``; when it stops short, from seeded random starts; keep the best."""
    th, status, it, ev, cur = _newton(residual, theta0, chain.lower, chain.upper, opt)
    total_it, total_ev, starts = it, ev, 1
    if status != "converged" and restart and opt.restarts > 0:
        rng = np.random.default_rng(opt.seed)
        lo = np.where(np.isfinite(chain.lower), chain.lower, -math.pi)
        hi = np.where(np.isfinite(chain.upper), chain.upper, math.pi)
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
    code, reason = describe(status, th, cur)
    at_limit = (th >= chain.upper - 1e-12) | (th <= chain.lower + 1e-12)
    return IKResult(theta=th, converged=code == "converged", status=code, reason=reason,
                    iterations=total_it, evaluations=total_ev,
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


def _tip_residual(chain: DHChain, mode: str, goal: np.ndarray, plane: np.ndarray,
                  weight: float) -> Residual:
    """The residual of a fixed goal for the tip face, fused for speed.

    Same rows as :func:`_task_rows` (which the closed-chain case uses), but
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
        j[2] = weight * _yaw_rate(u, rp @ z)
        e = np.array([dpl[0], dpl[1], weight * yaw_err])
        return e, j, math.hypot(dpl[0], dpl[1]), abs(yaw_err), pose

    return residual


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
    proven beyond the chain's reach (status ``out_of_reach``).
    """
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

    residual = _tip_residual(chain, mode, g, pl, weight)

    # The tip stays within `reach` of the first hinge: beyond that, no angles can do it.
    d = g[:3, 3] - chain._pre[:3, 3]
    if mode == "planar":
        d = (pl[:3, :3].T @ d)[:2]
    excess = float(np.linalg.norm(d)) - chain.reach
    beyond = excess > opt.tol_translation
    describe = _describe_factory(chain, mode, _CONSTRAINTS[mode], excess if beyond else None)
    # Restarts cannot help a goal proven beyond reach: the first run's closest pose stands.
    return _solve(residual, th0, chain, opt, describe, restart=not beyond)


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
        e, j, rt, rr = _task_rows(mode, pose, jv, jw, goal, gjv, gjw, pl, weight)
        return e, j, rt, rr, pose

    describe = _describe_factory(chain, mode, _CONSTRAINTS[mode], None)
    return _solve(residual, th0, chain, opt, describe)
