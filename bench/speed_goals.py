"""Issue 15's speed goals, each measured beside its limit in the same run (prints JSON).

    python bench/speed_goals.py [--only demo_zenoh,eval,...] [--eval-trials 100] [--jobs N]

Every row has ``measured``, ``goal`` and ``limit``:

* real-time factors (sim time over the physics server's wall time from tick 0,
  start-up excluded; ``whole_run_rtf`` divides by the whole command's time):
  the limit is MuJoCo's ``mj_step`` alone on the same model, for the same
  number of substeps, in this process;
* the evaluation's wall time: the limit is the trials' sim time stepped by
  MuJoCo alone, shared by the workers;
* the IR-to-command latency (``bench/loop_latency.py``): the limit is a bare
  Zenoh round trip between two processes through one router, the two hops
  that path takes;
* the time to the first line of ``polybot run``: the limit is a bare Python
  interpreter's start.

A summary table (goal, measured, limit, met) goes to stderr; the JSON to stdout
and to ``runs/bench/speed_goals.json``. ``--readme README.md`` rewrites the
README's speed table (between its ``speed:begin``/``speed:end`` markers) from
that file, without measuring again. Trials come from the tuning stream
(benchmarks never touch the held-out one).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import selectors
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from physics.model import build_model  # noqa: E402
from physics.scenario import Scenario, load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "scenarios" / "g2_grow_arm.toml"
G3 = ROOT / "scenarios" / "g3_dock_7_1.toml"
CHAIN_SIM_S = 10.0
ROUND_TRIPS = 300
SAVED = ROOT / "runs" / "bench" / "speed_goals.json"
BEGIN, END = "<!-- speed:begin -->", "<!-- speed:end -->"
CHAIN_GOALS_RTF = {7: 10.0, 24: 3.0, 100: 1.0}   # segments -> real-time factor over Zenoh


def mujoco_alone_rtf(scenario: Scenario, sim_s: float = 10.0) -> float:
    """Real-time factor of ``mj_step`` alone on the scenario's model (no IR, pins or bus)."""
    built = build_model(scenario)
    model = built.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    steps = int(round(sim_s / model.opt.timestep))
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return steps * model.opt.timestep / (time.perf_counter() - t0)


def _run_rtf(scenario_path: Path, transport: str, out: Path) -> dict[str, Any]:
    from deploy.launcher import run_zenoh
    from deploy.local_run import run_local

    scenario = load_scenario(scenario_path)
    runner = run_local if transport == "local" else run_zenoh
    t0 = time.perf_counter()
    s = runner(scenario, "lockstep", out).summary
    whole = time.perf_counter() - t0
    return {"measured": round(s["sim_time_s"] / s["sim_wall_time_s"], 2),
            "sim_s": round(s["sim_time_s"], 2), "loop_wall_s": round(s["sim_wall_time_s"], 2),
            "whole_run_s": round(whole, 2), "whole_run_rtf": round(s["sim_time_s"] / whole, 2),
            "success": s["success"],
            "limit": round(mujoco_alone_rtf(scenario), 1), "unit": "x real time"}


def rtf_goal(name: str, scenario_path: Path, transport: str, goal: float
             ) -> Callable[[Path], dict[str, Any]]:
    def measure(tmp: Path) -> dict[str, Any]:
        row = _run_rtf(scenario_path, transport, tmp / name)
        return {**row, "goal": goal, "met": row["measured"] >= goal}
    return measure


def chain_goal(n: int, goal: float) -> Callable[[Path], dict[str, Any]]:
    def measure(tmp: Path) -> dict[str, Any]:
        from bench.realtime_factor import chain_scenario

        path = chain_scenario(n, CHAIN_SIM_S, tmp)
        row = _run_rtf(path, "zenoh", tmp / f"chain{n}")
        return {**row, "goal": goal, "met": row["measured"] >= goal}
    return measure


def eval_goal(trials: int, jobs: int, goal_s: float) -> Callable[[Path], dict[str, Any]]:
    def measure(tmp: Path) -> dict[str, Any]:
        from deploy.evaluation import evaluate

        t0 = time.perf_counter()
        result = evaluate(str(DEMO), trials, "local", jobs, tmp / "eval", stream="tuning")
        wall = time.perf_counter() - t0
        sim_s = sum(json.loads(f.read_text()).get("sim_time_s", 0.0)
                    for f in (tmp / "eval" / "trials").glob("*/summary.json"))
        alone = mujoco_alone_rtf(load_scenario(DEMO))
        limit = sim_s / (alone * jobs) if sim_s else 0.0
        return {"measured": round(wall, 1), "goal": goal_s, "met": wall <= goal_s,
                "limit": round(limit, 1), "unit": "s", "trials": trials, "jobs": jobs,
                "successes": result["overall"]["successes"]}
    return measure


def _echo(endpoint: str, ready: Any, stop: Any) -> None:
    """The far end of the round trip: answer every ping on its receive thread."""
    from bus.transport import open_transport
    from bus.zenoh_config import ZenohSettings

    transport = open_transport("zenoh", settings=ZenohSettings(mode="client", connect=(endpoint,)))
    transport.subscribe("bench/ping", lambda key, payload: transport.publish("bench/pong", payload))
    ready.set()
    stop.wait(600)
    transport.close()


def zenoh_round_trip_ms() -> tuple[float, float]:
    """p50 and p99 of a bare Zenoh round trip between two processes through one router."""
    from bus.transport import open_transport
    from bus.zenoh_config import ZenohSettings, free_port, loopback_endpoint

    endpoint = loopback_endpoint(free_port())
    router = open_transport("zenoh", settings=ZenohSettings(mode="router", listen=(endpoint,)))
    ctx = mp.get_context("spawn")
    ready, stop = ctx.Event(), ctx.Event()
    child = ctx.Process(target=_echo, args=(endpoint, ready, stop), daemon=True)
    child.start()
    client = open_transport("zenoh", settings=ZenohSettings(mode="client", connect=(endpoint,)))
    back = threading.Event()
    client.subscribe("bench/pong", lambda key, payload: back.set())
    times: list[float] = []
    payload = bytes(200)        # about an IR sample set's size
    try:
        if not ready.wait(60):
            raise SystemExit("the echo process did not start within 60 s")
        time.sleep(0.5)
        for i in range(ROUND_TRIPS + 20):
            back.clear()
            t0 = time.perf_counter()
            client.publish("bench/ping", payload)
            if back.wait(1.0) and i >= 20:
                times.append((time.perf_counter() - t0) * 1000.0)
            time.sleep(0.005)
    finally:
        stop.set()
        child.join(10)
        if child.is_alive():
            child.kill()
        client.close()
        router.close()
    lat = np.array(times)
    return float(np.percentile(lat, 50)), float(np.percentile(lat, 99))


def latency_goal(tmp: Path) -> dict[str, Any]:
    done = subprocess.run([sys.executable, str(ROOT / "bench" / "loop_latency.py")],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    if done.returncode != 0:
        return {"error": (done.stderr or done.stdout).strip().splitlines()[-1:]}
    figures = json.loads(done.stdout)
    p50, p99 = zenoh_round_trip_ms()
    return {"measured": {"p50_ms": figures["p50_ms"], "p99_ms": figures["p99_ms"]},
            "goal": {"p50_ms": 1.0, "p99_ms": 2.0},
            "met": figures["p50_ms"] <= 1.0 and figures["p99_ms"] <= 2.0,
            "limit": {"p50_ms": round(p50, 3), "p99_ms": round(p99, 3)}, "unit": "ms",
            **{k: v for k, v in figures.items() if k.endswith("_ms") and k not in
               ("p50_ms", "p99_ms")}}


def _first_line_s(cmd: list[str], cwd: Path) -> float:
    """Seconds from starting ``cmd`` to its first line on stdout or stderr (then it is ended)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    sel = selectors.DefaultSelector()
    assert proc.stdout is not None and proc.stderr is not None
    sel.register(proc.stdout, selectors.EVENT_READ)
    sel.register(proc.stderr, selectors.EVENT_READ)
    took = float("nan")
    try:
        deadline = t0 + 60
        while time.perf_counter() < deadline and took != took:
            for key, _ in sel.select(timeout=0.5):
                if key.fileobj.readline():      # type: ignore[union-attr]
                    took = time.perf_counter() - t0
                    break
    finally:
        sel.close()
        try:
            os.killpg(proc.pid, 15)             # the run and every child it started
        except ProcessLookupError:
            pass
        proc.wait(30)
    return took


def first_line_goal(tmp: Path) -> dict[str, Any]:
    polybot = Path(sys.executable).with_name("polybot")
    cmd = ([str(polybot)] if polybot.exists() else [sys.executable, "-m", "deploy.cli"])
    runs = [_first_line_s([*cmd, "run", str(DEMO), "--transport", "zenoh",
                           "--out", str(tmp / f"first{i}")], ROOT) for i in range(3)]
    bare = min(_first_line_s([sys.executable, "-c", "print('hi')"], ROOT) for _ in range(3))
    took = float(np.median(runs))
    return {"measured": round(took, 2), "goal": 2.0, "met": took <= 2.0,
            "limit": round(bare, 3), "unit": "s", "runs_s": [round(r, 2) for r in runs]}


def goals(args: argparse.Namespace) -> dict[str, tuple[str, Callable[[Path], dict[str, Any]]]]:
    return {
        "demo_zenoh": ("docking demo (g2_grow_arm) over zenoh, recorder on",
                       rtf_goal("demo_zenoh", DEMO, "zenoh", 10.0)),
        "demo_local": ("docking demo (g2_grow_arm) over local", rtf_goal("demo_local", DEMO,
                                                                         "local", 30.0)),
        "g3_zenoh": ("g3_dock_7_1 over zenoh", rtf_goal("g3_zenoh", G3, "zenoh", 8.0)),
        **{f"chain{n}": (f"realtime_factor chain, {n} segments, zenoh", chain_goal(n, rtf))
           for n, rtf in CHAIN_GOALS_RTF.items()},
        "eval": (f"polybot eval g2_grow_arm, {args.eval_trials} trials, {args.jobs} workers",
                 eval_goal(args.eval_trials, args.jobs, 120.0 * args.eval_trials / 100)),
        "latency": ("IR sample set to joint command over zenoh", latency_goal),
        "first_line": ("first line of `polybot run` (make demo)", first_line_goal),
    }


def _cell(value: Any) -> str:
    if isinstance(value, dict):
        return " / ".join(f"{k.removesuffix('_ms')} {v}" for k, v in value.items())
    return f"{value}"


def table(report: dict[str, Any]) -> str:
    """The README's speed table: one row a goal, measured beside its goal and its limit."""
    lines = ["| goal | measured | goal | limit (same run) | met |", "|---|---|---|---|---|"]
    for row in report["results"]:
        if "error" in row:
            lines.append(f"| {row['what']} | error: {row['error']} | | | no |")
            continue
        unit = row.get("unit", "")
        limit = row.get("limit")
        wall = (f" ({row['loop_wall_s']} s for {row['sim_s']} s of sim)"
                if "loop_wall_s" in row else "")
        lines.append(f"| {row['what']} | {_cell(row['measured'])} {unit}{wall} | "
                     f"{_cell(row['goal'])} {unit} | {_cell(limit)} {unit} | "
                     f"{'yes' if row['met'] else '**no**'} |")
    return "\n".join(lines)


def write_readme(readme: Path, saved: Path) -> None:
    """Rewrite the table between the README's markers from a saved report."""
    if not saved.is_file():
        raise SystemExit(f"{saved}: no saved report; run `python bench/speed_goals.py` first")
    text = readme.read_text()
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise SystemExit(f"{readme}: no {BEGIN} ... {END} markers; add them where the table goes")
    report = json.loads(saved.read_text())
    body = (f"{BEGIN}\n<!-- written by `python bench/speed_goals.py --readme README.md` from "
            f"{saved.relative_to(ROOT)}, measured {report['measured_at']} -->\n{table(report)}\n")
    readme.write_text(text[:start] + body + text[end:])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", default="", help="comma-separated goal names (default: all)")
    p.add_argument("--eval-trials", type=int, default=100)
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--readme", type=Path, help="rewrite this README's speed table from the "
                   f"saved report ({SAVED.relative_to(ROOT)}) and stop")
    args = p.parse_args()
    if args.readme:
        write_readme(args.readme, SAVED)
        return 0
    measures = goals(args)
    names = [n for n in args.only.split(",") if n] or list(measures)
    unknown = [n for n in names if n not in measures]
    if unknown:
        print(f"unknown goal {unknown[0]!r}; use some of: {', '.join(measures)}", file=sys.stderr)
        return 2
    load_before = round(os.getloadavg()[0], 2)
    rows = []
    with tempfile.TemporaryDirectory(prefix="polybot-speed-") as tmp:
        for name in names:
            what, measure = measures[name]
            print(f"measuring {name}: {what} ...", file=sys.stderr, flush=True)
            row = {"goal_name": name, "what": what, **measure(Path(tmp))}
            print(json.dumps(row), file=sys.stderr, flush=True)
            rows.append(row)
    report = {"benchmark": "speed_goals", "cpus": os.cpu_count(),
              "machine": platform.machine(), "python": platform.python_version(),
              "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "load_average_1min": {"before": load_before,
                                    "after": round(os.getloadavg()[0], 2)}, "results": rows}
    print("\n" + table(report), file=sys.stderr)
    if not args.only:       # a whole run is what the README's table is written from
        SAVED.parent.mkdir(parents=True, exist_ok=True)
        SAVED.write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
