"""Inverse kinematics solve time against the number of joints (prints JSON).

    python bench/ik.py [--sizes 6,24,100] [--goals 50] [--seed 0]

For each size, two chains built from a topology description as the
coordinator would: a planar G2 chain (all twists 0, the paper's planar
arms) solved in the ``planar`` task (x, y, yaw), and a twisted chain
(twists alternating 0 / 90 degrees, the usual PolyBot snake) solved for the
full 6-D pose. Goals are the FK of random joint angles within the +-90
degree limits, so every goal is reachable. Two starts:

* ``cold``: from the straight chain (all joints 0), the long-range case;
* ``warm``: from the goal's angles plus N(0, 0.1 rad) noise on each joint,
  the incremental moves of the medium range (T_g = T T_o).

Times are wall-clock per ``solve_ik`` call (perf_counter), after one untimed
warm-up call per case; the issue's goal is at most 1 ms at 24 joints.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coordinator.kinematics import DHChain, solve_ik  # noqa: E402
from physics.parts.datasheet import DATASHEETS  # noqa: E402

GOAL_MS_AT_24 = 1.0


def chain(n: int, twisted: bool) -> DHChain:
    topology = [("segment", i + 1, (90 if twisted and i % 2 else 0)) for i in range(n)]
    return DHChain.from_topology(topology, DATASHEETS["G2"].length)


def run_case(n: int, twisted: bool, start: str, goals: int, seed: int) -> dict:
    rng = np.random.default_rng(seed + 7919 * n + twisted)
    ch = chain(n, twisted)
    mode = "pose" if twisted else "planar"
    cases = []
    for _ in range(goals):
        theta = rng.uniform(ch.lower, ch.upper)
        theta0 = np.zeros(n) if start == "cold" else ch.clip(theta + rng.normal(0, 0.1, n))
        cases.append((ch.fk(theta), theta0))
    solve_ik(ch, cases[0][0], cases[0][1], mode=mode)       # warm-up (imports, caches)
    times, iterations, starts, converged = [], [], [], 0
    worst_t = worst_r = 0.0
    for goal, theta0 in cases:
        t0 = time.perf_counter()
        result = solve_ik(ch, goal, theta0, mode=mode)
        times.append((time.perf_counter() - t0) * 1000)
        iterations.append(result.iterations)
        starts.append(result.starts)
        converged += result.converged
        worst_t = max(worst_t, result.residual_translation)
        worst_r = max(worst_r, result.residual_rotation)
    return {
        "joints": n, "chain": "twisted 0/90" if twisted else "planar", "mode": mode,
        "start": start, "goals": goals, "converged": converged,
        "median_ms": round(float(np.median(times)), 4),
        "p90_ms": round(float(np.percentile(times, 90)), 4),
        "max_ms": round(float(np.max(times)), 4),
        "iterations_median": float(np.median(iterations)),
        "iterations_p90": float(np.percentile(iterations, 90)),
        "restarted": int(sum(s > 1 for s in starts)),
        "worst_residual_mm": round(worst_t * 1000, 6),
        "worst_residual_deg": round(math.degrees(worst_r), 6),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="6,24,100", help="numbers of joints, comma separated")
    parser.add_argument("--goals", type=int, default=50, help="random reachable goals per case")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    results = []
    for n in [int(s) for s in args.sizes.split(",")]:
        for twisted in (False, True):
            for start in ("cold", "warm"):
                row = run_case(n, twisted, start, args.goals, args.seed)
                print(json.dumps(row), file=sys.stderr)
                results.append(row)
    at24 = [r for r in results if r["joints"] == 24]
    print(json.dumps({
        "benchmark": "ik", "cpus": os.cpu_count(), "machine": platform.machine(),
        "python": platform.python_version(), "numpy": np.__version__,
        "goal": f"median solve <= {GOAL_MS_AT_24} ms at 24 joints",
        "goal_met_at_24": bool(at24) and all(r["median_ms"] <= GOAL_MS_AT_24 for r in at24),
        "results": results}, indent=2))


if __name__ == "__main__":
    main()
