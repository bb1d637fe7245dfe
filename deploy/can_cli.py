"""``polybot can dbc|bridge|export|decode``: the robot bus's CAN side on the command line."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from pathlib import Path
from typing import Any

from bus.errors import PolybotError


def add_can_parser(sub: Any) -> None:
    can = sub.add_parser("can", help="the robot bus on CAN: its DBC, a bridge to Zenoh, "
                         "CAN logs (docs/can.md)")
    cmds = can.add_subparsers(dest="can_command", required=True, parser_class=type(can))
    dbc = cmds.add_parser("dbc", help="write the DBC of the robot bus, generated from the "
                          "catalogue (checked in as bus/can/polybot.dbc)")
    dbc.add_argument("--out", type=Path, default=None,
                     help="default: bus/can/polybot.dbc (polybot_fd.dbc with --fd)")
    dbc.add_argument("--fd", action="store_true", help="the CAN FD layout (an IR set in one frame)")

    bridge = cmds.add_parser("bridge", help="forward a robot's bus both ways between Zenoh and "
                             "CAN (realtime), so modules on either form one robot")
    bridge.add_argument("--robot", required=True, help="the robot's name (the scenario's robot)")
    from bus.child import add_zenoh_args

    add_zenoh_args(bridge)

    export = cmds.add_parser("export", help="a run's CAN frames as an asc / blf / candump log")
    export.add_argument("run_dir", type=Path, help="a run folder of `polybot run --transport can`")
    export.add_argument("--format", choices=("asc", "blf", "log"), default="asc")
    export.add_argument("--out", type=Path, default=None, help="default: RUN_DIR/can.FORMAT")

    decode = cmds.add_parser("decode", help="decode a CAN capture (asc, blf, log, csv, trc ...) "
                             "with the DBC into a table, or into an MCAP")
    decode.add_argument("file", type=Path)
    decode.add_argument("--dbc", type=Path, default=None, help="default: bus/can/polybot.dbc")
    decode.add_argument("--out", type=Path, default=None,
                        help="an .mcap to write the decoded messages and raw frames to")
    decode.add_argument("--robot", default="robot", help="robot name for the MCAP's keys")


def run_can_command(args: argparse.Namespace) -> int:
    if args.can_command == "dbc":
        from bus.can.dbc import DBC_PATH, FD_DBC_PATH, write_dbc

        out = args.out or (FD_DBC_PATH if args.fd else DBC_PATH)
        print(write_dbc(out, fd=args.fd))
        return 0
    if args.can_command == "export":
        from bus.can.logs import export_frames

        out = args.out or args.run_dir / f"can.{args.format}"
        if out.suffix != f".{args.format}":
            raise PolybotError(f"--out {out}: give it the suffix .{args.format}")
        count = export_frames(args.run_dir / "log.mcap", out)
        print(f"{out}: {count} frames")
        return 0
    if args.can_command == "decode":
        return _decode(args)
    return _bridge(args)


def _decode(args: argparse.Namespace) -> int:
    from bus.can.dbc import DBC_PATH
    from bus.can.logs import decode_table, decode_to_mcap

    if args.out is not None:
        if args.out.suffix != ".mcap":
            raise PolybotError(f"--out {args.out}: decode writes an .mcap")
        frames, messages = decode_to_mcap(args.file, args.out, args.robot)
        print(f"{args.out}: {frames} frames, {messages} messages")
        return 0
    print(f"{'time_s':>14}  {'id':>8}  {'topic':<12} {'src':>3} {'dst':>3}  signals")
    for row in decode_table(args.file, args.dbc or DBC_PATH):
        src = "" if row.src is None else row.src
        dst = "" if row.dst is None else row.dst
        print(f"{row.time_s:>14.6f}  {row.arbitration_id:08X}  {row.topic:<12} {src:>3} "
              f"{dst:>3}  {row.signals}")
    return 0


def _bridge(args: argparse.Namespace) -> int:
    """Run the bridge until Ctrl-C, SIGTERM, or the end of the run it serves."""
    from bus.backends.can import CanTransport
    from bus.can.bridge import Bridge
    from bus.can.clock import FollowingClock
    from bus.can.settings import settings_from_args
    from bus.catalogue import SIM_STATUS, liveliness_key
    from bus.proto import polybot_pb2 as pb
    from bus.transport import open_transport
    from bus.child import exit_on_signals, settings_from_args as zenoh_settings

    logging.getLogger("polybot").setLevel(logging.INFO)   # say which modules are on CAN
    stop = exit_on_signals()
    clock = FollowingClock()
    zenoh = open_transport("zenoh", settings=zenoh_settings(args))
    try:
        can = CanTransport(args.robot, settings_from_args(args).resolved(), lockstep=False,
                           clock=clock, name="bridge", self_delivery=False)
    except BaseException:
        zenoh.close()
        raise
    bridge = Bridge(zenoh, can, args.robot, clock)
    seen = threading.Event()

    def on_supervisor(key: str, alive: bool) -> None:
        if alive:
            seen.set()
        elif seen.is_set():
            stop.set()      # the run this bridge served has ended

    def on_status(key: str, payload: bytes) -> None:
        if SIM_STATUS.message.FromString(payload).state == pb.SIM_FINISHED:
            stop.set()      # the run has ended

    zenoh.watch_tokens(liveliness_key(args.robot, "supervisor", "*"), on_supervisor)
    zenoh.subscribe(SIM_STATUS.key(args.robot), on_status)
    print(f"bridging robot {args.robot!r}: Zenoh <-> CAN {can.settings.describe()}",
          file=sys.stderr, flush=True)
    try:
        while not stop.wait(0.2):
            pass
    finally:
        zenoh.close()
        can.close()
        if args.can_report is not None:
            args.can_report.parent.mkdir(parents=True, exist_ok=True)
            args.can_report.write_text(can.report().to_json())
    print(f"bridge done: {dict(bridge.counts)}", file=sys.stderr)
    return 0
