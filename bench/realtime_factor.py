"""Lockstep real-time factor against chain length and transport (prints JSON).

    python bench/realtime_factor.py [--sim-s 30] [--sizes 7,24,48,100] [--transports local,zenoh]

Each case is a planar G2 chain (the demo's chain with 7 segments) that moves
its joints and then holds for the rest of ``--sim-s`` simulated seconds.
``steady_rtf`` is sim time over the physics server's own wall time (start-up
excluded); ``overall_rtf`` divides by the whole run's wall time.
Goals (2 cores): zenoh >= 10x with 7 segments, >= 3x with 24 and >= 1x
with 100 (issues 2 and 5); local >= 30x with 7.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from deploy.launcher import run_zenoh  # noqa: E402
from deploy.local_run import run_local  # noqa: E402
from physics.scenario import load_scenario  # noqa: E402


def chain_scenario(n: int, sim_s: float, folder: Path) -> Path:
    targets = ", ".join(f"{i + 1} = {(-1) ** i * 5}" for i in range(n))
    text = f"""robot = "bench{n}"
generation = "G2"
planar = true
seed = 1
[time]
max_duration_s = {sim_s}
settle_s = {sim_s}
[[chain]]
name = "arm"
links = [{", ".join(['"segment"'] * n)}]
[task]
kind = "scripted_motion"
targets_deg = {{ {targets} }}
max_speed_deg_s = 30
"""
    path = folder / f"chain{n}.toml"
    path.write_text(text)
    return path


GOALS = {("zenoh", 7): 10.0, ("zenoh", 24): 3.0, ("zenoh", 100): 1.0, ("local", 7): 30.0}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim-s", type=float, default=30.0)
    p.add_argument("--sizes", default="7,24,48,100")
    p.add_argument("--transports", default="local,zenoh")
    args = p.parse_args()
    results = []
    with tempfile.TemporaryDirectory(prefix="polybot-bench-") as tmp:
        folder = Path(tmp)
        for n in [int(s) for s in args.sizes.split(",")]:
            scenario = load_scenario(chain_scenario(n, args.sim_s, folder))
            for transport in args.transports.split(","):
                out = folder / f"run-{n}-{transport}"
                runner = run_local if transport == "local" else run_zenoh
                result = runner(scenario, "lockstep", out)
                s = result.summary
                steady = s["sim_time_s"] / s["sim_wall_time_s"] if s["sim_wall_time_s"] else 0.0
                row = {"segments": n, "transport": transport, "mode": "lockstep",
                       "sim_time_s": round(s["sim_time_s"], 3),
                       "wall_time_s": round(s["wall_time_s"], 3),
                       "steady_rtf": round(steady, 2),
                       "overall_rtf": round(s["real_time_factor"], 2),
                       "success": s["success"]}
                goal = GOALS.get((transport, n))
                if goal is not None:
                    row.update(goal_rtf=goal, meets_goal=steady >= goal)
                print(json.dumps(row), file=sys.stderr)
                results.append(row)
    print(json.dumps({"benchmark": "realtime_factor", "cpus": os.cpu_count(),
                      "machine": platform.machine(), "python": platform.python_version(),
                      "results": results}, indent=2))


if __name__ == "__main__":
    main()
