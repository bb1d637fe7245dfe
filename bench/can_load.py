"""Robot-bus load on CAN over the docking workload, 7 / 24 / 100 modules (prints JSON).

    python bench/can_load.py [--sizes 7,24,100] [--bitrate 1000000] [--fd]

Each case is a lockstep run in one process with the robot bus on python-can's
``virtual`` bus (the same frames as over python-can-remote; only the
accounting is wanted): 7 modules is the demo (``scenarios/g2_grow_arm.toml``,
all five phases); 24 and 100 are a planar G2 arm of 23 / 99 segments
docking with a one-segment arm (long, medium and short range, latching),
cut off after ``--sim-s`` simulated seconds when docking takes longer. Bus
load counts every frame's bits with its own stuffing and the interframe
space, and with worst-case stuffing (``bus/can/bits.py``); the peak is over
100 ms windows. Goals (issue 11): at most 50 % at 24 modules during docking,
at most 100 % at 100.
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

from bus.can.settings import CanSettings  # noqa: E402
from deploy.local_run import run_local  # noqa: E402
from physics.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GOALS = {24: 0.50, 100: 1.00}


def arm_scenario(n: int, sim_s: float, folder: Path) -> Path:
    """A planar G2 arm of n - 1 segments and a one-segment arm to dock with."""
    text = f"""robot = "load{n}"
generation = "G2"
planar = true
seed = 11
[time]
max_duration_s = {sim_s}
settle_s = 0.5
[[chain]]
name = "arm"
links = [{", ".join(['"segment"'] * (n - 1))}]
[[chain]]
name = "single"
base_position_mm = [900, 700, 0]
base_rpy_deg = [0, 0, -90]
links = ["segment"]
[task]
kind = "dock"
moving = {n - 1}
target = {n}
phases = ["long_range", "medium_range", "short_range", "latch"]
medium_method = "centering"
max_speed_deg_s = 20
"""
    path = folder / f"arm{n}.toml"
    path.write_text(text)
    return path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", default="7,24,100")
    p.add_argument("--bitrate", type=int, default=1_000_000)
    p.add_argument("--fd", action="store_true")
    p.add_argument("--sim-s", type=float, default=30.0, help="cut-off for the 24 / 100 arms")
    args = p.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for n in (int(s) for s in args.sizes.split(",")):
            path = (ROOT / "scenarios" / "g2_grow_arm.toml" if n == 7
                    else arm_scenario(n, args.sim_s, folder))
            scenario = load_scenario(str(path))
            can = CanSettings("virtual", None, args.bitrate, args.fd)
            result = run_local(scenario, "lockstep", folder / f"run{n}", record=False, can=can)
            s = result.summary
            c = s["can"]
            goal = GOALS.get(n)
            results.append({
                "modules": len(scenario.module_ids),
                "scenario": scenario.name,
                "phases_run": [ph["name"] for ph in s["phases"]],
                "success": s["success"],
                "sim_s": round(s["sim_time_s"], 2),
                "frames": c["frames"],
                "frames_per_s": c["frames_per_s"],
                "peak_frames_per_s": c["peak_frames_per_s"],
                "load_mean": c["load"]["mean"],
                "load_peak_100ms": c["load"]["peak_100ms"],
                "load_worst_case_stuffing": c["load_worst_case_stuffing"],
                "max_latency_ms": c["max_latency_ms"],
                "frames_per_s_by_topic": {t: v["frames_per_s"] for t, v in c["topics"].items()},
                "goal_peak_load": goal,
                "goal_met": None if goal is None else c["load"]["peak_100ms"] <= goal,
            })
            print(json.dumps(results[-1]), file=sys.stderr, flush=True)
    print(json.dumps({"bench": "can_load", "bitrate": args.bitrate, "fd": args.fd,
                      "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
                      "results": results}, indent=2))


if __name__ == "__main__":
    main()
