"""Evaluation throughput: trials of a scenario per minute over ``local`` (prints JSON).

    python bench/eval_throughput.py [--scenario scenarios/g2_grow_arm.toml] [--trials 20] [--jobs N]
                                    [--stream evaluation|tuning]

Runs ``polybot eval``'s trials (deploy/evaluation.py) with one worker a CPU
and reports trials per minute, wall time and the success rate. Goal (issue 5,
2 cores): 100 trials of ``g2_grow_arm`` in at most 2 minutes, i.e. at least
50 trials a minute.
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

GOAL_TRIALS_PER_MINUTE = 50.0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="scenarios/g2_grow_arm.toml")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--stream", default="evaluation", choices=("evaluation", "tuning"),
                   help="the seed stream (tuning: where the evaluation stream is held out)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="polybot-eval-bench-") as tmp:
        result = evaluate(args.scenario, args.trials, "local", args.jobs, Path(tmp),
                          stream=args.stream)
    rate = result["trials_per_minute"]
    print(json.dumps({
        "benchmark": "eval_throughput", "scenario": result["scenario"], "transport": "local",
        "trials": args.trials, "jobs": args.jobs, "stream": args.stream,
        "wall_time_s": result["eval_wall_time_s"],
        "trials_per_minute": rate, "minutes_for_100_trials": round(100 / rate, 2),
        "success_rate": result["overall"]["rate"],
        "goal_trials_per_minute": GOAL_TRIALS_PER_MINUTE,
        "meets_goal": rate >= GOAL_TRIALS_PER_MINUTE,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }, indent=2))


if __name__ == "__main__":
    main()
