"""Medium-range methods (coordinator/medium_range.py): computed offset and centering.

All on the pure-numpy IR model of physics/optics.py: the coordinator side uses only the
nominal model; the "world" side of these tests makes readings from nominal or sampled
plates (PlateOptics.sample), with noise and the A/D where it matters.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator import medium_range as mr
from coordinator.medium_range import model
from physics.optics import ambient_subtracted, sample_plate, VariationSpec
from physics.parts.ir_model import facing_readings, reading_labels
from physics.parts.ir_parts import adc, ADC_MAX, G2_BLIND_GAP
from physics.parts.mating import aligned_offset, offset_transform

MM = 1e-3
DEG = math.pi / 180

# The paper's G2 equations as test_optics.py states them (III-B).
PAPER_G2 = {
    "y": ["B12+D22+B11+D21=A12+C22+A11+C21", "B22+D12+B21+D11=A22+C12+A21+C11"],
    "z": ["A12+B12+D21+C21=C22+D22+B11+A11", "A22+B22+D11+C11=C12+D12+B21+A21"],
    "alpha": ["B12+A11+D22+C21=A12+B11+C22+D21", "D12+C11+B22+A21=C12+D11+A22+B21"],
    "beta": ["A12+B11+B12+A11=C22+D21+D22+C21", "A22+B21+B22+A21=C12+D11+D12+C11"],
    "gamma": ["B12+C22+B11+C21=A12+D22+A11+D21", "A22+D12+A21+D11=B22+C12+B21+C11"],
}

# Every dimension each G3 equation holds under (the G3_EQUATIONS docstring).
G3_INVARIANT = {
    "y1": "y beta gamma", "y2": "y beta gamma",
    "z1": "z alpha beta", "z2": "z alpha beta",
    "alpha1": "y z alpha beta", "alpha2": "y z alpha gamma",
    "beta1": "y z beta", "beta2": "y z beta",
    "gamma1": "y z beta gamma", "gamma2": "y z alpha gamma",
}

DIMS = ("y", "z", "alpha", "beta", "gamma")


# --------------------------------------------------------------------------- the "world"

RIM = np.array([[0.0, sy * 0.0225, sz * 0.0225, 1.0]
                for sy in (-1, 0, 1) for sz in (-1, 0, 1) if (sy, sz) != (0, 0)])


def contact(p: np.ndarray) -> np.ndarray:
    """Plates cannot pass through each other: push plate 2 back until its rim is clear."""
    xs = (offset_transform(p) @ RIM.T)[0]
    if xs.min() < 0:
        p = p.copy()
        p[0] -= xs.min()
    return p


def world_readings(gen: str, p: np.ndarray, plates=(None, None),
                   rng: np.random.Generator | None = None, ambient: float = 60.0) -> np.ndarray:
    """What the coordinator receives for centering: noisy, ambient-subtracted A/D readings
    (rng given) or noise-free ones clipped at full scale."""
    p1, p2 = plates
    if gen == "G3":
        clean = np.concatenate([facing_readings("G3", p, p1, p2, emitting_plate=1),
                                facing_readings("G3", p, p1, p2, emitting_plate=2)])
    else:
        clean = facing_readings("G2", p, p1, p2)
    if rng is None:
        return np.minimum(clean, ADC_MAX)
    return ambient_subtracted(clean, ambient, ambient, rng).astype(float)


def run_centering(gen: str, start: np.ndarray, steps: int, plates=(None, None),
                  rng: np.random.Generator | None = None,
                  gap_estimate: float | None = None) -> np.ndarray:
    """Read, step by step_scale * delta, repeat; G2 tracks its gap estimate by the moves."""
    p = contact(start.copy())
    ambient = 60.0 if rng is not None else 0.0
    for _ in range(steps):
        st = mr.centering_step(gen, world_readings(gen, p, plates, rng), gap=gap_estimate,
                               ambient=ambient)
        move = st.step_scale * st.delta
        p = contact(p + move)
        if gap_estimate is not None:
            gap_estimate += move[0]
    return p


def errors(p: np.ndarray, truth: np.ndarray | None = None) -> tuple[float, float, float]:
    """(gap mm, lateral mm, largest angle deg) of p from the aligned pose (or from truth)."""
    e = p - (truth if truth is not None else aligned_offset(0.0))
    return (e[0] / MM, math.hypot(e[1], e[2]) / MM, float(np.max(np.abs(e[3:]))) / DEG)


def random_start(rng: np.random.Generator, gap: float, lateral: float = 0.004,
                 angle: float = 5.0) -> np.ndarray:
    p = aligned_offset(gap)
    p[1:3] = rng.uniform(-lateral, lateral, 2)
    p[3:] += np.radians(rng.uniform(-angle, angle, 3))
    return p


def imbalance(gen: str, p: np.ndarray) -> np.ndarray:
    _, cmat = mr.equation_matrix(gen)
    return cmat @ mr.centering_model(gen, p)


# --------------------------------------------------------------------------- computed offset

# (gap, y, z) mm, (alpha - pi, beta, gamma) deg: inside 10-50 mm, up to 15 mm and 15 deg
G3_OFFSETS = [
    ((30.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((12.0, 3.0, -2.0), (4.0, -3.0, 5.0)),
    ((20.0, -8.0, 5.0), (-10.0, 6.0, 3.0)),
    ((25.0, 15.0, -10.0), (5.0, 12.0, -8.0)),
    ((35.0, -5.0, 12.0), (15.0, -10.0, 10.0)),
    ((45.0, 10.0, 6.0), (-8.0, 4.0, -15.0)),
    ((50.0, -12.0, -12.0), (12.0, 15.0, 12.0)),
    ((16.0, 6.0, 8.0), (-12.0, -6.0, -12.0)),
]


def offset(trans_mm, angles_deg) -> np.ndarray:
    p = np.array([*np.asarray(trans_mm) * MM, *np.radians(angles_deg)])
    p[3] += math.pi
    return p


@pytest.mark.parametrize("emitting_plate", [1, 2])
def test_computed_offset_recovers_known_g3_offsets(emitting_plate: int) -> None:
    for trans, ang in G3_OFFSETS:
        truth = offset(trans, ang)
        readings = facing_readings("G3", truth, emitting_plate=emitting_plate)
        est = mr.estimate_offset("G3", readings, aligned_offset(0.030),
                                 emitting_plate=emitting_plate)
        err = est.offset - truth
        assert est.converged, (trans, ang)
        assert np.max(np.abs(err[:3])) < 0.5 * MM, (trans, ang, err)
        assert np.max(np.abs(err[3:])) < 0.5 * DEG, (trans, ang, err)
        assert est.residual < 0.1 and math.isfinite(est.condition)
        assert est.singular_values.shape == (6,) and np.all(np.diff(est.singular_values) <= 0)


def test_computed_offset_reports_the_well_conditioned_g3_band() -> None:
    """Quantised aligned readings: inside 10-50 mm the noise-limited error (std_error) is
    small; below ~10 mm the opposite pairs saturate (left out, and the cross pairs alone
    give a far answer, flagged unconverged); beyond 50 mm the signal sinks toward the noise."""
    def estimate(gap_mm: float) -> mr.OffsetEstimate:
        readings = adc(facing_readings("G3", aligned_offset(gap_mm * MM))).astype(float)
        return mr.estimate_offset("G3", readings)

    band = {g: estimate(g) for g in (12.0, 20.0, 30.0, 40.0, 50.0)}
    for g, est in band.items():
        assert est.converged and abs(est.gap - g * MM) < 0.5 * MM, g
        assert np.max(est.std_error[:3]) < 1.0 * MM, g
        assert np.max(est.std_error[3:]) < 2.5 * DEG, g
    for g in (5.0, 8.0):
        est = estimate(g)
        assert est.used.sum() == 12                      # the four opposite pairs saturated
        assert not est.converged, g
    far = estimate(75.0)
    assert far.converged
    assert np.max(far.std_error[:3]) > 2 * max(np.max(e.std_error[:3]) for e in band.values())
    assert np.max(far.std_error[3:]) > 2.5 * DEG
    # Beyond the saturation edge the smallest singular value (noise sigmas per mm / degree)
    # falls off with distance.
    smallest = [band[g].singular_values[-1] for g in (20.0, 30.0, 40.0, 50.0)]
    smallest.append(far.singular_values[-1])
    assert all(a > b for a, b in zip(smallest, smallest[1:]))


def _variation_trial(gen: str, gaps_mm, seeds, **kw) -> np.ndarray:
    """(converged, translation error mm, largest angle error deg) per seed and offset."""
    rows = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        plates = sample_plate(gen, rng), sample_plate(gen, rng)
        for gap in gaps_mm:
            truth = random_start(rng, gap * MM)
            clean = facing_readings(gen, truth, *plates)
            readings = ambient_subtracted(clean, 60.0, 60.0, rng).astype(float)
            est = mr.estimate_offset(gen, readings, ambient=60.0, **kw)
            err = est.offset - truth
            rows.append((est.converged, np.linalg.norm(err[:3]) / MM,
                         np.max(np.abs(err[3:])) / DEG))
    return np.array(rows)


def test_computed_offset_fails_on_g2_part_variation_but_g3_stays_usable() -> None:
    """Paper III-D / IV-B, statistically over fixed seeds: sampled plates (mounting, tilt,
    gain), noise and A/D; offsets of a few mm / degrees in each generation's working range.
    Usable: converged, within 5 mm and 15 degrees (what medium range needs to approach)."""
    seeds = range(12)
    g2 = _variation_trial("G2", (28.0, 34.0, 40.0), seeds)
    g3 = _variation_trial("G3", (15.0, 25.0, 35.0), seeds)

    def usable(rows: np.ndarray) -> np.ndarray:
        return (rows[:, 0] == 1) & (rows[:, 1] < 5.0) & (rows[:, 2] < 15.0)

    # Measured (seeds 0-11): G2 usable 14 %, median translation error 7.0 mm, converged in
    # under half (its lensed parts saturate or go blind); G3 usable 75 %, 3.0 mm, always
    # converged. Three other blocks of 12 seeds: G2 14-17 %, G3 58-75 %.
    assert usable(g2).mean() < 0.35
    assert np.median(g2[:, 1]) > 5.0 and np.mean(g2[:, 0]) < 0.7
    assert usable(g3).mean() > 0.5
    assert np.median(g3[:, 1]) < 4.0 and np.mean(g3[:, 0]) > 0.9
    assert np.median(g2[:, 1]) > 1.8 * np.median(g3[:, 1])
    # G3's remaining error is mostly angle from part-to-part gain spread. Fitting each
    # part's gain with a datasheet-like 15 % prior halves it (8.4 -> 3.8 deg median here)
    # at some cost in the gap, which the overall brightness no longer pins down alone.
    g3_gains = _variation_trial("G3", (15.0, 25.0, 35.0), seeds, gain_prior=0.15)
    assert usable(g3_gains).mean() > 0.6
    assert np.median(g3_gains[:, 2]) < 0.7 * np.median(g3[:, 2])
    assert np.percentile(g3_gains[:, 2], 90) < np.percentile(g3[:, 2], 90)


def test_gain_fit_recovers_offset_and_gains_on_gain_only_variation() -> None:
    rng = np.random.default_rng(11)
    spec = VariationSpec(position_sigma=0.0, tilt_sigma=0.0, gain_sigma=0.15)
    p1, p2 = sample_plate("G3", rng, spec), sample_plate("G3", rng, spec)
    truth = offset((20.0, 2.0, -3.0), (4.0, -2.0, 3.0))
    readings = facing_readings("G3", truth, p1, p2)
    plain = mr.estimate_offset("G3", readings)
    fitted = mr.estimate_offset("G3", readings, gain_prior=0.15)
    names, _ = mr.part_incidence("G3")
    assert len(names) == 8 and fitted.log_gains.shape == (8,)
    e_plain, e_fit = errors(plain.offset, truth), errors(fitted.offset, truth)
    assert e_fit[2] < 0.5 * e_plain[2] and e_fit[1] < e_plain[1] + 0.2
    # The product structure is recovered up to the overall emitter/detector split.
    true_log = np.log(np.concatenate([p1.emitter_gains, p2.detector_gains]))
    pairwise = (true_log[:4, None] + true_log[None, 4:]).ravel()
    fit_pairwise = (fitted.log_gains[:4, None] + fitted.log_gains[None, 4:]).ravel()
    assert np.corrcoef(pairwise, fit_pairwise)[0, 1] > 0.8


def test_computed_offset_needs_enough_readings() -> None:
    readings = np.zeros(16)
    readings[:3] = 100.0
    est = mr.estimate_offset("G3", readings)
    assert not est.converged and est.used.sum() == 3 and math.isinf(est.condition)
    with pytest.raises(ValueError):
        mr.estimate_offset("G3", np.zeros(32))


# --------------------------------------------------------------------------- centering equations

def test_g2_equations_are_the_papers_verbatim() -> None:
    names, cmat = mr.equation_matrix("G2")
    assert names == ("y1", "y2", "z1", "z2", "alpha1", "alpha2", "beta1", "beta2",
                     "gamma1", "gamma2")
    idx = {lab: i for i, lab in enumerate(mr.centering_labels("G2"))}
    for dim, equations in PAPER_G2.items():
        for k, eq in enumerate(equations):
            left, right = eq.split("=")
            row = np.zeros(16)
            for t in left.split("+"):
                row[idx[t]] += 1
            for t in right.split("+"):
                row[idx[t]] -= 1
            assert np.array_equal(cmat[names.index(f"{dim}{k + 1}")], row), (dim, k)


@pytest.mark.parametrize("gen,gaps", [("G2", (0.025, 0.030, 0.036)),
                                      ("G3", (0.003, 0.015, 0.030, 0.045))])
def test_centering_pairs_hold_as_their_own_dimension_changes(gen: str, gaps) -> None:
    names, _ = mr.equation_matrix(gen)
    for d, dim in enumerate(DIMS, start=1):
        rows = [names.index(f"{dim}1"), names.index(f"{dim}2")]
        span = np.linspace(-0.008, 0.008, 7) if d < 3 else np.radians(np.linspace(-20, 20, 7))
        for gap in gaps:
            for v in span:
                p = aligned_offset(gap)
                p[d] += v
                total = mr.centering_model(gen, p).sum()
                assert total > 50
                assert np.all(np.abs(imbalance(gen, p)[rows]) < 1e-9 * total), (dim, gap, v)
        # ... and the pair is informative: some other dimension unbalances it.
        worst = 0.0
        for other in set(range(1, 6)) - {d}:
            p = aligned_offset(gaps[len(gaps) // 2])
            p[other] += 0.003 if other < 3 else math.radians(8)
            worst = max(worst, np.max(np.abs(imbalance(gen, p)[rows]))
                        / mr.centering_model(gen, p).sum())
        assert worst > 0.005, dim


def test_g3_equations_hold_under_every_dimension_stated_and_no_other() -> None:
    names, cmat = mr.equation_matrix("G3")
    labels = mr.centering_labels("G3")
    assert len(labels) == 32 and len(set(labels)) == 32
    assert labels[:16] == tuple(f"1{lab.replace('>', '>2')}" for lab in reading_labels("G3"))
    for row in cmat:                                   # U and V: same number of terms
        assert row.sum() == 0 and set(np.unique(row)) <= {-1.0, 0.0, 1.0}
    for n, name in enumerate(names):
        holds = set()
        for d, dim in enumerate(DIMS, start=1):
            span = np.linspace(-0.006, 0.006, 5) if d < 3 else np.radians(np.linspace(-15, 15, 5))
            offs = np.stack([aligned_offset(g) for g in (0.004, 0.02, 0.04) for _ in span])
            offs[:, d] += np.tile(span, 3)
            r = mr.centering_model("G3", offs)
            if np.all(np.abs(r @ cmat[n]) < 1e-9 * r.sum(axis=1)):
                holds.add(dim)
        assert holds == set(G3_INVARIANT[name].split()), name


@pytest.mark.parametrize("gen,gap", [("G2", 0.028), ("G3", 0.020), ("G3", 0.045)])
def test_the_equations_together_determine_all_five_dimensions(gen: str, gap: float) -> None:
    names, cmat = mr.equation_matrix(gen)
    grads = cmat @ mr.centering_jacobian(gen, gap)[:, 1:]
    s = np.linalg.svd(grads, compute_uv=False)
    assert s[-1] > 1e-2 * s[0], s
    if gen == "G3":
        # "More linear" (IV-B): each G3 equation senses essentially one combination.
        for dim in ("alpha1", "gamma1"):
            g = np.abs(grads[names.index(dim)])
            assert np.sort(g)[-2] < 1e-6 * g.max()      # alpha1 senses gamma only, and so on


# --------------------------------------------------------------------------- centering step

def test_centering_step_is_the_papers_gauss_newton_step() -> None:
    """E = (U - V)^2 / 2 per equation; undamped, H dp + J = 0; G2's x energy is 1/2 sum X^2."""
    p = offset((30.0, 1.0, -0.5), (1.0, -1.5, 0.8))
    r = mr.centering_model("G2", p)
    st = mr.centering_step("G2", r, gap=0.030, damping=0.0, relative_damping=0.0)
    names, cmat = mr.equation_matrix("G2")
    assert st.names == names
    assert np.allclose(st.energies, 0.5 * (cmat @ r) ** 2)
    dp = st.delta[1:] / mr.SCALE[1:]                   # mm, degrees
    assert np.allclose(st.H @ dp + st.J, 0.0, atol=1e-6 * np.abs(st.J).max())
    assert st.energy_x == pytest.approx(0.5 * np.sum(r ** 2))
    # One undamped step from a small offset lands much closer to centred (mm / degrees).
    def off(q: np.ndarray) -> float:
        return float(np.linalg.norm((q - aligned_offset(0.03))[1:] / mr.SCALE[1:]))

    after = p.copy()
    after[1:] += st.delta[1:]
    assert off(after) < 0.5 * off(p)


def test_centering_step_is_small_gated_and_holds_where_it_cannot_see() -> None:
    # Off centre: a direction, scaled to one small move, and no x step yet.
    p = offset((20.0, 3.0, -3.0), (5.0, -4.0, 4.0))
    st = mr.centering_step("G3", mr.centering_model("G3", p))
    move = st.step_scale * st.delta
    assert 0 < st.step_scale <= 0.5 and not st.centred
    assert np.linalg.norm(move[:3]) <= 0.002 + 1e-12
    assert np.linalg.norm(move[3:]) <= math.radians(3) + 1e-12
    assert st.delta[0] == 0.0
    assert np.sign(st.delta[1]) == -1 and np.sign(st.delta[2]) == 1     # back toward centre
    assert abs(st.gap - 0.020) < 0.002                                  # fitted from readings
    # Centred: the gap closes.
    st = mr.centering_step("G3", mr.centering_model("G3", aligned_offset(0.02)))
    assert st.centred and st.delta[0] < 0 and np.allclose(st.delta[1:], 0, atol=1e-12)
    # G3 below 10 mm: opposite pairs saturated, so everything but x is held.
    p = offset((6.0, 2.0, 1.0), (3.0, 2.0, -2.0))
    st = mr.centering_step("G3", np.minimum(mr.centering_model("G3", p), ADC_MAX))
    assert not any(st.used[st.names.index(n)] for n in mr.ANGLE_SENSING["G3"])
    assert np.all(st.delta[1:] == 0) and st.delta[0] < 0
    # G2 never closes its gap estimate below the blind distance (+ margin) ...
    st = mr.centering_step("G2", mr.centering_model("G2", aligned_offset(0.026)), gap=0.026)
    assert st.delta[0] == pytest.approx(mr.G2_MIN_GAP - 0.026)
    # ... and past its curves' peak holds the rest and closes in.
    p = offset((40.0, 2.0, 1.0), (3.0, 2.0, -2.0))
    st = mr.centering_step("G2", mr.centering_model("G2", p), gap=0.040)
    assert st.delta[0] == -0.002 and np.all(st.delta[1:] == 0)


def test_repeated_centering_converges_on_nominal_g3() -> None:
    rng = np.random.default_rng(5)
    for gap in (0.018, 0.022, 0.030):
        for _ in range(2):
            start = random_start(rng, gap)
            gap_mm, lateral, angle = errors(run_centering("G3", start, 70))
            assert abs(gap_mm) < 1.0 and math.hypot(gap_mm, lateral) < 1.0, (start, gap_mm)
            assert angle < 1.0, start


def test_repeated_centering_brings_g2_within_short_range_tolerance_at_a_gap() -> None:
    """G2 ends centred at a gap above its 20 mm blind distance; short range closes x."""
    rng = np.random.default_rng(6)
    for gap in (0.028, 0.032, 0.034):
        for err in (-0.002, 0.002):                 # the coordinator's gap estimate is off
            start = random_start(rng, gap)
            p = run_centering("G2", start, 60, gap_estimate=gap + err)
            gap_mm, lateral, angle = errors(p)
            assert lateral < 3.0 and angle < 8.0, (start, lateral, angle)
            assert lateral < 0.5 and angle < 1.0     # nominal plates: much better than that
            assert G2_BLIND_GAP / MM < gap_mm < gap / MM, gap_mm


@pytest.mark.parametrize("gen,gap,steps", [("G2", 0.032, 60), ("G3", 0.015, 60)])
def test_centering_is_robust_to_part_variation(gen: str, gap: float, steps: int) -> None:
    """Paper III-D: centering "more consistently brought the mating modules to within an
    acceptable starting position for the short range phase" (3 mm, 8 degrees) -- with
    sampled plates, reading noise and the A/D, in most seeds (here all but at most one)."""
    within, finals = 0, []
    seeds = range(10)
    for seed in seeds:
        rng = np.random.default_rng(seed)
        plates = sample_plate(gen, rng), sample_plate(gen, rng)
        start = random_start(rng, gap)
        p = run_centering(gen, start, steps, plates, rng,
                          gap_estimate=gap if gen == "G2" else None)
        gap_mm, lateral, angle = errors(p)
        finals.append(gap_mm)
        within += lateral < 3.0 and angle < 8.0
    assert within >= len(seeds) - 1
    if gen == "G2":
        assert all(f > G2_BLIND_GAP / MM for f in finals)
    else:
        assert np.median(finals) < 3.0              # G3 closes the gap too


# --------------------------------------------------------------------------- method choice

def test_choose_method_uses_computed_offset_only_in_its_band() -> None:
    def g3(gap_mm: float) -> np.ndarray:
        return adc(facing_readings("G3", aligned_offset(gap_mm * MM))).astype(float)

    assert mr.choose_method("G2", facing_readings("G2", aligned_offset(0.03))).method \
        == "centering"
    for gap in (15.0, 30.0, 45.0):
        choice = mr.choose_method("G3", g3(gap))
        assert choice.method == "computed_offset" and abs(choice.gap - gap * MM) < 2 * MM, gap
    for gap in (5.0, 9.0):
        assert mr.choose_method("G3", g3(gap)).method == "centering"      # saturated
    assert mr.choose_method("G3", g3(70.0)).method == "centering"         # too far
    # With the last estimate: its gap and its conditioning decide.
    near = mr.estimate_offset("G3", g3(25.0))
    far = mr.estimate_offset("G3", g3(70.0))
    assert mr.choose_method("G3", g3(25.0), near).method == "computed_offset"
    choice = mr.choose_method("G3", g3(70.0), far)
    assert choice.method == "centering" and choice.gap == pytest.approx(far.gap)
    # 32 centering readings work too.
    both = np.minimum(mr.centering_model("G3", aligned_offset(0.03)), ADC_MAX)
    assert mr.choose_method("G3", both).method == "computed_offset"


@pytest.mark.parametrize("gen", ["G2", "G3"])
def test_cached_derivatives_and_docked_readings_are_the_models_own(gen: str) -> None:
    """The step's caches give exactly what the model computes afresh, and cannot be changed."""
    gap = 0.0275
    _, fresh = model.fd_jacobian(lambda q: mr.centering_model(gen, q), aligned_offset(gap),
                              model.FD_STEPS)
    for _ in range(2):              # the first call fills the cache, the second reads it
        jac = mr.centering_jacobian(gen, gap)
        assert np.array_equal(jac, fresh * mr.SCALE)
        assert not jac.flags.writeable
    docked = model.docked_readings(gen)
    assert np.array_equal(docked, mr.centering_model(gen, aligned_offset(0.0)))
    with pytest.raises(ValueError):
        docked[0] = 1.0
