"""Soak: dock, latch, release, again, on 24 modules over Zenoh (prints JSON).

    python bench/soak.py [--sim-s 3600] [--period-s 1.0] [--warmup 0.25]

The robot: the demo's six-segment G2 arm and single segment (paper Fig. 7),
the arm's tip docking on the segment, latching, undocking and docking again
(``[task] kind = "cycle"``), and a second arm of 17 segments far off that
holds still: 24 module processes, a physics server and a recorder, each its
own process, over Zenoh in lockstep. Every ``--period-s`` each child's
resident set, open files and threads are sampled (psutil); the launcher's
own (it is the router) too. Growth is, per process, the last sample at least
5 s before the physics server ended (the shutdown is not growth) against the
first after the warm-up (the first ``--warmup`` of the wall time);
the goal is at most 10 %. Every Zenoh put is reliable (``bus/backends/
zenoh.py``), so every message counts: the summary's sequence gaps
(``bus.lost``) and receivers' drops must stay empty. A benchmark, not a
test: ``make test`` never runs it.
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
from dataclasses import dataclass, field
from pathlib import Path

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bus.log.reader import LogReader  # noqa: E402
from bus.proto import polybot_pb2 as pb  # noqa: E402
from deploy.launcher import run_zenoh  # noqa: E402
from physics.scenario import load_scenario  # noqa: E402

MIB = 1024 * 1024
GOAL_GROWTH = 0.10
IDLE_SEGMENTS = 17      # 6 + 1 docking, 17 holding still: 24 modules
SHUTDOWN_S = 5.0        # before the physics server ends: sessions close, not growth


def scenario_text(sim_s: float) -> str:
    """The soak robot; it runs for ``sim_s`` of sim time, cycling until then."""
    idle = ", ".join(['"segment"'] * IDLE_SEGMENTS)
    return f'''# bench/soak.py: the grow arm docks, latches and undocks again and again.
robot = "soak"
generation = "G2"
planar = true
seed = 7

[time]
max_duration_s = {sim_s:g}
settle_s = 0.5

[[chain]]
name = "arm"
links = ["segment", "segment", "segment", "segment", "segment", "segment"]

[[chain]]
name = "single"
base_position_mm = [250, 250, 0]
base_rpy_deg = [0, 0, -90]
links = ["segment"]

[[chain]]
name = "idle"
base_position_mm = [-600, -1500, 0]
links = [{idle}]

[task]
kind = "cycle"
moving = 6
target = 7
phases = ["long_range", "medium_range", "short_range", "latch", "release"]
release = [6, 1]
allow_split = true
medium_method = "centering"
max_speed_deg_s = 20
'''


@dataclass
class Sample:
    wall_s: float
    rss: int
    files: int
    threads: int


@dataclass
class Track:
    """One process's samples."""

    label: str
    samples: list[Sample] = field(default_factory=list)

    def growth(self, after_s: float, until_s: float) -> dict[str, float | int | None]:
        warm = [s for s in self.samples if after_s <= s.wall_s <= until_s]
        if len(warm) < 2:
            return {"samples": len(warm)}
        first, last = warm[0], warm[-1]

        def pct(a: int, b: int) -> float:
            return round(100.0 * (b - a) / a, 1) if a else 0.0

        return {"samples": len(warm),
                "rss_mib": [round(first.rss / MIB, 1), round(last.rss / MIB, 1)],
                "rss_growth_pct": pct(first.rss, last.rss),
                "files": [first.files, last.files], "files_growth_pct": pct(first.files, last.files),
                "threads": [first.threads, last.threads],
                "threads_growth_pct": pct(first.threads, last.threads)}

    def series(self, every_s: float) -> list[list[float]]:
        """(wall s, RSS MiB) about every ``every_s``: is the growth a warm-up or a leak?"""
        out: list[list[float]] = []
        for s in self.samples:
            if not out or s.wall_s - out[-1][0] >= every_s:
                out.append([round(s.wall_s, 1), round(s.rss / MIB, 1)])
        return out


def _label(p: psutil.Process) -> str:
    cmd = " ".join(p.cmdline())
    for marker, name in (("physics.process", "physics"), ("bus.recorder", "recorder")):
        if marker in cmd:
            return name
    for part in p.cmdline():
        if part.endswith(".json") and "module-" in part:
            return Path(part).stem          # module-12
    return cmd[:40]


def sample(tracks: dict[int, Track], t0: float, period_s: float, done: threading.Event) -> None:
    """Every child's (and this process's) figures, while the world runs: sampling stops when
    the physics server has ended, so that the shutdown is not taken for growth."""
    me = psutil.Process()
    while not done.wait(period_s):
        now = time.monotonic() - t0
        children = me.children(recursive=True)
        if any(t.label == "physics" for t in tracks.values()) and not any(
                tracks.get(c.pid, Track("")).label == "physics" for c in children):
            return
        for p in [me, *children]:
            try:
                with p.oneshot():
                    s = Sample(now, p.memory_info().rss, p.num_fds(), p.num_threads())
                track = tracks.get(p.pid) or tracks.setdefault(
                    p.pid, Track("launcher" if p.pid == me.pid else _label(p)))
            except psutil.Error:
                continue
            track.samples.append(s)


def cycles(log: Path) -> int:
    """Rounds the robot finished: releases that ended well."""
    n = 0
    for m in LogReader(log).messages(r"/bus/phase/"):
        msg = pb.PhaseReport.FromString(m.data)
        n += msg.phase == pb.RELEASE and msg.event == pb.PHASE_ENDED and msg.ok
    return n


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim-s", type=float, default=3600.0, help="sim time to cycle for")
    p.add_argument("--period-s", type=float, default=1.0, help="sampling period (wall)")
    p.add_argument("--warmup", type=float, default=0.25,
                   help="fraction of the wall time left out before growth is measured")
    p.add_argument("--keep", type=Path, default=None, help="keep the run folder here")
    args = p.parse_args()
    tracks: dict[int, Track] = {}
    done = threading.Event()
    t0 = time.monotonic()
    sampler = threading.Thread(target=sample, args=(tracks, t0, args.period_s, done), daemon=True)
    sampler.start()
    with tempfile.TemporaryDirectory(prefix="polybot-soak-") as tmp:
        path = Path(tmp) / "soak.toml"
        path.write_text(scenario_text(args.sim_s))
        out = args.keep or Path(tmp) / "run"
        result = run_zenoh(load_scenario(str(path)), "lockstep", out, scenario_path=str(path))
        done.set()
        sampler.join()
        wall = time.monotonic() - t0
        rounds = cycles(out / "log.mcap")
    summary = result.summary
    after = wall * args.warmup
    # The world's end: the physics server's last sample; the shutdown before it is left out.
    ended = max((s.wall_s for t in tracks.values() if t.label == "physics" for s in t.samples),
                default=wall)
    until = ended - SHUTDOWN_S
    rows = {f"{t.label} (pid {pid})": t.growth(after, until) for pid, t in sorted(tracks.items())}
    series = {t.label: t.series(max(1.0, wall / 20)) for t in tracks.values()
              if t.label in ("physics", "recorder", "launcher", "module-1", "module-24")}
    worst = {k: max((r.get(f"{k}_growth_pct", 0.0) for r in rows.values()), default=0.0)
             for k in ("rss", "files", "threads")}
    by_role: dict[str, dict[str, float]] = {}
    for (pid, t), row in zip(sorted(tracks.items()), rows.values()):
        role = "module" if t.label.startswith("module-") else t.label
        mine = by_role.setdefault(role, {})
        for k in ("rss", "files", "threads"):
            mine[f"{k}_growth_pct"] = max(mine.get(f"{k}_growth_pct", -1e9),
                                          row.get(f"{k}_growth_pct", 0.0))
    bus = summary["bus"]
    print(json.dumps({
        "benchmark": "soak", "sim_s": summary["sim_time_s"], "wall_s": round(wall, 1),
        "modules": sum(1 for pr in result.processes if pr.role == "module"),
        "cycles": rounds, "failure": summary["failure"],
        "worst_growth_pct": worst, "worst_growth_pct_by_role": by_role,
        "goal_growth_pct": GOAL_GROWTH * 100,
        "within_goal": all(v <= GOAL_GROWTH * 100 for v in worst.values()),
        "lost_messages": bus["lost"], "dropped": bus["dropped"],
        "unreported": bus["unreported"],
        "measured_wall_s": [round(after, 1), round(until, 1)],
        "rss_mib_series": series,
        "processes": rows,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }, indent=1))


if __name__ == "__main__":
    main()
