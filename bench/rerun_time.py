"""``polybot rerun`` of the coordinator module over the whole demo, against the demo's wall time.

    python bench/rerun_time.py [--run runs/demo] [--repeat 3]

Without ``--run`` it first runs the demo over Zenoh into a temporary folder.
It reruns the module that coordinated (term 1's leader, module 1 in the
demo) over the whole log, in this process, and reports the best of
``--repeat`` wall times (reading the log included) as a share of the demo's
own wall time from its ``summary.json``. Goal (issue 12): at most 20 %.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.replay_rate import demo_run  # noqa: E402
from deploy.debug.rerun import rerun  # noqa: E402

GOAL_SHARE = 0.20


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", default=None, help="a demo run folder (default: run the demo)")
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="polybot-rerun-bench-") as tmp:
        run = demo_run(args.run, Path(tmp))
        summary = json.loads((run / "summary.json").read_text())
        terms = summary.get("coordinator", {}).get("terms") or [{"leader": 1}]
        coordinator = terms[0]["leader"]
        results = [rerun(run, coordinator) for _ in range(max(1, args.repeat))]
    best = min(r.wall_s for r in results)
    share = best / summary["wall_time_s"]
    print(json.dumps({
        "benchmark": "rerun_time", "module": coordinator, "ticks": results[0].ticks,
        "outputs_compared": results[0].compared,
        "identical": all(r.identical for r in results),
        "rerun_wall_s": round(best, 3), "demo_wall_time_s": round(summary["wall_time_s"], 2),
        "share_of_demo_wall": round(share, 3), "goal_share": GOAL_SHARE,
        "met": share <= GOAL_SHARE, "python": platform.python_version(),
    }, indent=2))


if __name__ == "__main__":
    main()
