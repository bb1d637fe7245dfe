"""Peak memory and CPU time of each process of a Zenoh run (prints JSON).

    python bench/process_memory.py [--scenario scenarios/g2_grow_arm.toml] [--period-s 0.2]

Runs the scenario over Zenoh (the launcher in this process, each part in its
own) and samples every child's resident set size (psutil) until the run
ends. Reports the peak RSS per process (sampled, so a lower bound on the
true peak) and the largest and median (upper median) module, and each
process's CPU seconds (user + system, at its last sample: a lower bound by
at most one period) with the launcher's own (its router and the supervisor).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from deploy.launcher import run_zenoh  # noqa: E402
from physics.scenario import load_scenario  # noqa: E402

MIB = 1024 * 1024


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="scenarios/g2_grow_arm.toml")
    p.add_argument("--period-s", type=float, default=0.2)
    args = p.parse_args()
    peaks: dict[int, tuple[str, int]] = {}
    cpu: dict[int, float] = {}
    done = threading.Event()

    def sample() -> None:
        me = psutil.Process()
        while not done.is_set():
            for child in me.children(recursive=True):
                try:
                    rss = child.memory_info().rss
                    role = " ".join(child.cmdline()[2:4]) if len(child.cmdline()) > 3 else "?"
                    times = child.cpu_times()
                except psutil.Error:
                    continue
                cpu[child.pid] = times.user + times.system
                if rss > peaks.get(child.pid, ("", 0))[1]:
                    peaks[child.pid] = (role, rss)
            time.sleep(args.period_s)

    watcher = threading.Thread(target=sample, daemon=True)
    watcher.start()
    with tempfile.TemporaryDirectory(prefix="polybot-mem-") as tmp:
        result = run_zenoh(load_scenario(args.scenario), "lockstep", Path(tmp) / "run")
    done.set()
    watcher.join()
    own = psutil.Process().cpu_times()
    roles = {pr.pid: (pr.role, pr.module_id) for pr in result.processes}
    rows = []
    for pid, (cmd, rss) in sorted(peaks.items()):
        role, module = roles.get(pid, (cmd, None))
        rows.append({"pid": pid, "role": role, "module_id": module,
                     "peak_rss_mib": round(rss / MIB, 1), "cpu_s": round(cpu.get(pid, 0.0), 2)})
    modules = sorted(r["peak_rss_mib"] for r in rows if r["role"] == "module")
    print(json.dumps({
        "benchmark": "process_memory", "scenario": Path(args.scenario).stem,
        "processes": rows,
        "module_peak_rss_mib": {"max": modules[-1] if modules else None,
                                "median": modules[len(modules) // 2] if modules else None},
        "launcher_cpu_s": round(own.user + own.system, 2),
        "cpu_s_in_all": round(sum(cpu.values()) + own.user + own.system, 2),
        "sim_time_s": result.summary["sim_time_s"],
        "sim_wall_time_s": round(result.summary["sim_wall_time_s"], 2),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }, indent=2))


if __name__ == "__main__":
    main()
