"""Seeded Monte Carlo trials of a scenario, and what they add up to (``polybot eval``).

Trial ``i`` is :func:`physics.trial.trial_scenario`: its own seed (new
hardware draws), a jittered start and the other chains' frames off where
they are declared, within the scenario's ``[eval]`` spreads, drawn from one
of two seed streams: ``evaluation`` (held out: what is reported) or
``tuning`` (what tests and tuning use). A trial is one lockstep run
(``local`` or ``zenoh``: the same trial gives the same result on either).
:func:`aggregate` turns the per-trial summaries into ``eval.json``: success
with a 95 % Wilson interval overall and per phase, the end-error
distribution of each phase, and the failures counted by phase, by the
judge's check and by reason. :func:`write_plots` draws them.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bus.errors import PolybotError
from bus.flash import DOCKING_KINDS
from deploy.cluster import batch_size, trial_pool
from deploy.judge import phase_bound
from physics import bounds
from physics.trial import check_stream, trial_scenario

Z95 = 1.959963984540054    # two-sided 95 % normal quantile
ERROR_KEYS = ("translation_mm", "lateral_mm", "gap_mm", "roll_deg", "pitch_deg", "yaw_deg")
ANGLES = ("roll_deg", "pitch_deg", "yaw_deg")


def phase_bounds(generation: str) -> dict[str, bounds.PoseBound]:
    """The bound of each phase's end error, as the judge applies it (``deploy.judge``)."""
    out = {name: phase_bound(name, generation)
           for name in ("long_range", "medium_range", "short_range")}
    return {**{k: v for k, v in out.items() if v is not None}, "latch": bounds.SEATED}


# ------------------------------------------------------------------ running
@dataclass(frozen=True)
class TrialJob:
    scenario_path: str
    index: int
    transport: str
    out_dir: str
    record: bool
    stream: str = "evaluation"


def run_trial(job: TrialJob) -> dict[str, Any]:
    """Run one trial to its summary (in a worker process: no state shared with the caller)."""
    import logging

    from physics.scenario import load_scenario

    logging.basicConfig(level=logging.ERROR)
    scenario = trial_scenario(load_scenario(job.scenario_path), job.index, job.stream)
    out = Path(job.out_dir)
    try:
        if job.transport == "local":
            from deploy.local_run import run_local

            result = run_local(scenario, "lockstep", out, record=job.record)
        else:
            from deploy.launcher import run_zenoh

            result = run_zenoh(scenario, "lockstep", out, scenario_path=job.scenario_path,
                               record=job.record)
        summary = dict(result.summary)
    except Exception as err:   # noqa: BLE001 - one broken trial is a failed trial, not a lost eval
        why = f"the trial could not run: {type(err).__name__}: {err}"
        summary = {"seed": scenario.seed, "success": False, "phases": [], "failure": why,
                   "checks": [{"name": "run", "ok": False, "detail": why, "figures": {},
                               "bound": {}}]}
    summary["trial"], summary["stream"] = job.index, job.stream
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
    except OSError:
        pass    # eval.json still has it (per_trial)
    return summary


def run_trials(scenario_path: str, trials: int, transport: str, jobs: int, out_dir: Path,
               record: bool = False,
               on_result: Callable[[dict[str, Any], int, int], None] | None = None,
               stream: str = "evaluation", cluster: str = "local",
               address: str | None = None) -> list[dict[str, Any]]:
    """Run ``trials`` trials of ``stream`` on ``jobs`` workers (a local pool, or Ray:
    ``deploy/cluster.py``); their summaries in trial order."""
    if trials < 1:
        raise PolybotError(f"--trials {trials}: need at least one trial; pass e.g. --trials 20")
    if jobs < 1:
        raise PolybotError(f"--jobs {jobs}: need at least one worker; pass e.g. --jobs 2")
    check_stream(stream)
    work = [TrialJob(scenario_path, i, transport, str(out_dir / "trials" / f"trial-{i:04d}"),
                     record, stream) for i in range(trials)]
    results: list[dict[str, Any]] = []
    with trial_pool(cluster, min(jobs, trials), address) as (pool, chunk):
        chunk = chunk or batch_size(trials, min(jobs, trials))
        for summary in pool.imap_unordered(run_trial, work, chunksize=chunk):
            results.append(summary)
            if on_result:
                on_result(summary, len(results), trials)
    return sorted(results, key=lambda s: s["trial"])


# -------------------------------------------------------------- aggregating
def wilson(successes: int, n: int) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate (0, 1 for no trials)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    den = 1 + Z95 ** 2 / n
    mid = (p + Z95 ** 2 / (2 * n)) / den
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95 ** 2 / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def _rate(successes: int, n: int) -> dict[str, Any]:
    lo, hi = wilson(successes, n)
    return {"successes": successes, "trials": n, "rate": successes / n if n else None,
            "ci95": [round(lo, 4), round(hi, 4)]}


def _distribution(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    return {"n": int(a.size), "mean": round(float(a.mean()), 3),
            "p10": round(float(np.percentile(a, 10)), 3),
            "median": round(float(np.median(a)), 3),
            "p90": round(float(np.percentile(a, 90)), 3), "max": round(float(a.max()), 3)}


def failed_phase(summary: dict[str, Any], phases: Iterable[str] = ()) -> str:
    """Where a trial failed: the first of ``phases`` (the task's) that did not end ok or
    never ran; else ``"bounds"`` (every phase ran, but the ground truth was past a bound
    or against the task); ``""`` if it succeeded."""
    if summary.get("success"):
        return ""
    ran = {p["name"]: p for p in summary.get("phases", [])}
    for name in list(phases) or list(ran):
        if name not in ran or ran[name].get("ok") is not True:
            return name
    return "bounds"


def reason_kind(failure: str) -> str:
    """A failure text with its measured numbers taken out, so that like failures count together."""
    return re.sub(r"-?\d+(\.\d+)?", "#", failure or "unknown")


def failed_check(summary: dict[str, Any]) -> str:
    """The first of the judge's checks that failed (``""`` if the trial succeeded)."""
    return next((c["name"] for c in summary["checks"] if not c["ok"]), "")


def aggregate(summaries: Iterable[dict[str, Any]], phases: Iterable[str],
              generation: str) -> dict[str, Any]:
    """What the trials add up to (module doc); ``phases`` are the task's, in order."""
    runs = list(summaries)
    limits = phase_bounds(generation)
    phases = list(phases)
    out: dict[str, Any] = {"trials": len(runs),
                           "overall": _rate(sum(1 for s in runs if s.get("success")), len(runs)),
                           "phases": {}, "failures": {}}
    for name in phases:
        # Rates are of the trials that reached the phase; errors of every phase that ended
        # (ok or not), so the worst cases stay in the distribution.
        reached = [p for s in runs for p in s.get("phases", []) if p["name"] == name]
        ok = [p for p in reached if p.get("ok") is True]
        errors = [p["end_error"] for p in reached if p.get("end_error")]
        entry: dict[str, Any] = {"reached": len(reached), **_rate(len(ok), len(reached))}
        entry["end_error"] = {k: _distribution([e[k] for e in errors]) for k in ERROR_KEYS
                              if errors}
        released = [p["released_mm"] for p in reached if p.get("released_mm") is not None]
        if released:
            entry["released_mm"] = _distribution(released)
        if name in limits and errors:
            bound = limits[name]
            inside = sum(1 for e in errors if not bound.beyond(e))
            entry["within_bound"] = {**bound.as_dict(), **_rate(inside, len(errors))}
        out["phases"][name] = entry
    failed = [s for s in runs if not s.get("success")]
    by_phase = Counter(failed_phase(s, phases) for s in failed)
    by_check = Counter(failed_check(s) for s in failed)
    reasons = Counter(reason_kind(s.get("failure", "")) for s in failed)
    out["failures"] = {"by_phase": dict(by_phase.most_common()),
                       "by_check": dict(by_check.most_common()),
                       "by_reason": dict(reasons.most_common())}
    wall = [s["wall_time_s"] for s in runs if "wall_time_s" in s]
    out["wall_time_s"] = _distribution(wall) if wall else None
    return out


# ------------------------------------------------------------------ plotting
def write_plots(result: dict[str, Any], summaries: list[dict[str, Any]], out_dir: Path,
                title: str, generation: str) -> list[Path]:
    """``end_error.png`` (per phase, against the paper's bound) and ``failures.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    phases = list(result["phases"])
    limits = phase_bounds(generation)
    paths = []
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, key, unit in ((axes[0], "lateral", "mm"), (axes[1], "angle", "°")):
        for i, name in enumerate(phases):
            vals = []
            for s in summaries:
                for p in s.get("phases", []):
                    if p["name"] == name and p.get("end_error"):
                        e = p["end_error"]
                        vals.append(e["lateral_mm"] if key == "lateral" else
                                    max(e["roll_deg"], e["pitch_deg"], e["yaw_deg"]))
            if vals:
                jitter = np.random.default_rng(i).uniform(-0.15, 0.15, len(vals))
                ax.scatter(np.full(len(vals), i) + jitter, vals, s=12, alpha=0.6)
                ax.boxplot([vals], positions=[i], widths=0.5, showfliers=False)
            if name in limits:
                bound = limits[name]
                b = (bound.lateral_mm if key == "lateral"
                     else max(bound.roll_deg, bound.pitch_deg, bound.yaw_deg))
                ax.hlines(b, i - 0.4, i + 0.4, colors="crimson", linestyles="--",
                          label="the judge's bound" if i == 0 else None)
        ax.set_xticks(range(len(phases)), [p.replace("_", " ") for p in phases])
        ax.set_ylabel(f"end error, {key} ({unit}, ground truth)")
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    fig.suptitle(f"{title}: end error per phase ({result['trials']} trials)")
    fig.tight_layout()
    paths.append(out_dir / "end_error.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    by_check = result["failures"]["by_check"]
    labels = list(by_check) or ["none"]
    counts = [by_check.get(name, 0) for name in labels]
    ax.bar(range(len(labels)), counts, color="indianred")
    ax.set_xticks(range(len(labels)), [p.replace("_", " ") for p in labels])
    ax.set_ylabel("failed trials")
    overall = result["overall"]
    ax.set_title(f"{title}: the first check each failed trial failed; "
                 f"success {overall['successes']}/{overall['trials']}", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    paths.append(out_dir / "failures.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def evaluate(scenario_path: str, trials: int, transport: str, jobs: int, out_dir: Path,
             record: bool = False,
             on_result: Callable[[dict[str, Any], int, int], None] | None = None,
             stream: str = "evaluation", cluster: str = "local",
             address: str | None = None) -> dict[str, Any]:
    """Run the trials of ``stream``, write ``eval.json`` and the plots into ``out_dir``; the
    aggregate."""
    from physics.scenario import load_scenario

    scenario = load_scenario(scenario_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    summaries = run_trials(scenario_path, trials, transport, jobs, out_dir, record, on_result,
                           stream, cluster, address)
    wall = time.monotonic() - t0
    phases = scenario.task.phases if scenario.task.kind in DOCKING_KINDS else ()
    gen = scenario.generation.name
    result = {"scenario": scenario.name, "scenario_path": scenario_path, "seed": scenario.seed,
              "stream": stream, "transport": transport, "jobs": jobs, "cluster": cluster,
              "spreads": {"joint_jitter_deg": scenario.evaluation.joint_jitter_deg,
                          "frame_jitter_mm": scenario.evaluation.frame_jitter_mm,
                          "frame_jitter_deg": scenario.evaluation.frame_jitter_deg},
              **aggregate(summaries, phases, gen),
              "eval_wall_time_s": round(wall, 2),
              "trials_per_minute": round(trials / wall * 60.0, 2),
              "per_trial": [{"trial": s["trial"], "seed": s["seed"], "success": s["success"],
                             "failure": s["failure"],
                             "failed_phase": failed_phase(s, phases),
                             "failed_check": failed_check(s)} for s in summaries]}
    (out_dir / "eval.json").write_text(json.dumps(result, indent=2))
    result["plots"] = [str(p) for p in write_plots(result, summaries, out_dir, scenario.name,
                                                   gen)]
    return result
