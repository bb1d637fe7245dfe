"""The ``polybot`` command line.

Exit status: 0 the mission succeeded (``eval``, ``paper``: the trials ran, whatever
their outcome), 1 it failed (the summary says where), 2 bad input (one line on
stderr naming what is wrong and the fix).
"""

from __future__ import annotations

import argparse
import errno
import importlib
import logging
import signal
import sys
import threading
import time
from pathlib import Path

from bus.errors import DiskError, PolybotError, RunError
from deploy.cli_output import out_dir, print_result
from deploy.progress import Progress
from physics.parts.datasheet import DATASHEETS
from physics.trial import STREAMS

TRANSPORTS = ("local", "zenoh", "can")
EVAL_TRANSPORTS = ("local", "zenoh")
MODES = ("lockstep", "realtime")
UNWRITABLE = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES)
"""Why a run folder cannot be written (a full disk): one line, exit 1, never a traceback."""
DEBUG_COMMANDS = ("replay", "view", "rerun", "diff")   # deploy/debug/<name>.py: add_parser, run


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2, like every bad input
        self.exit(2, f"{self.prog}: error: {message}; see `{self.prog} --help`\n")


OWN_COMMANDS = ("run", "ir-curve", "eval", "paper", "render", "inspect")
"""Defined here; the others' parsers come from their modules (hosts, can, debug)."""


def _parser(command: str | None = None) -> argparse.ArgumentParser:
    """The command line's parser; for ``command`` one of :data:`OWN_COMMANDS`, without
    importing the other commands' modules (a run's banner comes sooner)."""
    p = _Parser(prog="polybot", description="Distributed emulator of PolyBot-style chain "
                "self-reconfigurable robots.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser("run", help="run a scenario; writes DIR/summary.json and DIR/log.mcap")
    run.add_argument("scenario", help="scenario file (TOML), e.g. scenarios/g2_grow_arm.toml")
    run.add_argument("--transport", choices=TRANSPORTS, default="zenoh",
                     help="zenoh: one OS process per part; can: the same, the robot bus on CAN "
                          "(docs/can.md); local: everything in this process (with --can-interface: "
                          "its robot bus on CAN too)")
    run.add_argument("--mode", choices=MODES, default="lockstep",
                     help="lockstep: reproducible, as fast as possible; realtime: wall-clock paced")
    run.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    run.add_argument("--out", type=Path, default=None,
                     help="run folder (default: runs/<scenario>-<time>)")
    run.add_argument("--quiet", action="store_true", help="no live progress")
    run.add_argument("--hosts", type=Path, default=None, metavar="HOSTS.toml",
                     help="run across machines: which process runs on which host "
                     "(docs/hosts.md); default: all on this host")
    from bus.can.settings import add_can_args

    add_can_args(run)
    run.add_argument("--can-modules", default="", metavar="IDS",
                     help="--transport zenoh --mode realtime: only these modules (e.g. 3 or 3,5) "
                          "on a CAN bus, bridged to the rest on Zenoh (hardware in the loop)")
    run.add_argument("--wall-epoch", action="store_true",
                     help="log times from the wall clock at the start (Foxglove shows real "
                     "dates) instead of sim time from 0; the headers keep sim time")

    curve = sub.add_parser("ir-curve", help="IR intensity against distance and angle (PNG, CSV), "
                           "the analogue of the paper's Fig. 11")
    curve.add_argument("--generation", choices=tuple(DATASHEETS), required=True)
    curve.add_argument("--out", type=Path, default=Path("runs/ir-curve"))
    curve.add_argument("--samples", type=int, default=50,
                       help="sampled physical plates for the spread band")
    curve.add_argument("--seed", type=int, default=0)

    ev = sub.add_parser("eval", help="seeded Monte Carlo trials of a scenario: success rates "
                        "with 95%% intervals, end errors per phase, failures; DIR/eval.json and plots")
    ev.add_argument("scenario", help="scenario file (TOML); its [eval] table sets the spreads")
    ev.add_argument("--trials", type=int, default=20)
    ev.add_argument("--transport", choices=EVAL_TRANSPORTS, default="local",
                    help="local: each trial in one process (fast); zenoh: one process per part")
    ev.add_argument("--jobs", type=int, default=None,
                    help="trials run at once (default: the number of CPUs)")
    ev.add_argument("--out", type=Path, default=None,
                    help="evaluation folder (default: runs/eval-<scenario>-<time>)")
    ev.add_argument("--record", action="store_true", help="keep each trial's log.mcap")
    ev.add_argument("--stream", choices=STREAMS, default="evaluation",
                    help="seed stream: evaluation (held out, what is reported) or tuning "
                    "(for development and tests; physics/trial.py)")
    ev.add_argument("--cluster", choices=("local", "ray"), default="local",
                    help="local: a pool of processes here; ray: Ray tasks "
                    "(pip install 'polybot[cluster]')")
    ev.add_argument("--address", default=None,
                    help="--cluster ray: auto (a running cluster) or ray://HOST:PORT; "
                    "default: a Ray instance of this machine's CPUs")

    pap = sub.add_parser("paper", help="reproduce the paper's results as a table "
                         "(DIR/paper.md, paper.json); --readme splices it into the README")
    pap.add_argument("--trials", type=int, default=100, help="trials per shipped scenario")
    pap.add_argument("--seeds", type=int, default=20,
                     help="sampled plates per medium-range row (half as many chains per size "
                     "for the long-range growth)")
    pap.add_argument("--quick", action="store_true",
                     help="a reduced run: 1 trial a scenario, 3 chain sizes, 4 seeds (every row, fast)")
    pap.add_argument("--jobs", type=int, default=None, help="trials at once (default: CPUs)")
    pap.add_argument("--out", type=Path, default=Path("runs/paper"))
    pap.add_argument("--readme", type=Path, default=None,
                     help="README to update between its <!-- paper:begin/end --> markers")
    pap.add_argument("--stream", choices=STREAMS, default="evaluation",
                     help="seed stream of the scenario trials (report from evaluation)")

    ren = sub.add_parser("render", help="PNG snapshots of a run's key moments and an animated "
                         "GIF, from its log.mcap (MuJoCo offscreen: MUJOCO_GL=egl or osmesa)")
    ren.add_argument("run_dir", type=Path, help="a run folder written by `polybot run`")
    ren.add_argument("--out", type=Path, default=None, help="default: RUN_DIR/render")
    ren.add_argument("--size", default="640x480", help="image size, WIDTHxHEIGHT")
    ren.add_argument("--frames", type=int, default=90, help="frames in the animation")

    if command not in OWN_COMMANDS:
        from deploy.can_cli import add_can_parser
        from deploy.hosts.commands import add_parsers

        add_parsers(sub)
        add_can_parser(sub)
    insp = sub.add_parser("inspect", help="list a log's channels, message counts and time span")
    insp.add_argument("log", type=Path, help="a log.mcap, or a run folder holding one")
    if command in OWN_COMMANDS:
        return p
    for name in DEBUG_COMMANDS:
        importlib.import_module(f"deploy.debug.{name}").add_parser(sub)
    return p


def _cmd_run(args: argparse.Namespace) -> int:
    from physics.scenario import load_scenario

    if args.seed is not None and args.seed < 0:
        raise PolybotError(f"--seed {args.seed}: seeds are >= 0; pass a non-negative seed")
    can = _can_settings(args)
    scenario = load_scenario(args.scenario).with_seed(args.seed)
    out = out_dir(args.out or Path("runs") / f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    progress = Progress(enabled=not args.quiet)
    banner = (f"polybot: {scenario.name} ({scenario.generation.name}, "
              f"{len(scenario.module_ids)} modules) over {args.transport}"
              f"{', robot bus on CAN' if can and args.transport == 'local' else ''}, "
              f"{args.mode}, seed {scenario.seed}")
    manifest = None
    if args.hosts is not None:
        from deploy.hosts.manifest import load_manifest

        if args.transport != "zenoh" or can is not None:
            raise PolybotError("--hosts runs over Zenoh; leave out --transport local/can and "
                               "the --can-* flags (a CAN run stays on one host for now)")
        manifest = load_manifest(args.hosts)
        banner += f", on {len(manifest.hosts)} hosts ({args.hosts})"
    if args.transport == "local":
        from deploy.local_run import run_local

        progress.say(banner)

        result = run_local(scenario, args.mode, out, progress, can=can,
                           wall_epoch=args.wall_epoch)
    else:
        from deploy.launcher import run_zenoh

        result = run_zenoh(scenario, args.mode, out, progress, scenario_path=args.scenario,
                           manifest=manifest, banner=banner, can=can,
                           can_modules=_module_list(args.can_modules),
                           wall_epoch=args.wall_epoch)
    print_result(result.summary)
    extra = ""
    if result.summary.get("phases"):
        from deploy.render import plot_run, plot_track, read_run

        if result.face_track:           # the supervisor's: no second pass over the log
            plot_track(result.face_track, result.summary, out / "distance.png")
        else:
            plot_run(read_run(out))
        extra = ", distance.png"
    print(f"run folder: {out}  (summary.json, log.mcap{extra}, logs/)")
    return result.exit_status


def _module_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise PolybotError(f"--can-modules {text}: write module ids, e.g. 3 or 3,5") from None


def _can_settings(args: argparse.Namespace):
    """The robot bus's CAN settings, or None when it is not on CAN."""
    from bus.can.settings import settings_from_args

    flags = args.can_interface or args.can_channel or args.can_fd or args.can_data_bitrate
    if args.can_modules:
        if args.transport != "zenoh":
            raise PolybotError("--can-modules bridges CAN to Zenoh: use it with --transport zenoh")
        return settings_from_args(args)
    if args.transport == "zenoh":
        if flags:
            raise PolybotError("--can-* flags put the robot bus on CAN: add --transport can "
                               "(or --transport local)")
        return None
    if args.transport == "local" and args.can_interface is None:
        if flags:
            raise PolybotError("--transport local puts the robot bus on CAN only with "
                               "--can-interface (e.g. virtual or emulated)")
        return None
    return settings_from_args(args)


def _cmd_render(args: argparse.Namespace) -> int:
    from deploy.render import plot_run, read_run, render_run

    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise PolybotError(f"--size {args.size}: write WIDTHxHEIGHT, e.g. --size 640x480") from None
    if width < 16 or height < 16 or args.frames < 1:
        raise PolybotError("--size and --frames must be positive (at least 16x16, 1 frame)")
    if not args.run_dir.is_dir():
        raise PolybotError(f"{args.run_dir}: no such run folder; pass a folder written by "
                           "`polybot run`")
    out = out_dir(args.out or args.run_dir / "render")
    run = read_run(args.run_dir)
    paths = render_run(run, out, width, height, args.frames)
    if run.summary.get("phases"):
        paths.append(plot_run(run))
    for path in paths:
        print(path)
    return 0


def _cmd_inspect(args: argparse.Namespace) -> int:
    from bus.recorder import inspect_log

    info = inspect_log(args.log)
    print(f"{info.path}: {info.message_count} messages on {len(info.channels)} channels, "
          f"sim time {info.start_ns / 1e9:.3f} s to {info.end_ns / 1e9:.3f} s"
          + ("" if info.complete else " (no summary: a torn log, counts recovered by scanning)"))
    width = max((len(c.topic) for c in info.channels), default=5)
    print(f"{'channel':<{width}}  {'schema':<24}  {'messages':>8}")
    for c in info.channels:
        print(f"{c.topic:<{width}}  {c.schema:<24}  {c.count:>8}")
    return 0


def _cmd_ir_curve(args: argparse.Namespace) -> int:
    from deploy.ir_curve import write_ir_curves

    if args.samples < 1:
        raise PolybotError(f"--samples {args.samples}: need at least one plate; pass --samples 50")
    for path in write_ir_curves(args.generation, out_dir(args.out), samples=args.samples,
                                seed=args.seed):
        print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    given = sys.argv[1:] if argv is None else argv
    args = _parser(given[0] if given else None).parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C stops every command, as `run`'s own handler stops a run, even one started
        # with SIGINT ignored (a non-interactive shell's background job inherits that).
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        if args.command == "run":
            return _cmd_run(args)
        if args.command == "ir-curve":
            return _cmd_ir_curve(args)
        if args.command in ("eval", "paper"):
            from deploy import trials_cli

            run_trials = trials_cli.cmd_eval if args.command == "eval" else trials_cli.cmd_paper
            return run_trials(args)
        if args.command == "render":
            return _cmd_render(args)
        if args.command == "can":
            from deploy.can_cli import run_can_command

            return run_can_command(args)
        if args.command in ("agent", "certs", "module", "physics", "record"):
            from deploy.hosts import commands

            return {"agent": commands.cmd_agent, "certs": commands.cmd_certs}.get(
                args.command, commands.cmd_by_hand)(args)
        if args.command in DEBUG_COMMANDS:
            return importlib.import_module(f"deploy.debug.{args.command}").run(args)
        return _cmd_inspect(args)
    except RunError as err:  # the input was fine; the run could not finish
        print(f"polybot: run failed: {err}", file=sys.stderr)
        return 1
    except PolybotError as err:
        print(f"polybot: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `polybot inspect LOG | head`
        sys.stderr.close()
        return 0
    except OSError as err:
        if err.errno not in UNWRITABLE:
            raise
        print(f"polybot: run failed: {DiskError(err.filename or 'the run folder', err)}",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("polybot: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
