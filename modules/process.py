"""``python -m modules.process``: one segment as its own OS process."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

from bus.catalogue import SENSES, liveliness_key
from bus.errors import PolybotError
from bus.can.clock import FollowingClock
from bus.child import (add_zenoh_args, exit_on_signals, open_child_transport, watch_parent,
                       write_bus_report, write_can_report)
from bus.node import Node
from bus.flash import ModuleConfig
from modules.runtime import ModuleRuntime


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="polybot-module", description=__doc__)
    parser.add_argument("--flash", required=True, type=Path, help="module config (JSON)")
    add_zenoh_args(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    try:
        config = ModuleConfig.read(args.flash)
    except (OSError, ValueError, KeyError, TypeError) as err:
        print(f"polybot-module: {args.flash}: unreadable module config ({err}); "
              "let `polybot run` write it", file=sys.stderr)
        return 2
    stop = exit_on_signals()
    fw = config.firmware
    clock = FollowingClock()    # realtime CAN: frames stamped on arrival by sim time as sensed
    try:
        transport = open_child_transport(args, fw.robot, lockstep=fw.lockstep,
                                         name=f"module {fw.module_id}", clock=clock)
    except PolybotError as err:
        print(f"polybot-module {config.firmware.module_id}: {err}", file=sys.stderr)
        return 2
    node = Node(transport, config.firmware.robot, config.firmware.module_id, inline=True,
                name=f"module {config.firmware.module_id}")
    runtime: ModuleRuntime | None = None
    try:
        if args.robot_bus == "can" and not fw.lockstep:     # only realtime CAN reads the clock
            node.subscribe(SENSES, lambda frame, key: clock.mark(frame.header.stamp_ns))
        runtime = ModuleRuntime(node, config)
        supervisor_gone = watch_parent(node, liveliness_key(config.firmware.robot, "supervisor", "*"))
        while not (runtime.finished or stop.is_set() or supervisor_gone.is_set()):
            node.spin_once(timeout=0.2)
        # Let the last tick's messages leave before the session closes.
        deadline = time.monotonic() + 0.2
        while time.monotonic() < deadline and node.spin_once(timeout=0.05):
            pass
    finally:
        node.close()
        write_can_report(transport, args)
        write_bus_report(node, args)
    accepted = dict(runtime.firmware.accepted) if runtime else {}
    logging.getLogger("polybot.module").info(
        "module %d (pid %d) done after %d ticks; joint commands accepted by sender: %s; "
        "dropped: %s", config.firmware.module_id, os.getpid(), runtime.ticks if runtime else 0,
        json.dumps({str(k): v for k, v in sorted(accepted.items())}),
        json.dumps({f"{t} {kind}": n for (t, kind), n in sorted(node.dropped.items())}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
