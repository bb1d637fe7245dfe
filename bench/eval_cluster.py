"""Evaluation on Ray against the local pool, on this machine (prints JSON).

    python bench/eval_cluster.py [--scenario tests/scenarios/eval_quick.toml] [--trials 8] [--jobs N]

Runs the same trials back to back with ``--cluster local`` (a spawn pool)
and ``--cluster ray`` (a local Ray instance of ``--jobs`` CPUs, started and
shut down inside the measurement), and reports trials per minute of each
and whether the trials came out the same (tuning-stream trials: this is a
speed figure, not a reported result). Needs ``pip install 'polybot[cluster]'``.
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

from deploy.evaluation import evaluate  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="tests/scenarios/eval_quick.toml")
    p.add_argument("--trials", type=int, default=8)
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = p.parse_args()
    out: dict[str, dict] = {}
    per_trial: dict[str, list] = {}
    with tempfile.TemporaryDirectory(prefix="polybot-cluster-bench-") as tmp:
        for cluster in ("local", "ray"):
            r = evaluate(args.scenario, args.trials, "local", args.jobs, Path(tmp) / cluster,
                         stream="tuning", cluster=cluster)
            out[cluster] = {"wall_time_s": r["eval_wall_time_s"],
                            "trials_per_minute": r["trials_per_minute"],
                            "success_rate": r["overall"]["rate"]}
            per_trial[cluster] = r["per_trial"]
    print(json.dumps({
        "benchmark": "eval_cluster", "scenario": args.scenario, "trials": args.trials,
        "jobs": args.jobs, **out,
        "ray_over_local": round(out["ray"]["trials_per_minute"] / out["local"]["trials_per_minute"], 3),
        "same_trials": per_trial["local"] == per_trial["ray"],
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }, indent=2))


if __name__ == "__main__":
    main()
