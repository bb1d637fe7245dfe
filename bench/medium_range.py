"""The medium-range methods on sampled physical plates, against the paper (prints JSON).

    python bench/medium_range.py [--seeds 20]

Computed offset: one set of readings from a random offset in each
generation's working range (G2 28-40 mm, G3 15-35 mm; up to 4 mm lateral and
5 degrees), with each seed's own sampled plates, noise and the A/D; usable
means converged within 5 mm and 15 degrees. Centering: repeated steps from a
random start, the plates moved kinematically (no dynamics); within tolerance
means the paper's short-range bounds, 3 mm lateral and 8 degrees.
The paper: computed offset failed on G2 and worked on G3; centering was the
more robust method on G2 and brought G3 to about 1 mm.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coordinator import medium_range as mr  # noqa: E402
from physics import optics as o  # noqa: E402

MM, DEG = 1e-3, math.pi / 180
AMBIENT = 60.0


def random_offset(rng: np.random.Generator, gap_m: float) -> np.ndarray:
    p = o.aligned_offset(gap_m)
    p[1:3] = rng.uniform(-0.004, 0.004, 2)
    p[3:] += np.radians(rng.uniform(-5, 5, 3))
    return p


def readings(gen: str, p: np.ndarray, plates, rng: np.random.Generator, both: bool) -> np.ndarray:
    if gen == "G3" and both:   # centering on G3 uses both plates' slots
        clean = np.concatenate([o.facing_readings("G3", p, *plates, emitting_plate=k)
                                for k in (1, 2)])
    else:
        clean = o.facing_readings(gen, p, *plates)
    return o.ambient_subtracted(clean, AMBIENT, AMBIENT, rng).astype(float)


def clear_of_contact(p: np.ndarray) -> np.ndarray:
    """Plate 2 cannot pass through plate 1: push it back until its rim is clear."""
    rim = np.array([[0.0, sy * 0.0225, sz * 0.0225, 1.0] for sy in (-1, 0, 1)
                    for sz in (-1, 0, 1) if (sy, sz) != (0, 0)])
    lowest = (o.offset_transform(p) @ rim.T)[0].min()
    if lowest < 0:
        p = p.copy()
        p[0] -= lowest
    return p


def errors(p: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    e = p - truth
    return float(np.linalg.norm(e[:3]) / MM), float(math.hypot(e[1], e[2]) / MM), \
        float(np.max(np.abs(e[3:])) / DEG)


def computed_offset(gen: str, seeds: range) -> dict:
    gaps = (28.0, 34.0, 40.0) if gen == "G2" else (15.0, 25.0, 35.0)
    rows = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        plates = o.PlateOptics.sample(gen, rng), o.PlateOptics.sample(gen, rng)
        for gap in gaps:
            truth = random_offset(rng, gap * MM)
            est = mr.estimate_offset(gen, readings(gen, truth, plates, rng, both=False),
                                     ambient=AMBIENT)
            full, _, angle = errors(est.offset, truth)
            rows.append((est.converged, full, angle))
    r = np.array(rows)
    usable = (r[:, 0] == 1) & (r[:, 1] < 5.0) & (r[:, 2] < 15.0)
    return {"trials": len(r), "usable": round(float(usable.mean()), 3),
            "converged": round(float(r[:, 0].mean()), 3),
            "median_translation_mm": round(float(np.median(r[:, 1])), 2),
            "median_angle_deg": round(float(np.median(r[:, 2])), 2)}


def centering(gen: str, seeds: range, start_gap_m: float, steps: int = 60) -> dict:
    docked = o.aligned_offset(0.0)
    rows = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        plates = o.PlateOptics.sample(gen, rng), o.PlateOptics.sample(gen, rng)
        p = clear_of_contact(random_offset(rng, start_gap_m))
        gap_estimate = start_gap_m if gen == "G2" else None   # G2 readings cannot tell the gap
        for _ in range(steps):
            st = mr.centering_step(gen, readings(gen, p, plates, rng, both=True),
                                   gap=gap_estimate, ambient=AMBIENT)
            move = st.step_scale * st.delta
            p = clear_of_contact(p + move)
            if gap_estimate is not None:
                gap_estimate += move[0]
        full, lateral, angle = errors(p, docked)
        rows.append((p[0] / MM, full, lateral, angle))
    r = np.array(rows)
    within = (r[:, 2] < 3.0) & (r[:, 3] < 8.0)
    return {"trials": len(r), "start_gap_mm": start_gap_m / MM,
            "within_3mm_8deg": round(float(within.mean()), 3),
            "median_end_gap_mm": round(float(np.median(r[:, 0])), 2),
            "median_from_docked_mm": round(float(np.median(r[:, 1])), 2),
            "median_lateral_mm": round(float(np.median(r[:, 2])), 2),
            "median_angle_deg": round(float(np.median(r[:, 3])), 2)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=20)
    args = p.parse_args()
    seeds = range(args.seeds)
    print(json.dumps({
        "benchmark": "medium_range",
        "computed_offset": {"G2": computed_offset("G2", seeds),
                            "G3": computed_offset("G3", seeds)},
        "centering": {"G2": centering("G2", seeds, 0.032), "G3": centering("G3", seeds, 0.025)},
    }, indent=2))


if __name__ == "__main__":
    main()
