"""``polybot eval`` and ``polybot paper``: the commands that run many trials."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from bus.errors import PolybotError
from deploy.cli_output import num, out_dir
from physics.trial import check_stream


def workers(args: argparse.Namespace) -> int:
    """``--jobs``, or one worker per CPU."""
    return args.jobs if args.jobs is not None else os.cpu_count() or 1


def cmd_eval(args: argparse.Namespace) -> int:
    """``polybot eval``: seeded trials of a scenario, their aggregate and plots."""

    from deploy.evaluation import evaluate, wilson
    from physics.scenario import load_scenario

    scenario = load_scenario(args.scenario)       # bad input stops here, before any trial
    check_stream(args.stream)
    jobs = workers(args)
    if args.trials < 1 or jobs < 1:
        raise PolybotError(f"--trials {args.trials} --jobs {jobs}: both must be at least 1; "
                           "pass e.g. --trials 20 --jobs 2")
    if args.cluster == "ray":
        from deploy.cluster import require_ray

        require_ray()                                      # a missing Ray is bad input: exit 2 now
    elif args.address is not None:
        raise PolybotError("--address is for --cluster ray; leave it out")
    out = out_dir(args.out or
                  Path("runs") / f"eval-{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    print(f"polybot eval: {scenario.name}, {args.trials} trials of the {args.stream} stream "
          f"over {args.transport}, {jobs} at once{' on Ray' if args.cluster == 'ray' else ''}, "
          f"seed {scenario.seed}", file=sys.stderr)
    ok = [0]

    def on_result(summary: dict, done: int, total: int) -> None:
        ok[0] += bool(summary["success"])
        lo, hi = wilson(ok[0], done)
        what = "success" if summary["success"] else f"failed: {summary['failure']}"
        bar = "#" * round(20 * done / total) + "." * (20 - round(20 * done / total))
        print(f"[{bar}] trial {done:>4}/{total} (#{summary['trial']}, seed {summary['seed']}): "
              f"{what} | "
              f"{ok[0]}/{done} succeeded ({100 * ok[0] / done:.1f} %, 95 % CI "
              f"{100 * lo:.0f}-{100 * hi:.0f} %)", file=sys.stderr, flush=True)

    result = evaluate(args.scenario, args.trials, args.transport, jobs, out, args.record,
                      on_result, args.stream, args.cluster, args.address)
    o = result["overall"]
    print(f"{'phase':<13} {'success':>9} {'95% CI':>13}  end error median / p90 (ground truth)")
    for name, ph in result["phases"].items():
        e = ph.get("end_error") or {}
        err = (f"lateral {num(e['lateral_mm']['median'])} / {num(e['lateral_mm']['p90'])} mm, "
               f"gap {num(e['gap_mm']['median'])} / {num(e['gap_mm']['p90'])} mm"
               if e and name != "release" else "-")
        if name == "release" and ph.get("released_mm"):
            r = ph["released_mm"]
            err = f"released plate {num(r['median'])} / {num(r['p10'])} mm away (median / p10)"
        rate = f"{ph['successes']}/{ph['trials']}"
        print(f"{name:<13} {rate:>9} {100 * ph['ci95'][0]:>5.0f}-{100 * ph['ci95'][1]:>3.0f} %  {err}")
    print(f"overall: {o['successes']}/{o['trials']} succeeded ({100 * (o['rate'] or 0):.1f} %, "
          f"95 % CI {100 * o['ci95'][0]:.0f}-{100 * o['ci95'][1]:.0f} %); "
          f"{result['trials_per_minute']:.1f} trials a minute")
    for reason, n in result["failures"]["by_reason"].items():
        print(f"  {n} x {reason}")
    if result["failures"]["by_check"]:
        print("failed trials by the first check they failed: " + ", ".join(
            f"{n} {name}" for name, n in result["failures"]["by_check"].items()))
    print(f"eval folder: {out}  (eval.json, end_error.png, failures.png, trials/)")
    return 0


def cmd_paper(args: argparse.Namespace) -> int:
    """``polybot paper``: the paper's results reproduced as a table (optionally into a README)."""
    from deploy.paper import check_readme, reproduce, table_rows, write_table

    check_stream(args.stream)
    trials, seeds = (1, 4) if args.quick else (args.trials, args.seeds)
    sizes = (4, 8, 16) if args.quick else (4, 8, 12, 16, 24, 32, 48)
    jobs = workers(args)
    if trials < 1 or seeds < 1 or jobs < 1:
        raise PolybotError("--trials, --seeds and --jobs must be at least 1")
    if args.readme is not None:
        check_readme(args.readme)                 # before the long run, not after it
    out_dir(args.out)
    command = "polybot paper" + (" --quick" if args.quick else
                                 f" --trials {trials} --seeds {seeds}")
    if args.stream != "evaluation":
        command += f" --stream {args.stream}"
    result = reproduce(trials, sizes, seeds, jobs, args.out, args.stream,
                       say=lambda text: print(text, file=sys.stderr, flush=True))
    path = write_table(result, args.out, command, args.readme)
    for what, paper, ours, _ in table_rows(result, command):
        print(f"- {what}: {ours}  (paper: {paper})")
    print(f"table: {path}" + (f"; README updated: {args.readme}" if args.readme else "")
          + f"; {result['wall_time_s']:.0f} s")
    return 0
