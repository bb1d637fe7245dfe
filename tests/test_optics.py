"""IR optics model (physics/optics.py) and the IR curve writer (deploy/ir_curve.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from deploy.ir_curve import main as ir_curve_main
from deploy.ir_curve import write_ir_curves
from physics.optics import ambient_subtracted, AmbientLight, sample_plate, VariationSpec
from physics.parts.datasheet import datasheet, DATASHEETS
from physics.parts.ir_model import facing_readings, intensity_matrix, nominal_plate, PlateOptics, reading_labels
from physics.parts.ir_parts import adc, ADC_MAX, G2_EMITTER_H, G2_EMITTER_W, G2_RECEIVER_D, G3_PAIR_RADIUS
from physics.parts.mating import aligned_offset, offset_transform

MM = 1e-3


def aligned(gaps_m: np.ndarray) -> np.ndarray:
    return np.stack([aligned_offset(g) for g in np.atleast_1d(gaps_m)])


def index_of(generation: str) -> dict[str, int]:
    return {name: i for i, name in enumerate(reading_labels(generation))}


# --------------------------------------------------------------------------- layouts and geometry

def test_layouts_follow_the_paper_and_fit_the_plates() -> None:
    g2, g3 = datasheet("G2").ir.optics.layout, datasheet("G3").ir.optics.layout
    w, h, d = G2_EMITTER_W, G2_EMITTER_H, G2_RECEIVER_D
    assert np.allclose(g2.emitter_positions, [[0, -w, h], [0, w, h], [0, -w, -h], [0, w, -h]])
    assert np.allclose(g2.detector_positions, [[0, 0, d], [0, 0, -d]])
    for lay, plate in ((g2, 0.050), (g3, 0.045)):
        assert lay.plate_size == plate
        for pts in (lay.emitter_positions, lay.detector_positions):
            assert np.all(np.abs(pts[:, 1:]) < plate / 2 - 0.002)   # inside the plate edges
        for dirs in (lay.emitter_directions, lay.detector_directions):
            assert np.allclose(dirs, [1, 0, 0])
    # G3: one emitter and one detector at each edge centre, side by side (Fig. 10).
    edge = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]]) * G3_PAIR_RADIUS   # (y, z)
    mid = (g3.emitter_positions[:, 1:] + g3.detector_positions[:, 1:]) / 2
    assert np.allclose(mid, edge)
    assert g3.n_emitters == g3.n_detectors == 4 and g2.n_emitters == 4 and g2.n_detectors == 2


def test_offset_transform_aligned_facing_and_batching() -> None:
    T = offset_transform(aligned_offset(0.03))
    assert np.allclose(T[:3, 0], [-1, 0, 0])          # plate 2's normal faces plate 1
    assert np.allclose(T[:3, 3], [0.03, 0, 0])
    offs = np.random.default_rng(1).normal(size=(5, 6))
    batch = offset_transform(offs)
    assert batch.shape == (5, 4, 4)
    for p, t in zip(offs, batch):
        assert np.allclose(offset_transform(p), t)
        assert np.allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3))


def test_batched_and_single_readings_agree() -> None:
    offs = aligned(np.array([25, 35, 50]) * MM)
    offs[:, 1:3] = [[0.002, -0.001], [-0.003, 0.002], [0.0, 0.004]]
    offs[:, 3:] += [[0.1, -0.05, 0.2], [0.0, 0.1, -0.1], [-0.2, 0.0, 0.05]]
    for gen in tuple(DATASHEETS):
        batch = facing_readings(gen, offs)
        assert batch.shape == (3, 16)
        for p, row in zip(offs, batch):
            assert np.allclose(facing_readings(gen, p), row)


# --------------------------------------------------------------------------- symmetry

def test_g2_mirror_in_y_swaps_left_and_right_emitters() -> None:
    """Mirroring the scene in y maps <x,y,z,a,b,g> to <x,-y,z,a,-b,-g> and A<->B, C<->D."""
    off = np.array([0.034, 0.004, -0.003, math.pi + 0.05, 0.08, -0.06])
    mirrored = off * [1, -1, 1, 1, -1, -1]
    r, rm = facing_readings("G2", off), facing_readings("G2", mirrored)
    idx = index_of("G2")
    swap = {"A": "B", "B": "A", "C": "D", "D": "C"}
    perm = [idx[swap[lab[0]] + lab[1:]] for lab in reading_labels("G2")]
    assert r.max() > 50                                   # a real, lit configuration
    assert not np.allclose(r, r[perm])                    # not trivially symmetric
    assert np.allclose(rm, r[perm], rtol=1e-9, atol=1e-9)


def test_g3_four_mating_orientations_permute_the_detectors() -> None:
    """Rolling plate 2 by 90 deg about its normal moves its detectors round by one edge."""
    base = facing_readings("G3", aligned_offset(0.025)).reshape(4, 4)
    for k in range(1, 4):
        off = aligned_offset(0.025)
        off[4] = k * math.pi / 2
        rolled = facing_readings("G3", off).reshape(4, 4)
        assert np.allclose(rolled, np.roll(base, -k, axis=1), rtol=1e-9)
    # Each emitter's brightest reading is the detector straight across.
    assert np.all(base.argmax(axis=1) == [0, 3, 2, 1])


CENTERING_SETS = {   # paper III-B: each pair holds as its own dimension changes
    1: ["B12+D22+B11+D21=A12+C22+A11+C21", "B22+D12+B21+D11=A22+C12+A21+C11"],   # y
    2: ["A12+B12+D21+C21=C22+D22+B11+A11", "A22+B22+D11+C11=C12+D12+B21+A21"],   # z
    3: ["B12+A11+D22+C21=A12+B11+C22+D21", "D12+C11+B22+A21=C12+D11+A22+B21"],   # alpha
    4: ["A12+B11+B12+A11=C22+D21+D22+C21", "A22+B21+B22+A21=C12+D11+D12+C11"],   # beta
    5: ["B12+C22+B11+C21=A12+D22+A11+D21", "A22+D12+A21+D11=B22+C12+B21+C11"],   # gamma
}


def _residual(readings: np.ndarray, equation: str) -> float:
    idx = index_of("G2")
    left, right = equation.split("=")
    return (sum(readings[idx[t]] for t in left.split("+"))
            - sum(readings[idx[t]] for t in right.split("+")))


def test_g2_centering_equations_invariant_in_their_dimension() -> None:
    """The angle convention and the X_ij ordering reproduce the paper's five invariances."""
    for dim, equations in CENTERING_SETS.items():
        step = 0.004 if dim < 3 else 0.15
        for k in (-1, 1, 2):
            off = aligned_offset(0.036)
            off[dim] += k * step
            r = facing_readings("G2", off)
            assert r.sum() > 100
            for eq in equations:
                assert abs(_residual(r, eq)) < 1e-9 * r.sum(), (dim, k, eq)
    # ... and each set is informative: some other dimension unbalances it.
    for dim, equations in CENTERING_SETS.items():
        worst = 0.0
        for other in set(range(1, 6)) - {dim}:
            off = aligned_offset(0.036)
            off[other] += 0.004 if other < 3 else 0.15
            r = facing_readings("G2", off)
            worst = max(worst, max(abs(_residual(r, eq)) for eq in equations) / r.sum())
        assert worst > 0.01, dim


# --------------------------------------------------------------------------- distance behaviour

def test_falloff_is_monotone_beyond_the_peak() -> None:
    gaps = np.arange(10, 80.5, 0.5) * MM
    for gen, (lo, hi) in (("G2", (25 * MM, 40 * MM)), ("G3", (10 * MM, 10 * MM))):
        r = facing_readings(gen, aligned(gaps))
        strongest = r.max(axis=1)
        peak = int(strongest.argmax())
        assert lo - 1e-9 <= gaps[peak] <= hi + 1e-9, (gen, gaps[peak])
        assert np.all(np.diff(strongest[peak:]) < 0), gen
        for j in range(16):                       # every reading beyond its own peak
            col = r[:, j]
            if col.max() > 0:
                assert np.all(np.diff(col[int(col.argmax()):]) < 0), (gen, j)
        # far field: inverse-square-ish
        far = strongest[gaps >= 70 * MM]
        ratio = far[0] / far[-1]
        expect = (80 / 70) ** 2
        assert 0.8 * expect < ratio < 1.5 * expect, (gen, ratio)


def test_g2_recess_blinds_the_plates_below_20mm() -> None:
    near = facing_readings("G2", aligned(np.arange(0.5, 19.6, 0.5) * MM))
    assert np.all(near == 0.0)
    far = adc(facing_readings("G2", aligned(np.arange(25, 80.5, 1.0) * MM)))
    assert np.all(far.max(axis=1) > 0)
    assert far[0].max() > 50                         # clearly measurable at 25 mm
    # With part variation the cut-off stays (the bore is in the frame).
    rng = np.random.default_rng(7)
    p1, p2 = sample_plate("G2", rng), sample_plate("G2", rng)
    assert np.all(facing_readings("G2", aligned(np.array([10, 17]) * MM), p1, p2) == 0.0)


def test_g3_saturates_near_10mm_and_is_conditioned_to_50mm() -> None:
    counts = adc(facing_readings("G3", aligned(np.array([0, 5, 8, 10, 15, 30, 50]) * MM)))
    strongest = counts.max(axis=1)
    assert np.all(strongest[:4] == ADC_MAX)         # <= 10 mm: saturated
    assert strongest[4] < ADC_MAX and strongest[4] > 300
    assert strongest[6] > 30                          # still well above noise at 50 mm
    # after docking the plates still see each other (paper IV)
    assert counts[0].min() >= 0 and counts[0].max() == ADC_MAX


def test_g2_is_far_more_angle_sensitive_than_g3() -> None:
    """Relative drop for a 15 deg tilt at 30 mm: one part and whole plates."""
    drops = {}
    c15 = np.array(math.cos(math.radians(15)))
    one = np.array(1.0)
    for gen in tuple(DATASHEETS):
        m = datasheet(gen).ir.optics.model
        part = 1 - m.emitter_response(c15, one) / m.emitter_response(one, one)
        base = facing_readings(gen, aligned_offset(0.030))
        lit = base > 1.0
        plate = []
        for dim in (3, 5):                            # tilt plate 2 about y, then about z
            off = aligned_offset(0.030)
            off[dim] += math.radians(15)
            r = facing_readings(gen, off)
            plate.append(np.mean(np.abs(r[lit] / base[lit] - 1)))
        drops[gen] = (float(part), float(np.mean(plate)))
    assert drops["G2"][0] >= 3 * drops["G3"][0], drops
    assert drops["G2"][1] >= 3 * drops["G3"][1], drops
    assert 0.02 < drops["G3"][0] < 0.05               # Lambertian: 1 - cos 15 deg


# --------------------------------------------------------------------------- ADC, noise, ambient

def test_adc_quantises_and_saturates() -> None:
    x = np.array([-50.0, -0.4, 0.0, 0.49, 0.51, 511.5001, 1022.6, 1023.0, 1e6, 3.7])
    q = adc(x)
    assert q.dtype.kind == "i"
    assert q.tolist() == [0, 0, 0, 0, 1, 512, 1023, 1023, 1023, 4]
    rnd = adc(np.random.default_rng(0).uniform(-200, 1500, 1000))
    assert rnd.min() == 0 and rnd.max() == ADC_MAX
    assert np.all((rnd >= 0) & (rnd <= ADC_MAX))


def test_ambient_subtraction_noise_and_saturation() -> None:
    rng = np.random.default_rng(3)
    signal = np.full(4000, 200.0)
    r = ambient_subtracted(signal, 80.0, 80.0, rng)
    assert r.dtype.kind == "i"
    assert abs(r.mean() - 200) < 0.5 and 1.5 < r.std() < 5   # unbiased, noisy
    stepped = ambient_subtracted(signal, 140.0, 80.0, rng)  # ambient rose after the dark sample
    assert abs(stepped.mean() - 260) < 1
    sat = ambient_subtracted(np.full(100, 5000.0), 80.0, 80.0, rng)
    assert np.all(sat <= ADC_MAX - 70) and np.all(sat >= ADC_MAX - 90)


def test_ambient_has_drift_and_steps_and_is_seeded() -> None:
    amb = AmbientLight(seed=4)
    steps = amb.step_times(600.0)
    assert len(steps) >= 5                                   # ~15 expected in 600 s
    jumps = [amb.level(t + 1e-6) - amb.level(t - 1e-6) for t in steps]
    assert max(abs(j) for j in jumps) > 30                   # sudden steps
    # between steps the level moves smoothly but does move (drift)
    t = np.linspace(0.0, 600.0, 60001)
    lv = amb.level(t)
    d = np.abs(np.diff(lv))
    step_at = np.searchsorted(t, steps)
    smooth = np.delete(d, np.clip(step_at - 1, 0, len(d) - 1))
    assert smooth.max() < 0.1                                # < 10 counts/s
    drift = amb.drift(t)
    assert drift.max() - drift.min() > 10
    assert np.all(lv >= 0)
    # reproducible, query-order independent, seed dependent
    a1, a2 = AmbientLight(seed=9), AmbientLight(seed=9)
    late_first = a1.level(500.0), a1.level(10.0)
    early_first = a2.level(10.0), a2.level(500.0)
    assert late_first == early_first[::-1]
    assert not np.allclose(AmbientLight(seed=10).level(t[::1000]), a1.level(t[::1000]))


# --------------------------------------------------------------------------- variation

def test_variation_is_reproducible_and_seed_dependent() -> None:
    def draw(seed: int) -> PlateOptics:
        return sample_plate("G2", np.random.default_rng(seed))

    a, b, c = draw(5), draw(5), draw(6)
    fields = ("emitter_positions", "emitter_directions", "emitter_gains",
              "detector_positions", "detector_directions", "detector_gains")
    for f in fields:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
        assert not np.allclose(getattr(a, f), getattr(c, f)), f
    # magnitudes as specified
    spec = VariationSpec()
    rng = np.random.default_rng(0)
    plates = [sample_plate("G3", rng) for _ in range(200)]
    tilts = np.degrees(np.arccos(np.clip(np.concatenate(
        [p.emitter_directions[:, 0] for p in plates]), -1, 1)))
    rms = math.degrees(spec.tilt_sigma) * math.sqrt(2)
    assert 0.8 * rms < np.sqrt(np.mean(tilts ** 2)) < 1.2 * rms
    offs = np.concatenate([p.detector_positions - p.layout.detector_positions for p in plates])
    assert 0.8 < offs.std() / spec.position_sigma < 1.2
    gains = np.log(np.concatenate([p.emitter_gains for p in plates]))
    assert 0.8 < gains.std() / spec.gain_sigma < 1.2
    # the variation reaches the readings
    r_nom = facing_readings("G2", aligned_offset(0.035))
    r_var = facing_readings("G2", aligned_offset(0.035), a, c)
    assert np.mean(np.abs(r_var - r_nom)) > 10


def test_a_part_seated_below_the_surface_never_stands_proud_of_its_plate() -> None:
    """G3's parts sit in bores 0.5 mm deep: a large axial draw leaves them flush at most,
    while G2's parts, on the surface's datum, keep their draws either side."""
    wide = VariationSpec(position_sigma=0.001)   # 2 sigma is the G3 depth: many would stand proud
    rng = np.random.default_rng(3)
    g3 = [sample_plate("G3", rng, wide) for _ in range(20)]
    xs = np.concatenate([np.r_[p.emitter_positions[:, 0], p.detector_positions[:, 0]] for p in g3])
    assert (xs <= 0.0).all()
    assert (xs < -1e-3).any(), "deeper draws stand"
    g2 = [sample_plate("G2", rng, wide) for _ in range(20)]
    assert any((p.emitter_positions[:, 0] > 0).any() for p in g2)


def _fit_gap(generation: str, readings: np.ndarray, grid: np.ndarray, table: np.ndarray) -> float:
    return float(grid[np.argmin(((table - readings) ** 2).sum(axis=1))])


def test_model_based_distance_estimate_fails_on_g2_works_on_g3() -> None:
    """Paper III-D / IV-B: fit the nominal model's gap to one aligned reading set by a 1-D
    search; over 30 seeds with default variation, noise and ADC, G3 is within a few mm,
    G2 is much worse."""
    grid = np.arange(5.0, 90.0, 0.25) * MM
    errors: dict[str, list[float]] = {}
    for gen in tuple(DATASHEETS):
        table = facing_readings(gen, aligned(grid))
        errs = []
        for seed in range(30):
            rng = np.random.default_rng(seed)
            p1, p2 = sample_plate(gen, rng), sample_plate(gen, rng)
            for gap in (30 * MM, 40 * MM):
                clean = facing_readings(gen, aligned_offset(gap), p1, p2)
                measured = ambient_subtracted(clean, 60.0, 60.0, rng)
                errs.append(abs(_fit_gap(gen, measured, grid, table) - gap))
        errors[gen] = errs
    g2, g3 = np.median(errors["G2"]) / MM, np.median(errors["G3"]) / MM
    assert g3 < 2.5, g3
    assert np.percentile(errors["G3"], 90) / MM < 5.0
    assert g2 > 3 * g3 and g2 > 4.0, (g2, g3)
    assert np.percentile(errors["G2"], 90) / MM > 10.0


# --------------------------------------------------------------------------- intensity_matrix

def test_intensity_matrix_occlusion_and_facing() -> None:
    p1, p2 = nominal_plate("G3"), nominal_plate("G3")
    pose1 = np.eye(4)
    pose2 = offset_transform(aligned_offset(0.03))
    pose2_tuple = (pose2[:3, 3], pose2[:3, :3])
    m = intensity_matrix(p1, pose1, p2, pose2_tuple)
    assert m.shape == (4, 4) and np.all(m > 0)
    calls: list[tuple[np.ndarray, np.ndarray]] = []

    def block_upper(p_from: np.ndarray, p_to: np.ndarray) -> bool:
        calls.append((p_from, p_to))
        return bool(p_from[2] > 0.01)                  # a wall in front of the +z edge

    blocked = intensity_matrix(p1, pose1, p2, pose2, occluded=block_upper)
    assert len(calls) == 16
    assert np.allclose(calls[0][0][1:], p1.emitter_positions[0, 1:])   # world points
    assert np.all(blocked[1] == 0) and np.allclose(np.delete(blocked, 1, 0), np.delete(m, 1, 0))
    # plate 2 turned away (normals parallel) or behind plate 1: no light
    away = offset_transform([0.03, 0, 0, 0, 0, 0])
    assert np.all(intensity_matrix(p1, pose1, p2, away) == 0)
    behind = offset_transform([-0.03, 0, 0, math.pi, 0, 0])
    assert np.all(intensity_matrix(p1, pose1, p2, behind) == 0)
    # anywhere in the world: a common rigid motion changes nothing
    W = offset_transform([0.3, -0.2, 0.5, 0.4, -1.1, 2.0])
    assert np.allclose(intensity_matrix(p1, W, p2, W @ pose2), m)
    with pytest.raises(ValueError):
        intensity_matrix(nominal_plate("G2"), pose1, p2, pose2)


# --------------------------------------------------------------------------- ir curves

def test_write_ir_curves_writes_png_and_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                           ) -> None:
    for gen in tuple(DATASHEETS):
        paths = write_ir_curves(gen, tmp_path / gen, samples=6, seed=1)
        assert sorted(p.suffix for p in paths) == [".csv", ".csv", ".png", ".png"]
        for p in paths:
            assert p.is_file() and p.stat().st_size > 500
            if p.suffix == ".png":
                assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        dist = np.genfromtxt(tmp_path / gen / f"ir_{gen.lower()}_distance.csv", delimiter=",",
                             names=True)
        assert dist["distance_mm"][0] == 0 and dist["distance_mm"][-1] == 80
        assert np.all(dist["p05_strongest"] <= dist["p95_strongest"])
        if gen == "G2":
            assert np.all(dist["nominal_strongest"][dist["distance_mm"] < 19.5] == 0)
        else:
            assert dist["nominal_strongest"][dist["distance_mm"] == 10][0] == ADC_MAX
        ang = np.genfromtxt(tmp_path / gen / f"ir_{gen.lower()}_angle.csv", delimiter=",",
                            names=True)
        assert ang["tilt_deg"][0] == -60 and ang["tilt_deg"][-1] == 60
    assert ir_curve_main(["--generation", "G3", "--out", str(tmp_path / "cli"),
                          "--samples", "3"]) == 0
    printed = capsys.readouterr().out.split()
    assert len(printed) == 4 and all(Path(p).is_file() for p in printed)
