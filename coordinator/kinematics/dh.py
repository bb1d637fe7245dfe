"""The chain model for the coordinator: DH parameters built on the fly, FK, analytic Jacobian.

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

Inverse kinematics: :mod:`coordinator.kinematics.ik`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Literal, Sequence, Union

import numpy as np

from physics.parts.geometry import FLIP, invert, quarter_rot_x, trans_x

Kind = Literal["segment", "node"]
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
