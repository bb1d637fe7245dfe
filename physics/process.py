"""``python -m physics.process``: the physics server as its own OS process."""

from __future__ import annotations

import argparse
import logging
import signal
import sys

from bus.catalogue import liveliness_key
from bus.errors import PolybotError
from bus.node import Node
from bus.child import add_zenoh_args, open_child_transport, watch_parent, write_bus_report
from physics.scenario import load_scenario
from physics.trial import STREAMS, trial_scenario
from physics.server import MODES, PhysicsServer


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="polybot-physics", description=__doc__)
    parser.add_argument("scenario")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--trial", type=int, default=None,
                        help="run trial N of the scenario (polybot eval; physics/trial.py)")
    parser.add_argument("--stream", choices=STREAMS, default="evaluation",
                        help="the seed stream of --trial")
    parser.add_argument("--mode", choices=MODES, default="lockstep")
    parser.add_argument("--expect-recorder", action="store_true")
    parser.add_argument("--expect-supervisor", action="store_true",
                        help="lockstep: stay within settle_s of the supervisor's acknowledgements")
    parser.add_argument("--can-ticks", action="store_true",
                        help="lockstep with the robot bus on CAN: publish each tick's frame counts")
    add_zenoh_args(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    try:
        scenario = load_scenario(args.scenario).with_seed(args.seed)
        if args.trial is not None:
            scenario = trial_scenario(scenario, args.trial, args.stream)
        transport = open_child_transport(args)
    except PolybotError as err:
        print(f"polybot-physics: {err}", file=sys.stderr)
        return 2
    node = Node(transport, scenario.robot, 0, inline=True, name="physics")
    try:
        server = PhysicsServer(node, scenario, args.mode, expect_recorder=args.expect_recorder,
                               expect_supervisor=args.expect_supervisor, can_ticks=args.can_ticks)

        def on_signal(signum: int, frame: object) -> None:
            server.abort.set()

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
        gone = watch_parent(node, liveliness_key(scenario.robot, "supervisor", "*"))
        server.on_tick = lambda tick: server.abort.set() if gone.is_set() else None
        server.run()
    except PolybotError as err:
        print(f"polybot-physics: {err}", file=sys.stderr)
        return 1
    finally:
        node.close()
        write_bus_report(node, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
