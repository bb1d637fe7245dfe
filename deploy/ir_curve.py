"""IR intensity curves of one generation, the analogue of the paper's Fig. 11.

Two sweeps of two facing plates, computed with :mod:`physics.optics` (the
same code the physics server and the coordinator use):

* distance: aligned plates (offset ``<x, 0, 0, pi, 0, 0>``), gap 0-80 mm;
* angle: gap 30 mm, plate 2 tilted by alpha (about the shared y axis,
  offset ``<30 mm, 0, 0, pi + t, 0, 0>``), t from -60 to 60 degrees.

Each sweep plots the strongest of the 16 readings and their mean, in ADC
counts (noise-free, ambient subtracted, quantised and saturating like the
real A/D), for the nominal plates and as a 5-95 % band over ``samples`` drawn
pairs of physical plates (part-to-part and mounting variation). Written as
``ir_<gen>_distance.{csv,png}`` and ``ir_<gen>_angle.{csv,png}``.

Run: ``python -m deploy.ir_curve --generation G3 --out DIR``.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from physics.optics import sample_plate
from physics.parts.datasheet import datasheet, DATASHEETS
from physics.parts.ir_model import facing_readings, PlateOptics
from physics.parts.ir_parts import adc, ADC_MAX
from physics.parts.mating import aligned_offset

DISTANCE_RANGE_MM = (0.0, 80.0)
ANGLE_RANGE_DEG = (-60.0, 60.0)
ANGLE_SWEEP_GAP = 0.030   # m: where the paper's G3 long range ends (IV-D)
BAND = (5.0, 95.0)        # percentiles of the spread over sampled plates


def _summaries(generation: str, offsets: np.ndarray,
               pairs: list[tuple[PlateOptics, PlateOptics]]) -> dict[str, np.ndarray]:
    """Nominal and percentile curves of the strongest and the mean reading."""
    nominal = adc(facing_readings(generation, offsets))
    drawn = np.stack([adc(facing_readings(generation, offsets, p1, p2))
                      for p1, p2 in pairs])                     # (samples, n, 16)
    out: dict[str, np.ndarray] = {}
    for name, reduce in (("strongest", lambda a: a.max(axis=-1)),
                         ("mean", lambda a: a.mean(axis=-1))):
        out[f"nominal_{name}"] = reduce(nominal).astype(float)
        spread = reduce(drawn)
        out[f"p{BAND[0]:02.0f}_{name}"] = np.percentile(spread, BAND[0], axis=0)
        out[f"p50_{name}"] = np.percentile(spread, 50.0, axis=0)
        out[f"p{BAND[1]:02.0f}_{name}"] = np.percentile(spread, BAND[1], axis=0)
    return out


def _write_csv(path: Path, x_name: str, x: np.ndarray, cols: dict[str, np.ndarray]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([x_name, *cols])
        for i, xv in enumerate(x):
            w.writerow([f"{xv:.3f}", *(f"{c[i]:.2f}" for c in cols.values())])


def _plot(path: Path, generation: str, x: np.ndarray, x_label: str, title: str,
          cols: dict[str, np.ndarray], samples: int, marks: list[tuple[str, float, float]]) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    # A bare Figure on the Agg canvas: no pyplot state, nothing left open.
    fig = Figure(figsize=(7.0, 4.5), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    lo, hi = f"p{BAND[0]:02.0f}", f"p{BAND[1]:02.0f}"
    for name, colour in (("strongest", "tab:red"), ("mean", "tab:blue")):
        ax.fill_between(x, cols[f"{lo}_{name}"], cols[f"{hi}_{name}"], color=colour, alpha=0.2,
                        linewidth=0,
                        label=f"{name} reading, {BAND[0]:.0f}-{BAND[1]:.0f} % of {samples} plates")
        ax.plot(x, cols[f"nominal_{name}"], color=colour, linewidth=1.8,
                label=f"{name} reading, nominal model")
    ax.axhline(ADC_MAX, color="grey", linestyle="--", linewidth=1, label="ADC full scale")
    for label, a, b in marks:
        if a == b:
            ax.axvline(a, color="black", linestyle=":", linewidth=1, label=label)
        else:
            ax.axvspan(a, b, color="green", alpha=0.08, label=label)
    ax.set_xlabel(x_label)
    ax.set_ylabel("reading (ADC counts, ambient subtracted)")
    ax.set_ylim(0, ADC_MAX * 1.08)
    ax.set_title(f"PolyBot {generation} IR: {title}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path)


def write_ir_curves(generation: str, out_dir: Path, samples: int = 50, seed: int = 0) -> list[Path]:
    """Write the distance and angle curves of ``generation`` ("G2" or "G3") into ``out_dir``.

    ``samples`` pairs of physical plates are drawn from ``numpy.random.default_rng(seed)``.
    Returns the files written: distance CSV and PNG, then angle CSV and PNG.
    """
    datasheet(generation)  # ValueError naming the choices
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    pairs = [(sample_plate(generation, rng), sample_plate(generation, rng))
             for _ in range(samples)]

    dist_mm = np.linspace(*DISTANCE_RANGE_MM, 161)
    dist_off = np.stack([aligned_offset(d / 1000.0) for d in dist_mm])
    angle_deg = np.linspace(*ANGLE_RANGE_DEG, 121)
    angle_off = np.stack([aligned_offset(ANGLE_SWEEP_GAP)] * len(angle_deg))
    angle_off[:, 3] += np.radians(angle_deg)

    ir = datasheet(generation).ir
    if ir.blind_gap_m is not None:
        blind = ir.blind_gap_m * 1e3
        dist_marks = [(f"signal gone below ~{blind:g} mm (paper III-D)", blind, blind)]
    else:
        dist_marks = [(f"well conditioned {ir.band_mm[0]:g}-{ir.band_mm[1]:g} mm (paper IV-B)",
                       *ir.band_mm)]
    tag = generation.lower()
    written: list[Path] = []
    for stem, x, x_name, x_label, offs, title, marks in (
        ("distance", dist_mm, "distance_mm", "gap between aligned plates (mm)", dist_off,
         "intensity against distance (aligned plates)", dist_marks),
        ("angle", angle_deg, "tilt_deg", f"tilt of plate 2 about y (deg), gap "
         f"{ANGLE_SWEEP_GAP * 1000:.0f} mm", angle_off,
         f"intensity against tilt at {ANGLE_SWEEP_GAP * 1000:.0f} mm", []),
    ):
        cols = _summaries(generation, offs, pairs)
        csv_path = out_dir / f"ir_{tag}_{stem}.csv"
        png_path = out_dir / f"ir_{tag}_{stem}.png"
        _write_csv(csv_path, x_name, x, cols)
        _plot(png_path, generation, x, x_label, title, cols, samples, marks)
        written += [csv_path, png_path]
    return written


def main(argv: list[str] | None = None) -> int:
    """``--generation G2|G3 --out DIR [--samples N] [--seed S]``: write the curves, print paths."""
    p = argparse.ArgumentParser(prog="ir-curve", description="Write IR intensity curves "
                                "(distance and angle sweeps, nominal and sampled plates).")
    p.add_argument("--generation", choices=tuple(DATASHEETS), required=True)
    p.add_argument("--out", type=Path, default=Path("ir-curves"), help="output folder")
    p.add_argument("--samples", type=int, default=50,
                   help="physical plate pairs drawn for the spread band (default 50)")
    p.add_argument("--seed", type=int, default=0, help="seed of the plate draws (default 0)")
    args = p.parse_args(argv)
    if args.samples < 1:
        p.error("--samples must be at least 1")
    for path in write_ir_curves(args.generation, args.out, args.samples, args.seed):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
