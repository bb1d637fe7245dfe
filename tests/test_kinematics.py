"""The coordinator's chain kinematics: DH model, FK, Jacobian, IK, loops, reversal, mating."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from coordinator.kinematics import residuals
from coordinator.kinematics import ChainLink, DHChain, IKOptions, solve_ik, solve_loop
from physics.parts.geometry import (FLIP, interpolate_pose, invert, rot_x, rot_z,
                                    rotation_from_vector, rotation_vector, trans_x, transform)
from physics.parts.mating import (PlatePose, face_offset, incremental_goal, mated_pose,
                                  mated_transform, mating_error, nearest_orientation,
                                  pose_from_offset)
from physics.model import build_model
from physics.scenario import parse_scenario
from tests.conftest import PERFECT

L2, L3 = 0.060, 0.050
TOL_T = 1e-4                  # m: 0.1 mm
TOL_R = math.radians(0.01)    # rad


# --------------------------------------------------------------------- helpers
def random_topology(rng: np.random.Generator, n_joints: int, planar: bool,
                    node_p: float = 0.25) -> list[tuple[str, int | None, int]]:
    twists = [0, 180] if planar else [0, 90, 180, 270]
    desc: list[tuple[str, int | None, int]] = []
    for i in range(n_joints):
        if i and rng.random() < node_p:
            desc.append(("node", None, int(rng.choice(twists))))
        desc.append(("segment", i + 1, int(rng.choice(twists)) if i else 0))
    if not planar and n_joints > 1 and all(d[2] in (0, 180) for d in desc):
        desc[-1] = ("segment", n_joints, 90)      # a twisted chain has at least one twist
    return desc


def random_base(rng: np.random.Generator) -> np.ndarray:
    return transform(rng.uniform(-0.5, 0.5, 3), rng.uniform(-math.pi, math.pi, 3))


def reference_walk(chain: DHChain, theta: np.ndarray) -> tuple[np.ndarray, list, list, list]:
    """Straight product of transforms, element by element (no DH folding).

    Returns the tip face and, per segment, the plate A face, the half-B frame at
    the hinge, and the plate B face.
    """
    L = chain.length
    t = chain.base.copy()
    plate_a, half_b, plate_b = [], [], []
    j = 0
    for link in chain.links:
        t = t @ rot_x(math.radians(link.alpha_deg))
        if link.kind == "node":
            t = t @ trans_x(L)
            continue
        plate_a.append(t @ rot_z(math.pi))
        t = t @ trans_x(L / 2) @ rot_z(theta[j])
        half_b.append(t.copy())
        t = t @ trans_x(L / 2)
        plate_b.append(t.copy())
        j += 1
    return t @ rot_x(math.radians(chain.tip_alpha_deg)), plate_a, half_b, plate_b


def dh_matrix(theta: float, a: float, alpha: float, d: float) -> np.ndarray:
    """The textbook DH matrix Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def rodrigues(rv: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(rv))
    if angle < 1e-15:
        return np.eye(3)
    k = rv / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation angle (rad) between two poses."""
    rel = a[:3, :3].T @ b[:3, :3]
    cos = max(-1.0, min(1.0, (np.trace(rel) - 1) / 2))
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), math.acos(cos)


def plate(t: np.ndarray) -> PlatePose:
    return PlatePose(t[:3, 3].copy(), t[:3, :3].copy())


def within_limits(chain: DHChain, theta: np.ndarray) -> bool:
    return bool(np.all(theta >= chain.lower - 1e-12) and np.all(theta <= chain.upper + 1e-12))


# --------------------------------------------------------------------- model
def test_topology_builds_paper_dh_parameters() -> None:
    """a = (n + 1) L with n nodes between two segments, alpha the summed twist, d = 0."""
    chain = DHChain.from_topology([("segment", 1, 0), ("node", None, 90), ("node", None, 90),
                                   ("segment", 2, 0), ("segment", 3, 270), ("node", None, 0)],
                                  L2)
    dh = chain.dh_table()
    assert chain.n == 3 and chain.module_ids == [1, 2, 3]
    assert [round(p.a / L2, 9) for p in dh] == [3.0, 1.0, 1.5]    # last: T_e = L/2 + one node
    assert [p.alpha_deg for p in dh] == [180, 270, 0]
    assert all(p.d == 0 for p in dh)
    assert np.allclose(chain.pre_transform(), trans_x(L2 / 2))
    with pytest.raises(ValueError):
        ChainLink("segment", 1, 45)
    with pytest.raises(ValueError):
        ChainLink("wheel", 1, 0)
    with pytest.raises(ValueError):
        DHChain.from_topology([("node", None, 0)], L2)
    with pytest.raises(ValueError):
        chain.fk([0.0, 0.0])


@pytest.mark.parametrize("seed", range(6))
def test_fk_matches_product_of_transforms(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 30))
    chain = DHChain.from_topology(random_topology(rng, n, planar=seed % 2 == 0), L2,
                                  random_base(rng))
    for _ in range(5):
        theta = rng.uniform(-math.pi, math.pi, n)
        tip, plate_a, half_b, plate_b = reference_walk(chain, theta)
        assert np.allclose(chain.fk(theta), tip, atol=1e-12, rtol=0)
        # The paper's form: base . T_pre . prod DH(theta_i; a_i, alpha_i, d_i).
        t = chain.base @ chain.pre_transform()
        for th, p in zip(theta, chain.dh_table()):
            t = t @ dh_matrix(th, p.a, math.radians(p.alpha_deg), p.d)
        assert np.allclose(t, tip, atol=1e-12, rtol=0)
        assert np.allclose(chain.frames(theta), np.stack(half_b), atol=1e-12, rtol=0)
        unturned = np.stack([f @ rot_z(-th) for f, th in zip(half_b, theta)])
        assert np.allclose(chain.hinge_frames(theta), unturned, atol=1e-12, rtol=0)
        for j in range(n):
            assert np.allclose(chain.face_pose(theta, ("a", j)), plate_a[j], atol=1e-12, rtol=0)
            assert np.allclose(chain.face_pose(theta, ("b", j)), plate_b[j], atol=1e-12, rtol=0)


MUJOCO_CHAINS = [
    # (links, alphas, base_position_mm, base_rpy_deg, generation)
    (["segment"] * 4, [0, 0, 0], [0, 0, 0], [0, 0, 0], "G2"),
    (["segment", "node", "segment", "segment", "node", "node", "segment"],
     [90, 180, 270, 0, 90, 90], [100, -50, 300], [0, 90, 180], "G2"),
    (["segment", "segment", "node", "segment", "segment", "segment", "node", "segment"],
     [270, 90, 0, 180, 90, 270, 180], [-200, 40, 120], [90, 0, -90], "G3"),
    (["segment", "node", "node", "node", "segment", "segment"],
     [0, 90, 270, 180, 90], [30, 30, 30], [20, -30, 70], "G3"),
    (["segment"] * 12, [90, 0] * 5 + [90], [0, 0, 500], [13.7, 41.2, -100.3], "G2"),
]


@pytest.mark.parametrize("case", range(len(MUJOCO_CHAINS)))
def test_fk_matches_mujoco(case: int) -> None:
    """Every plate site and half-B body of the MuJoCo model, at random joint angles."""
    links, alphas, pos, rpy, gen = MUJOCO_CHAINS[case]
    sc = parse_scenario({"robot": "k", "generation": gen, "errors": PERFECT,
                         "joint_limit_deg": 180,
                         "chain": [{"name": "c", "links": links, "alpha_deg": alphas,
                                    "base_position_mm": pos, "base_rpy_deg": rpy}]})
    built = build_model(sc)
    model, data = built.model, mujoco.MjData(built.model)
    sc_chain = sc.chains[0]
    # The coordinator's view: the discovered topology, never the scenario's own objects.
    topology = [(link.kind, link.module_id if link.kind == "segment" else None, link.alpha_deg)
                for link in sc_chain.links]
    base = transform(sc_chain.base_position, np.radians(sc_chain.base_rpy_deg))
    chain = DHChain.from_topology(topology, sc.generation.length, base,
                                  math.radians(sc.joint_limit_deg))
    # The model's fixed frame body is the chain's base. Its pose differs from the
    # scenario's rpy only by the XML's 9 significant digits (quaternion entries).
    frame = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "c_frame")
    mujoco.mj_forward(model, data)
    frame_pose = np.eye(4)
    frame_pose[:3, :3] = data.xmat[frame].reshape(3, 3)
    frame_pose[:3, 3] = data.xpos[frame]
    exact_base = all(v % 90 == 0 for v in rpy)
    assert np.allclose(frame_pose, base, atol=1e-12 if exact_base else 5e-9, rtol=0)
    chain = chain.with_base(frame_pose)

    rng = np.random.default_rng(case)
    for _ in range(4):
        theta = rng.uniform(-math.pi, math.pi, chain.n)
        for m, th in zip(chain.module_ids, theta):
            data.qpos[built.index.joint_qpos[m]] = th
        mujoco.mj_forward(model, data)
        frames = chain.frames(theta)
        for j, m in enumerate(chain.module_ids):
            for face, side in ((0, "a"), (1, "b")):
                site = built.index.plate_sites[(m, face)]
                pose = chain.face_pose(theta, (side, j))
                assert np.allclose(pose[:3, 3], data.site_xpos[site], atol=1e-9, rtol=0)
                assert np.allclose(pose[:3, :3], data.site_xmat[site].reshape(3, 3),
                                   atol=1e-9, rtol=0)
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"m{m}_b")
            assert np.allclose(frames[j][:3, 3], data.xpos[body], atol=1e-9, rtol=0)
            assert np.allclose(frames[j][:3, :3], data.xmat[body].reshape(3, 3), atol=1e-9, rtol=0)
        tip_site = built.index.plate_sites[(chain.module_ids[-1], 1)]
        tip = chain.fk(theta)
        assert np.allclose(tip[:3, 3], data.site_xpos[tip_site], atol=1e-9, rtol=0)
        assert np.allclose(tip[:3, :3], data.site_xmat[tip_site].reshape(3, 3), atol=1e-9, rtol=0)
        # The first plate A's site faces back: base @ Rz(pi).
        first_a = built.index.plate_sites[(chain.module_ids[0], 0)]
        assert np.allclose(chain.base_face[:3, :3], data.site_xmat[first_a].reshape(3, 3),
                           atol=1e-9, rtol=0)


@pytest.mark.parametrize("seed", range(4))
def test_jacobian_is_the_paper_derivative_and_matches_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(1, 16))
    chain = DHChain.from_topology(random_topology(rng, n, planar=False), L3, random_base(rng))
    theta = rng.uniform(-1.5, 1.5, n)
    tip, jac = chain.fk_jacobian(theta)
    assert jac.shape == (6, n)
    # The paper: dT/dtheta_i = [prod_{j<i} T_j] T_i'(theta_i) [prod_{j>i} T_j].
    dh = chain.dh_table()
    mats = [dh_matrix(th, p.a, math.radians(p.alpha_deg), 0.0) for th, p in zip(theta, dh)]
    for i in range(n):
        ct, st = math.cos(theta[i]), math.sin(theta[i])
        d_rz = np.array([[-st, -ct, 0, 0], [ct, -st, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]])
        t_i_prime = d_rz @ dh_matrix(0.0, dh[i].a, math.radians(dh[i].alpha_deg), 0.0)
        d_t = chain.base @ chain.pre_transform()
        for k in range(i):
            d_t = d_t @ mats[k]
        d_t = d_t @ t_i_prime
        for k in range(i + 1, n):
            d_t = d_t @ mats[k]
        omega = d_t[:3, :3] @ tip[:3, :3].T          # skew(angular velocity)
        assert np.allclose(jac[:3, i], d_t[:3, 3], atol=1e-12, rtol=0)
        assert np.allclose(jac[3:, i], [omega[2, 1], omega[0, 2], omega[1, 0]], atol=1e-12, rtol=0)
    # Central differences, for the tip and for inner faces.
    h = 1e-6
    for face in ("tip", ("a", n - 1), ("b", n // 2)):
        _, j_face = chain.fk_jacobian(theta, face)
        for i in range(n):
            dp = np.zeros(n)
            dp[i] = h
            plus, minus = chain.face_pose(theta + dp, face), chain.face_pose(theta - dp, face)
            v = (plus[:3, 3] - minus[:3, 3]) / (2 * h)
            w = rotation_vector(plus[:3, :3] @ minus[:3, :3].T) / (2 * h)
            assert np.allclose(j_face[:3, i], v, atol=1e-7, rtol=0)
            assert np.allclose(j_face[3:, i], w, atol=1e-7, rtol=0)


def test_rotation_vector_is_the_inverse_of_rodrigues_even_near_pi() -> None:
    rng = np.random.default_rng(3)
    for angle in [0.0, 1e-10, 0.3, 2.0, 2.5, math.pi - 1e-4, math.pi - 1e-9, math.pi]:
        for _ in range(20):
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            rot = rodrigues(angle * axis)
            rv = rotation_vector(rot)
            assert np.allclose(rodrigues(rv), rot, atol=1e-9)
            assert abs(np.linalg.norm(rv) - angle) < 1e-7


def test_rotation_from_vector_is_rodrigues_and_interpolate_pose_goes_straight() -> None:
    rng = np.random.default_rng(5)
    for angle in [0.0, 1e-13, 0.4, 2.9]:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        assert np.allclose(rotation_from_vector(angle * axis), rodrigues(angle * axis),
                           atol=1e-12)
    a = transform((0.1, -0.2, 0.3), (0.2, -0.4, 1.0))
    b = transform((-0.3, 0.1, 0.0), (-0.5, 0.3, 2.0))
    assert np.allclose(interpolate_pose(a, b, 0.0), a, atol=1e-12)
    assert np.allclose(interpolate_pose(a, b, 1.0), b, atol=1e-9)
    half = interpolate_pose(a, b, 0.5)
    assert np.allclose(half[:3, 3], (a[:3, 3] + b[:3, 3]) / 2, atol=1e-12)
    turn = rotation_vector(a[:3, :3].T @ b[:3, :3])
    assert np.allclose(rotation_vector(a[:3, :3].T @ half[:3, :3]), turn / 2, atol=1e-9)


# --------------------------------------------------------------------- IK
@pytest.mark.parametrize("mode", ["pose", "planar", "position"])
def test_newton_matrix_matches_finite_differences(mode: str) -> None:
    """The solver's weighted rows: J = -de/dtheta (planar: in a tilted plane, off the solution)."""
    rng = np.random.default_rng(60)
    chain = DHChain.from_topology(random_topology(rng, 9, planar=False), L2, random_base(rng))
    theta = rng.uniform(-1, 1, 9)
    # The rotation rows are exact at zero error (d log R = identity there).
    goal = chain.fk(theta) if mode == "pose" else chain.fk(rng.uniform(-1, 1, 9))
    plane = random_base(rng)
    residual = residuals.tip_residual(chain, mode, goal, plane, 0.7)
    jac = residual(theta)[1]
    h = 1e-6
    for i in range(9):
        dp = np.zeros(9)
        dp[i] = h
        fd = -(residual(theta + dp)[0] - residual(theta - dp)[0]) / (2 * h)
        assert np.allclose(jac[:, i], fd, atol=1e-6)


IK_CASES = [(n, planar) for n in (1, 2, 6, 24, 100) for planar in (True, False)]


@pytest.mark.parametrize("n,planar", IK_CASES)
def test_ik_reaches_fk_goals(n: int, planar: bool) -> None:
    """Random chains and goals made by FK of random angles within the limits."""
    rng = np.random.default_rng(1000 * n + planar)
    chain = DHChain.from_topology(random_topology(rng, n, planar), L2, random_base(rng))
    assert chain.planar == planar or n == 1
    mode = "planar" if planar else ("pose" if n >= 6 else "position")
    goals = 8 if n < 100 else 4
    for _ in range(goals):
        target_theta = rng.uniform(chain.lower, chain.upper)
        goal = chain.fk(target_theta)
        result = solve_ik(chain, goal, mode=mode)
        assert result.converged, result.reason
        assert result.status == "converged" and "converged" in result.reason
        assert within_limits(chain, result.theta)
        reached = chain.fk(result.theta)               # judge by FK, not the solver's own figures
        assert np.allclose(reached, result.pose, atol=1e-12)
        if mode == "planar":
            rel = invert(chain.base) @ reached
            want = invert(chain.base) @ goal
            assert math.hypot(*(rel[:2, 3] - want[:2, 3])) < TOL_T
            yaw = math.atan2(rel[1, 0], rel[0, 0]) - math.atan2(want[1, 0], want[0, 0])
            assert abs((yaw + math.pi) % (2 * math.pi) - math.pi) < TOL_R
        else:
            dt, dr = pose_error(reached, goal)
            assert dt < TOL_T
            if mode == "pose":
                assert dr < TOL_R
        assert result.residual_translation < TOL_T and result.residual_rotation < TOL_R


def test_ik_six_d_on_planar_chain_is_rank_deficient_but_fine() -> None:
    """A planar chain cannot change z, roll or pitch: the SVD drops those directions."""
    rng = np.random.default_rng(5)
    chain = DHChain.from_topology(random_topology(rng, 8, planar=True), L2)
    goal = chain.fk(rng.uniform(-1.0, 1.0, 8))
    result = solve_ik(chain, goal, mode="pose")
    assert result.converged, result.reason
    dt, dr = pose_error(chain.fk(result.theta), goal)
    assert dt < TOL_T and dr < TOL_R


def test_ik_respects_joint_limits() -> None:
    rng = np.random.default_rng(11)
    limit = math.radians(30)
    chain = DHChain.from_topology([("segment", i + 1, 0) for i in range(6)], L2,
                                  joint_limits=limit)
    # Reachable, several joints exactly at a limit.
    for _ in range(4):
        target = rng.uniform(-limit, limit, 6)
        target[rng.choice(6, 2, replace=False)] = limit * rng.choice([-1, 1], 2)
        result = solve_ik(chain, chain.fk(target), mode="planar",
                          theta0=rng.uniform(-limit, limit, 6))
        assert result.converged, result.reason
        assert within_limits(chain, result.theta)
    # Reachable without limits, not within them: the result stays inside, at a limit.
    wide = DHChain.from_topology([("segment", i + 1, 0) for i in range(6)], L2,
                                 joint_limits=math.pi)
    goal = wide.fk(np.radians([80, 70, 60, 0, 0, 0]))
    result = solve_ik(chain, goal, mode="planar", options=IKOptions(restarts=3))
    assert result.starts == 4                         # restarts cannot find what is not there
    assert not result.converged and result.status == "stalled"
    assert "joint limits" in result.reason
    assert within_limits(chain, result.theta) and result.at_limit.any()
    assert np.all(np.abs(result.theta) <= limit + 1e-12)
    # Per-joint asymmetric limits.
    lo, hi = np.radians([0, -10, -20, 5, -90, 0]), np.radians([45, 10, 0, 60, 90, 1])
    asym = DHChain.from_topology([("segment", i + 1, 0) for i in range(6)], L2,
                                 joint_limits=(lo, hi))
    target = rng.uniform(lo, hi)
    result = solve_ik(asym, asym.fk(target), mode="planar")
    assert result.converged, result.reason
    assert np.all(result.theta >= lo - 1e-12) and np.all(result.theta <= hi + 1e-12)


def test_unreachable_goal_returns_closest_pose_and_reason() -> None:
    chain = DHChain.from_topology([("segment", i + 1, 0) for i in range(6)], L2)
    first_hinge = np.array([L2 / 2, 0, 0])
    direction = np.array([math.cos(0.5), math.sin(0.5), 0.0])
    goal = first_hinge + 2 * chain.reach * direction
    result = solve_ik(chain, goal, mode="position")
    assert not result.converged and result.status == "out_of_reach"
    assert "out of reach" in result.reason and "mm" in result.reason
    assert within_limits(chain, result.theta)
    # The closest pose: the chain stretched straight at the goal.
    assert abs(result.residual_translation - chain.reach) < 1e-4
    tip = chain.fk(result.theta)
    assert np.allclose(tip[:3, 3], first_hinge + chain.reach * direction, atol=1e-4)
    assert np.allclose(result.pose, tip)
    # Planar and 6-D goals too far away are refused the same way.
    far = transform(first_hinge + 3 * chain.reach * direction, (0, 0, 1.0))
    for mode in ("planar", "pose"):
        r = solve_ik(chain, far, mode=mode)
        assert not r.converged and r.status == "out_of_reach"


def _weighted_cost(chain: DHChain, theta: np.ndarray, goal: np.ndarray) -> float:
    tip = chain.fk(theta)
    rv = rotation_vector(goal[:3, :3] @ tip[:3, :3].T)
    dp = goal[:3, 3] - tip[:3, 3]
    return float(dp @ dp + (chain.length ** 2) * (rv @ rv))


@pytest.mark.parametrize("n", [1, 2])
def test_over_constrained_returns_least_squares_best(n: int) -> None:
    rng = np.random.default_rng(50 + n)
    chain = DHChain.from_topology(random_topology(rng, n, planar=False), L2, random_base(rng))
    # A 6-D goal on the chain's manifold is met exactly, though n < 6.
    goal = chain.fk(rng.uniform(chain.lower, chain.upper))
    result = solve_ik(chain, goal, mode="pose")
    assert result.converged, result.reason
    # Off the manifold: no exact solution; the result is the least-squares best.
    # (Moved back towards the chain, so that it stays within reach.)
    off = goal @ transform((-0.01, -0.006, 0.004), (0.2, -0.1, 0.3))
    result = solve_ik(chain, off, mode="pose")
    assert not result.converged and result.status == "least_squares"
    assert "least-squares" in result.reason
    grid = np.linspace(-math.pi / 2, math.pi / 2, 721 if n == 1 else 91)
    points = grid[:, None] if n == 1 else np.array(np.meshgrid(grid, grid)).reshape(2, -1).T
    best = min(_weighted_cost(chain, p, off) for p in points)
    assert result.cost <= best + 1e-12
    assert abs(result.cost - _weighted_cost(chain, result.theta, off)) < 1e-12


# --------------------------------------------------------------------- loops and reversal
@pytest.mark.parametrize("n,twists,orientation,mode", [
    (8, (0,), 0, "planar"),
    (10, (0,), 0, "pose"),
    (10, (90,), 1, "pose"),
    (12, (0, 90), 0, "pose"),
])
def test_loop_closure_head_meets_tail(n: int, twists: tuple[int, ...], orientation: int,
                                      mode: str) -> None:
    rng = np.random.default_rng(n + orientation)
    snake = DHChain.from_topology(
        [("segment", i + 1, twists[i % len(twists)] if i else 0) for i in range(n)], L3,
        random_base(rng))
    for _ in range(3):
        start = rng.uniform(-0.5, 0.5, n)
        result = solve_loop(snake, start, orientation=orientation, mode=mode)
        assert result.converged, result.reason
        assert within_limits(snake, result.theta)
        head = snake.fk(result.theta)                        # plate B of the last segment
        tail = snake.face_pose(result.theta, ("a", 0))       # plate A of the first
        assert np.allclose(tail, snake.base_face)
        assert np.linalg.norm(head[:3, 3] - tail[:3, 3]) < TOL_T          # origins coincide
        assert head[:3, 0] @ tail[:3, 0] < -math.cos(TOL_R)                # normals opposite
        err = mating_error(plate(tail), plate(head))
        assert err.orientation == orientation
        assert abs(err.gap_m) < TOL_T and err.lateral_m < TOL_T
        assert err.tilt_rad < TOL_R and abs(err.roll_rad) < TOL_R


def test_loop_between_inner_faces_with_both_ends_moving() -> None:
    """Both constrained faces move with the joints: the Jacobian is their difference."""
    rng = np.random.default_rng(21)
    snake = DHChain.from_topology([("segment", i + 1, 90 if i % 2 else 0) for i in range(14)],
                                  L3, random_base(rng))
    first, second = ("a", 2), ("b", 13)
    result = solve_loop(snake, rng.uniform(-0.4, 0.4, 14), orientation=0, first=first,
                        second=second)
    assert result.converged, result.reason
    a = snake.face_pose(result.theta, first)
    b = snake.face_pose(result.theta, second)
    dt, dr = pose_error(b, mated_pose(a, 0))
    assert dt < TOL_T and dr < TOL_R
    # The first two joints move the whole loop rigidly: changing them keeps it closed.
    moved = result.theta.copy()
    moved[:2] += [0.3, -0.2]
    dt, dr = pose_error(snake.face_pose(moved, second),
                        mated_pose(snake.face_pose(moved, first), 0))
    assert dt < TOL_T and dr < TOL_R
    # And the loop's Newton matrix equals finite differences of the mating error.
    _, j_b = snake.fk_jacobian(result.theta, second)
    _, j_a = snake.fk_jacobian(result.theta, first)
    target = mated_pose(a, 0)
    j_target = j_a.copy()
    j_target[:3] += np.cross(j_a[3:].T, target[:3, 3] - a[:3, 3]).T   # the target rides on a
    h = 1e-6
    for i in range(14):
        dp = np.zeros(14)
        dp[i] = h

        def err(th: np.ndarray) -> np.ndarray:
            tb = snake.face_pose(th, second)
            tt = mated_pose(snake.face_pose(th, first), 0)
            return np.concatenate([tb[:3, 3] - tt[:3, 3],
                                   rotation_vector(tb[:3, :3] @ tt[:3, :3].T)])

        fd = (err(result.theta + dp) - err(result.theta - dp)) / (2 * h)
        assert np.allclose(j_b[:, i] - j_target[:, i], fd, atol=1e-6)
    # The planar task with both faces moving: an 8-segment sub-loop of a planar chain.
    flat = DHChain.from_topology([("segment", i + 1, 0) for i in range(11)], L3, random_base(rng))
    for _ in range(3):
        result = solve_loop(flat, rng.uniform(-0.4, 0.4, 11), first=("a", 2), second=("b", 9),
                            mode="planar")
        assert result.converged, result.reason
        dt, dr = pose_error(flat.face_pose(result.theta, ("b", 9)),
                            mated_pose(flat.face_pose(result.theta, ("a", 2)), 0))
        assert dt < TOL_T and dr < TOL_R
    # Its Newton matrix (in-plane x, y and yaw rows, the goal riding on the
    # first face) against finite differences of the task error, off the solution.
    theta = result.theta + rng.uniform(-0.2, 0.2, 11)

    def rows(th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = flat._cumulative(th)
        z, p = flat._axes(w)
        pose, n2 = flat._face(w, ("b", 9))
        anchor, n1 = flat._face(w, ("a", 2))
        goal = mated_pose(anchor, 0)
        jv, jw = flat._columns(z, p, pose[:3, 3], n2)
        gjv, gjw = flat._columns(z, p, goal[:3, 3], n1)
        e, j, _, _ = residuals.task_rows("planar", pose, jv, jw, goal, gjv, gjw, flat._pre, L3)
        return e, j

    _, j_planar = rows(theta)
    for i in range(11):
        dp = np.zeros(11)
        dp[i] = h
        fd = -(rows(theta + dp)[0] - rows(theta - dp)[0]) / (2 * h)     # J = -de/dtheta
        assert np.allclose(j_planar[:, i], fd, atol=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_reversed_chain_is_the_same_chain_walked_backwards(seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    n = int(rng.integers(1, 12))
    desc = random_topology(rng, n, planar=False)
    if seed == 3:
        desc = [("node", None, 90)] + desc + [("node", None, 270)]   # nodes at both ends
    chain = DHChain.from_topology(desc, L2, random_base(rng))
    theta = rng.uniform(chain.lower, chain.upper)
    rev = chain.reversed_at(theta)
    r_theta = chain.reverse_angles(theta)
    assert np.allclose(r_theta, -theta[::-1])
    assert rev.module_ids == chain.module_ids[::-1]
    assert np.allclose(rev.base, chain.fk(theta) @ FLIP)
    # Its tip is the forward base face; its plates are the forward ones swapped.
    assert np.allclose(rev.fk(r_theta), chain.base_face, atol=1e-12)
    for j in range(n):
        assert np.allclose(rev.face_pose(r_theta, ("b", j)),
                           chain.face_pose(theta, ("a", n - 1 - j)), atol=1e-12)
        assert np.allclose(rev.face_pose(r_theta, ("a", j)),
                           chain.face_pose(theta, ("b", n - 1 - j)), atol=1e-12)
    # Limits mirror, so reversed angles of valid angles stay valid.
    assert within_limits(rev, r_theta)
    assert np.allclose(rev.lower, -chain.upper[::-1]) and np.allclose(rev.upper, -chain.lower[::-1])
    # Twice reversed is the original.
    back = rev.reversed_at(r_theta)
    assert [(x.kind, x.alpha_deg) for x in back.links] == [(x.kind, x.alpha_deg) for x in chain.links]
    assert np.allclose(back.base, chain.base, atol=1e-12)
    assert np.allclose(back.fk(theta), chain.fk(theta), atol=1e-12)
    # The reversed Jacobian: how the forward base face would move if the forward
    # tip were held fixed and forward joint n - 1 - j turned by -h.
    j_rev = rev.jacobian(r_theta)
    local = chain.with_base(np.eye(4))
    tip = chain.fk(theta)
    h = 1e-6

    def base_face_with_tip_fixed(th: np.ndarray) -> np.ndarray:
        return tip @ invert(local.fk(th)) @ FLIP

    for j in range(n):
        d = np.zeros(n)
        d[n - 1 - j] = h
        plus, minus = base_face_with_tip_fixed(theta - d), base_face_with_tip_fixed(theta + d)
        assert np.allclose(j_rev[:3, j], (plus[:3, 3] - minus[:3, 3]) / (2 * h), atol=1e-7)
        assert np.allclose(j_rev[3:, j],
                           rotation_vector(plus[:3, :3] @ minus[:3, :3].T) / (2 * h), atol=1e-7)


def test_join_docks_two_chains_through_one_ik() -> None:
    """Chain a, then chain b walked back from its tip: the tips mate in orientation k."""
    rng = np.random.default_rng(31)
    a = DHChain.from_topology(random_topology(rng, 7, planar=False), L3, random_base(rng))
    b_shape = DHChain.from_topology(random_topology(rng, 5, planar=False), L3)
    for k in range(4):
        joined = a.join(b_shape, k)
        assert joined.n == a.n + b_shape.n
        theta_a, theta_b = rng.uniform(-1, 1, a.n), rng.uniform(-1, 1, b_shape.n)
        # Place b where its tip mates a's tip, then check that from both sides.
        b_base_face = joined.fk(DHChain.join_angles(theta_a, theta_b))
        b = b_shape.with_base(b_base_face @ FLIP.T)
        assert np.allclose(b.base_face, b_base_face)
        assert np.allclose(b.fk(theta_b), mated_pose(a.fk(theta_a), k), atol=1e-12)
        assert nearest_orientation(b.fk(theta_b), a.fk(theta_a)) == k
    # Docking with all 12 joints: b's base is fixed, solve the joined chain for it.
    b = b_shape.with_base(a.base @ transform((0.25, 0.1, 0.05), (0.3, 0.2, 2.5)))
    joined = a.join(b, 2)
    result = solve_ik(joined, b.base_face, mode="pose")
    assert result.converged, result.reason
    theta_a, theta_b = result.theta[:a.n], DHChain.reverse_angles(result.theta[a.n:])
    dt, dr = pose_error(b.fk(theta_b), mated_pose(a.fk(theta_a), 2))
    assert dt < TOL_T and dr < TOL_R


# --------------------------------------------------------------------- docking helpers
def test_mated_pose_convention() -> None:
    rng = np.random.default_rng(41)
    other = random_base(rng)
    for k in range(4):
        t = mated_pose(other, k)
        assert np.allclose(t[:3, 3], other[:3, 3])                 # origins coincide
        assert np.allclose(t[:3, 0], -other[:3, 0])                # normals opposite
        assert np.allclose(t, other @ mated_transform(k))          # physics' convention
        assert np.allclose(mated_pose(t, k), other)                # symmetric
        assert nearest_orientation(t, other) == k == nearest_orientation(other, t)
        err = mating_error(plate(other), plate(t))
        assert err.orientation == k and err.tilt_rad < 1e-9 and abs(err.roll_rad) < 1e-9
        # A gap backs the face off along the other's normal.
        gap = mated_pose(other, k, gap=0.03)
        assert np.allclose(gap[:3, 3], other[:3, 3] + 0.03 * other[:3, 0])
        assert np.allclose(gap[:3, :3], t[:3, :3])
    # A chain's own connection of twist alpha is a mating in orientation alpha / 90.
    chain = DHChain.from_topology([("segment", 1, 0), ("segment", 2, 90), ("segment", 3, 180),
                                   ("segment", 4, 270)], L2)
    theta = rng.uniform(-1, 1, 4)
    for j, alpha in ((1, 90), (2, 180), (3, 270)):
        b_face = chain.face_pose(theta, ("b", j - 1))
        assert np.allclose(chain.face_pose(theta, ("a", j)), mated_pose(b_face, alpha // 90))


def test_face_offset_and_incremental_goal() -> None:
    rng = np.random.default_rng(43)
    other = random_base(rng)
    target = mated_pose(other, 1)
    assert np.allclose(face_offset(target, target), 0.0)
    # Components: along the target's own axes, angles as Rz(yaw) Ry(pitch) Rx(roll).
    shifted = target @ trans_x(0.004)
    assert np.allclose(face_offset(shifted, target), [0.004, 0, 0, 0, 0, 0])
    lateral = target.copy()
    lateral[:3, 3] += 0.005 * target[:3, 1]
    assert np.allclose(face_offset(lateral, target), [0, 0.005, 0, 0, 0, 0])
    yawed = target @ rot_z(math.radians(10))
    assert np.allclose(face_offset(yawed, target), [0, 0, 0, 0, 0, math.radians(10)])
    for _ in range(10):
        offset = np.concatenate([rng.uniform(-0.03, 0.03, 3), rng.uniform(-0.7, 0.7, 3)])
        face = target @ pose_from_offset(offset)
        assert np.allclose(face_offset(face, target), offset)
        # T_g = T T_o: T_o the inverse offset takes the face onto the target.
        t_o = invert(pose_from_offset(face_offset(face, target)))
        assert np.allclose(incremental_goal(face, t_o), target)
        small = incremental_goal(face, -0.1 * offset)        # a 6-D offset works too
        assert np.allclose(small, face @ pose_from_offset(-0.1 * offset))
    with pytest.raises(ValueError):
        incremental_goal(target, np.zeros(5))


def test_incremental_ik_moves_follow_the_paper() -> None:
    """Medium-range style: small moves T_g = T T_o through IK close on a mated target."""
    rng = np.random.default_rng(47)
    arm = DHChain.from_topology([("segment", i + 1, 90 if i % 2 else 0) for i in range(8)], L3)
    theta = rng.uniform(-0.8, 0.8, arm.n)
    target = arm.fk(theta + rng.uniform(-0.3, 0.3, arm.n))     # a reachable face pose nearby
    assert face_offset(arm.fk(theta), target)[:3] @ face_offset(arm.fk(theta), target)[:3] > 1e-4
    for _ in range(16):
        face = arm.fk(theta)
        t_o = invert(pose_from_offset(face_offset(face, target)))    # all the way
        half = 0.5 * face_offset(t_o, np.eye(4))                     # half of it, as 6-D
        result = solve_ik(arm, incremental_goal(face, half), theta0=theta, mode="pose")
        assert result.converged, result.reason
        assert np.max(np.abs(result.theta - theta)) < 0.5       # small moves, small steps
        theta = result.theta
    dt, dr = pose_error(arm.fk(theta), target)     # 2^-16 of the way left
    assert dt < TOL_T and dr < TOL_R
