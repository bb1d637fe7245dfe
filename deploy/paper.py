"""The paper's results, reproduced (``polybot paper``, ``make paper``).

One function a row; each returns what the paper says, what we measured and
the command that makes it, and :func:`write_table` puts the rows into
``paper.md`` (and, asked, between the README's ``paper`` markers):

* end-point error after long range against the number of modules, planar
  (G2) and 3-D (G3, twisted), with a fitted power law: IK on the nominal
  model from the sensed angles, then the truth of the MuJoCo model with the
  trial's encoder bias, backlash and slop (``physics/variation.py``);
* G2 medium range with default part variation: computed offset against
  centering (sampled plates, noise, the A/D);
* G3: computed offset's error against the gap (usable band), centering's
  end distance (from the G3 scenario's trials);
* pins pressed near the tolerance edge: one press, wiggling while pressing,
  and the paper's order (wiggling after the latches are allowed to close),
  all from the connector model's own jam assumption;
* full-task success of every shipped scenario (``polybot eval``, on the
  held-out ``evaluation`` seed stream, judged by ``deploy/judge.py``).

Every "the paper" cell is a verbatim quote from ``deploy/paper_quotes.py``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from coordinator import medium_range as mr
from deploy.paper_quotes import BEYOND, QUOTES
from physics.optics import ambient_subtracted, sample_plate
from physics.parts.datasheet import datasheet
from physics.parts.ir_model import facing_readings
from physics.parts.mating import aligned_offset, offset_transform

MM, DEG = 1e-3, math.pi / 180
AMBIENT = 60.0


def random_offset(rng: np.random.Generator, gap_m: float) -> np.ndarray:
    p = aligned_offset(gap_m)
    p[1:3] = rng.uniform(-0.004, 0.004, 2)
    p[3:] += np.radians(rng.uniform(-5, 5, 3))
    return p


def readings(gen: str, p: np.ndarray, plates, rng: np.random.Generator, both: bool) -> np.ndarray:
    if both and not datasheet(gen).ir.paired_slots:   # centering then uses both plates' slots
        clean = np.concatenate([facing_readings(gen, p, *plates, emitting_plate=k)
                                for k in (1, 2)])
    else:
        clean = facing_readings(gen, p, *plates)
    return ambient_subtracted(clean, AMBIENT, AMBIENT, rng).astype(float)


def clear_of_contact(p: np.ndarray) -> np.ndarray:
    """Plate 2 cannot pass through plate 1: push it back until its rim is clear."""
    rim = np.array([[0.0, sy * 0.0225, sz * 0.0225, 1.0] for sy in (-1, 0, 1)
                    for sz in (-1, 0, 1) if (sy, sz) != (0, 0)])
    lowest = (offset_transform(p) @ rim.T)[0].min()
    if lowest < 0:
        p = p.copy()
        p[0] -= lowest
    return p


def errors(p: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    e = p - truth
    return float(np.linalg.norm(e[:3]) / MM), float(math.hypot(e[1], e[2]) / MM), \
        float(np.max(np.abs(e[3:])) / DEG)


def offset_trials(gen: str, gaps_mm: Iterable[float], seeds: Iterable[int],
                  plates_per_gap: bool = False) -> np.ndarray:
    """Computed offset from one reading set per seed and gap: rows of (converged,
    translation error mm, largest angle error deg). Each seed samples its own plates
    (``plates_per_gap``: each seed and gap, from the stream ``[seed, gap * 10]``)."""
    rows = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        plates = sample_plate(gen, rng), sample_plate(gen, rng)
        for gap in gaps_mm:
            if plates_per_gap:
                rng = np.random.default_rng([seed, int(gap * 10)])
                plates = sample_plate(gen, rng), sample_plate(gen, rng)
            truth = random_offset(rng, gap * MM)
            est = mr.estimate_offset(gen, readings(gen, truth, plates, rng, both=False),
                                     ambient=AMBIENT)
            full, _, angle = errors(est.offset, truth)
            rows.append((est.converged, full, angle))
    return np.array(rows)


def usable(rows: np.ndarray) -> np.ndarray:
    """Converged within 5 mm and 15 degrees."""
    return (rows[:, 0] == 1) & (rows[:, 1] < 5.0) & (rows[:, 2] < 15.0)


def computed_offset(gen: str, seeds: range) -> dict:
    # Where long range leaves the plates, in the band the IR sees (G2 blind below 20 mm).
    gaps = (28.0, 34.0, 40.0) if datasheet(gen).ir.blind_gap_m else (15.0, 25.0, 35.0)
    r = offset_trials(gen, gaps, seeds)
    return {"trials": len(r), "usable": round(float(usable(r).mean()), 3),
            "converged": round(float(r[:, 0].mean()), 3),
            "median_translation_mm": round(float(np.median(r[:, 1])), 2),
            "median_angle_deg": round(float(np.median(r[:, 2])), 2)}


def centering(gen: str, seeds: range, start_gap_m: float, steps: int = 60) -> dict:
    docked = aligned_offset(0.0)
    rows = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        plates = sample_plate(gen, rng), sample_plate(gen, rng)
        p = clear_of_contact(random_offset(rng, start_gap_m))
        # Where the readings cannot tell the gap (G2), the moves track it from the start.
        gap_estimate = None if datasheet(gen).ir.gap_from_readings else start_gap_m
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


# --------------------------------------------------------- long-range growth
def _chain_raw(n: int, planar: bool, seed: int) -> dict[str, Any]:
    return {"robot": "paper", "generation": "G2" if planar else "G3", "planar": planar,
            "seed": seed, "chain": [{"name": "arm", "links": ["segment"] * n,
                                     "alpha_deg": [0 if planar or i % 2 else 90
                                                   for i in range(n - 1)]}],
            "task": {"kind": "scripted_motion"}}


def long_range_error(n: int, planar: bool, trials: int, seed: int = 0) -> dict[str, Any]:
    """End-point error (mm) of the long-range step for an ``n``-segment chain.

    Per trial: the chain's own hardware (seeded), a random reachable goal
    for the tip face (the nominal FK of angles within +-60 degrees), IK on
    the nominal model (what the coordinator knows), the joints driven to it
    as the firmware would (its encoders read true + bias; the gearbox play
    leaves a random part of the backlash), and the tip measured on the
    MuJoCo model with the connections' slop.
    """
    import mujoco

    from coordinator.kinematics import DHChain, solve_ik
    from physics.model import build_model
    from physics.scenario import parse_scenario
    from physics.variation import module_hardware

    ends, reached, converged = [], [], 0
    for t in range(trials):
        scenario = parse_scenario(_chain_raw(n, planar, seed * 1000 + t))
        topo = [("segment", link.module_id, link.alpha_deg) for link in scenario.chains[0].links]
        chain = DHChain.from_topology(topo, scenario.generation.length)
        rng = np.random.default_rng([seed, n, t, 0x9A9E])
        goal = chain.fk(rng.uniform(-1, 1, n) * math.radians(60))
        result = solve_ik(chain, goal, np.zeros(n), mode="planar" if planar else "pose")
        converged += bool(result.converged)
        reached.append(bool(result.converged))
        hw = module_hardware(scenario)
        built = build_model(scenario)
        data = mujoco.MjData(built.model)
        for m, theta in zip(chain.module_ids, result.theta):
            play = rng.uniform(-0.5, 0.5) * hw[m].backlash_rad
            data.qpos[built.index.joint_qpos[m]] = theta - hw[m].encoder_bias_rad + play
        mujoco.mj_kinematics(built.model, data)
        tip = data.site_xpos[built.index.plate_sites[(chain.module_ids[-1], 1)]]
        ends.append(float(np.linalg.norm(tip - goal[:3, 3])) * 1000.0)
    # A goal IK did not reach says nothing of the hardware's errors: left out.
    e = np.array([x for x, ok in zip(ends, reached) if ok] or ends)
    return {"modules": n, "trials": trials, "ik_converged": converged,
            "median_mm": round(float(np.median(e)), 2), "p90_mm": round(float(np.percentile(e, 90)), 2),
            "mean_mm": round(float(e.mean()), 2)}


def growth_law(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Fit median error = a * n^b by least squares in log-log."""
    n = np.log([r["modules"] for r in rows])
    e = np.log([max(r["median_mm"], 1e-6) for r in rows])
    b, log_a = np.polyfit(n, e, 1)
    return {"a_mm": round(float(math.exp(log_a)), 3), "exponent": round(float(b), 2)}


# -------------------------------------------------- G3 computed-offset band
def g3_offset_by_gap(gaps_mm: tuple[float, ...], seeds: range) -> list[dict[str, Any]]:
    """Computed offset's error on G3 at each gap (sampled plates, noise, the A/D)."""
    out = []
    for gap in gaps_mm:
        r = offset_trials("G3", (gap,), seeds, plates_per_gap=True)
        out.append({"gap_mm": gap, "usable": round(float(usable(r).mean()), 3),
                    "median_translation_mm": round(float(np.median(r[:, 1])), 2)})
    return out


# --------------------------------------------------------------- the pins
EDGE_LATERAL_MM, EDGE_TILT_DEG = 2.6, 4.0     # near the capture region's 3 mm / 8° edge


def latch_near_edge(presses: int, wiggles: int = 5) -> dict[str, Any]:
    """Latched rate of G2 pins pressed near the capture edge, in three orders.

    Each trial is one :class:`physics.connector.Connector` (pins and both SMA
    latches) pressed at 2.6 mm and 4°: ``single`` presses once with the
    latches open, then lets them close; ``wiggle_pressing`` wiggles while
    pressing, then closes; ``wiggle_after_close`` (the paper's order, III-D)
    presses, lets the latches close, then wiggles. Pins that come free slide
    home to the seated pose (what the bores do in the physics). The figures
    measure the model's own jam assumption (``CaptureParams.jam_prob_edge``:
    a single press at the edge jams with probability 0.7, each wiggle is a new
    chance), not anything the paper measured.
    """
    from physics.connector import Connector
    from physics.pins import CaptureParams, PinState
    from physics.parts.mating import MatingError

    dt = 0.02
    edge = MatingError.ideal(lateral_m=EDGE_LATERAL_MM * MM, tilt_rad=EDGE_TILT_DEG * DEG)
    home = MatingError.ideal()

    def trial(seed: int, order: str) -> bool:
        c = Connector("G2", rng=np.random.default_rng([seed, 0x91E5]))

        def tick(current: float, wiggle: bool = False) -> bool:
            error = home if c.pins.free or c.held else edge
            return c.step(dt, error, 10.0, current_a=current, wiggle=wiggle).held

        for _ in range(int(11 / dt)):             # open both latches (about 10 s), pressing
            tick(0.25)
        if order == "wiggle_pressing":
            for _ in range(wiggles):
                tick(0.25, wiggle=True)
        for _ in range(int(8 / dt)):              # current off: the springs close the legs
            tick(0.0)
        if order == "wiggle_after_close":
            for _ in range(wiggles):
                tick(0.0, wiggle=True)
        return any(tick(0.0) for _ in range(5)) and c.pins.state is PinState.SEATED

    orders = ("single", "wiggle_pressing", "wiggle_after_close")
    rates = {o_: round(sum(trial(s, o_) for s in range(presses)) / presses, 3) for o_ in orders}
    return {"presses": presses, "wiggles": wiggles, "jam_prob_edge": CaptureParams().jam_prob_edge,
            **rates}


# ---------------------------------------------------------------- the table
SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"
SHIPPED = ("g2_grow_arm", "g2_long_range_24", "g3_dock_7_1", "g3_dock_3d", "loop_close",
           "g3_two_nodes_3d")


def reproduce(trials: int, sizes: tuple[int, ...], seeds: int, jobs: int, out_dir: Path,
              stream: str = "evaluation", say: Callable[[str], None] = print) -> dict[str, Any]:
    """Every row (module doc); ``trials`` per shipped scenario of ``stream`` (report from
    the held-out ``evaluation`` stream), ``seeds`` plate samples."""
    from deploy.evaluation import evaluate

    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    result: dict[str, Any] = {"trials_per_scenario": trials, "seeds": seeds, "stream": stream}
    say("long-range end error against the number of modules ...")
    growth = {}
    for planar in (True, False):
        rows = [long_range_error(n, planar, max(3, seeds // 2)) for n in sizes]
        growth["planar" if planar else "3d"] = {"rows": rows, "fit": growth_law(rows)}
    result["long_range_growth"] = growth
    say("medium range on sampled plates ...")
    seed_range = range(seeds)
    result["g2_medium"] = {"computed_offset": computed_offset("G2", seed_range),
                           "centering": centering("G2", seed_range, 0.032)}
    result["g3_offset_by_gap"] = g3_offset_by_gap((50, 40, 30, 20, 15, 10, 7, 5), seed_range)
    result["latch_near_edge"] = latch_near_edge(max(200, seeds * 50))
    scenarios = {}
    for name in SHIPPED:
        say(f"{name}: {trials} trials of the {stream} stream ...")
        ev = evaluate(str(SCENARIO_DIR / f"{name}.toml"), trials, "local", jobs, out_dir / name,
                      stream=stream)
        scenarios[name] = {"overall": ev["overall"], "phases": {
            k: {"successes": v["successes"], "trials": v["trials"],
                "end_error": v.get("end_error", {})} for k, v in ev["phases"].items()},
            "failures": ev["failures"], "trials_per_minute": ev["trials_per_minute"]}
    result["scenarios"] = scenarios
    result["wall_time_s"] = round(time.monotonic() - t0, 1)
    (out_dir / "paper.json").write_text(json.dumps(result, indent=2))
    return result


def _pct(rate: float | None) -> str:
    return "-" if rate is None else f"{100 * rate:.0f} %"


# What each shipped scenario's row says of the paper.
SCENARIO_PAPER = {"g2_grow_arm": QUOTES["g2_grow"].cell(),
                  "g2_long_range_24": QUOTES["g2_24"].cell(),
                  "g3_dock_7_1": (f"{QUOTES['g3_seven'].cell()}; {QUOTES['g3_not_latched'].cell()}"
                                  f": latching is {BEYOND['g3_latching']}"),
                  "g3_dock_3d": BEYOND["scenario"] + " (G3 in 3-D, onto a misplaced frame)",
                  "loop_close": BEYOND["scenario"] + " (a snake closing into a loop)",
                  "g3_two_nodes_3d": BEYOND["scenario"] + " (a 3-D G3 arm with two passive nodes)"}


def table_rows(r: dict[str, Any], command: str) -> list[tuple[str, str, str, str]]:
    """(what, the paper, ours, command) rows of the README's paper table."""
    rows = []
    for key, label in (("planar", "planar G2"), ("3d", "3-D G3, twisted")):
        g = r["long_range_growth"][key]
        pts = ", ".join(f"{x['modules']}: {x['median_mm']:.1f}" for x in g["rows"])
        b = g["fit"]["exponent"]
        verdict = ("about linear, as the paper" if 0.8 <= b <= 1.2 else
                   "**steeper than the paper's linear** (independent joint errors add up as "
                   "a random walk, n^1.5 in theory)" if b > 1.2 else "**flatter than linear**")
        rows.append((f"long-range end error against modules, {label} (median mm)",
                     QUOTES["error_growth"].cell(),
                     f"{pts}; fit {g['fit']['a_mm']:.2f} mm x n^{b:.2f}: {verdict}", command))
    co, ce = r["g2_medium"]["computed_offset"], r["g2_medium"]["centering"]
    same = co["usable"] < 0.5 <= ce["within_3mm_8deg"]
    rows.append(("G2 medium range, default part variation",
                 f"{QUOTES['g2_computed_offset'].cell()}; {QUOTES['g2_centering'].cell()}",
                 f"computed offset usable (within 5 mm, 15°) {_pct(co['usable'])}; centering "
                 f"within 3 mm / 8° {_pct(ce['within_3mm_8deg'])}: "
                 + ("as the paper" if same else "**unlike the paper**"), command))
    band = r["g3_offset_by_gap"]
    usable = [b["gap_mm"] for b in band if b["usable"] >= 0.5]
    per_gap = ", ".join(f"{b['gap_mm']:g}: {_pct(b['usable'])}" for b in band)
    g3 = r["scenarios"].get("g3_dock_7_1", {}).get("phases", {}).get("medium_range", {})
    cen = g3.get("end_error", {}).get("translation_mm", {})
    rows.append(("G3 computed offset by gap (usable share, gap mm)",
                 f"{QUOTES['g3_band'].cell()}; {QUOTES['g3_offset_10mm'].cell()}",
                 (f"{per_gap}; usable (>= 50 %) at {', '.join(f'{g:g}' for g in usable)} mm"
                  + ("" if max(usable) >= 50 else
                     f": **not above {max(usable):g} mm, where the paper's band reaches 50**")
                  if usable else f"{per_gap}: **usable nowhere**"), command))
    rows.append(("G3 centering, end distance from docked (g3_dock_7_1 trials)",
                 QUOTES["g3_centering"].cell(),
                 f"median {cen.get('median', float('nan')):.1f} mm, 90 % within "
                 f"{cen.get('p90', float('nan')):.1f} mm" if cen else "-", command))
    le = r["latch_near_edge"]
    rows.append((f"G2 pins pressed at {EDGE_LATERAL_MM:g} mm / {EDGE_TILT_DEG:g}° (near the "
                 f"3 mm / 8° edge), latched; the model's assumption (a press there jams with "
                 f"p = {le['jam_prob_edge']:g}), not a measurement",
                 QUOTES["wiggle"].cell(),
                 f"one press {_pct(le['single'])}; {le['wiggles']} wiggles while pressing "
                 f"{_pct(le['wiggle_pressing'])}; {le['wiggles']} wiggles after the latches "
                 f"close (the paper's order) {_pct(le['wiggle_after_close'])}", command))
    stream = r["stream"]
    for name, s in r["scenarios"].items():
        o_ = s["overall"]
        where = ", ".join(f"{n} {k.replace('_', ' ')}" for k, n in
                          s["failures"]["by_check"].items())
        rows.append((f"full task, `{name}` ({o_['trials']} held-out trials, strict judge)",
                     SCENARIO_PAPER.get(name, "-"),
                     f"{o_['successes']}/{o_['trials']} = {_pct(o_['rate'])} "
                     f"(95 % CI {100 * o_['ci95'][0]:.0f}-{100 * o_['ci95'][1]:.0f} %)"
                     + (f"; failed the check: {where}" if where else ""),
                     f"polybot eval scenarios/{name}.toml --trials {o_['trials']} "
                     f"--stream {stream}"))
    return rows


BEGIN, END = "<!-- paper:begin -->", "<!-- paper:end -->"


def check_readme(readme: Path) -> None:
    """The README exists and has the table's markers, in order (else one clear error)."""
    from bus.errors import PolybotError

    if not readme.is_file():
        raise PolybotError(f"--readme {readme}: no such file; name the README to update")
    text = readme.read_text()
    if BEGIN not in text or END not in text or text.index(BEGIN) > text.index(END):
        raise PolybotError(f"{readme}: no {BEGIN} ... {END} markers (in that order); add them "
                           "where the table goes")


def write_table(r: dict[str, Any], out_dir: Path, command: str, readme: Path | None = None
                ) -> Path:
    """``paper.md``, and the same table between the README's markers if asked."""
    lines = ["| what | the paper | ours | command |", "|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c} | `{d}` |" for a, b, c, d in table_rows(r, command)]
    table = "\n".join(lines) + "\n"
    path = out_dir / "paper.md"
    path.write_text(table)
    if readme is not None:
        check_readme(readme)
        text = readme.read_text()
        head, rest = text.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        readme.write_text(f"{head}{BEGIN}\n{table}{END}{tail}")
    return path
