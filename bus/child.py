"""What every child process of a run shares: transport arguments, signals, parent watch.

It lives in bus/ so that the processes of every part (modules, physics, the
recorder) can use it without importing deploy/ from below.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from collections import Counter
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from bus.node import Node
from bus.transport import Transport, open_transport
from bus.errors import TransportError
from bus.zenoh_config import MODES, TlsFiles, ZenohSettings

if TYPE_CHECKING:
    from bus.can.routing import RobotBusOnCan

PARENT_POLL_S = 0.5
ROBOT_BUSES = ("zenoh", "can")


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--zenoh-mode", choices=MODES, default="client")
    g.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT")
    g.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT")
    g.add_argument("--zenoh-config", default=None, metavar="FILE")
    g.add_argument("--zenoh-tls-ca", default=None, metavar="PEM",
                   help="mutual TLS: the CA certificate (with --zenoh-tls-cert and -key)")
    g.add_argument("--zenoh-tls-cert", default=None, metavar="PEM")
    g.add_argument("--zenoh-tls-key", default=None, metavar="PEM")
    g = parser.add_argument_group("robot bus")
    g.add_argument("--robot-bus", choices=ROBOT_BUSES, default="zenoh",
                   help="can: the robot bus on a CAN bus, everything else on Zenoh")
    g.add_argument("--can-report", type=Path, default=None, metavar="FILE",
                   help="write what this process's CAN controller saw here at exit (JSON)")
    g.add_argument("--bus-report", type=Path, default=None, metavar="FILE",
                   help="write what this process's receivers dropped and missed here at exit "
                        "(JSON, bus/report.py)")
    from bus.can.settings import add_can_args

    add_can_args(parser)


def settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    files = (args.zenoh_tls_ca, args.zenoh_tls_cert, args.zenoh_tls_key)
    if any(files) and not all(files):
        raise TransportError("mutual TLS needs all three of --zenoh-tls-ca, --zenoh-tls-cert "
                             "and --zenoh-tls-key (made by `polybot certs`)")
    tls = TlsFiles(*files) if all(files) else None
    return ZenohSettings(mode=args.zenoh_mode, connect=tuple(args.zenoh_connect),
                         listen=tuple(args.zenoh_listen), config_file=args.zenoh_config,
                         tls=tls)


def open_child_transport(args: argparse.Namespace, robot: str = "", *, lockstep: bool = True,
                         name: str = "", clock: Callable[[], int] | None = None) -> Transport:
    """Zenoh, with the robot bus moved onto CAN when ``--robot-bus can``."""
    zenoh = open_transport("zenoh", settings=settings_from_args(args))
    if args.robot_bus != "can":
        return zenoh
    from bus.can.routing import robot_bus_on_can
    from bus.can.settings import settings_from_args as can_settings

    return robot_bus_on_can(zenoh, robot, can_settings(args), lockstep=lockstep,
                            name=name or "can", clock=clock)


def _on_can(transport: Transport) -> RobotBusOnCan | None:
    """The transport if it puts the robot bus on CAN. Only a process that made one has
    imported ``bus.can.routing``: the others need not load python-can at exit."""
    routing = sys.modules.get("bus.can.routing")
    if routing is not None and isinstance(transport, routing.RobotBusOnCan):
        return transport
    return None


def write_can_report(transport: Transport, args: argparse.Namespace) -> None:
    """At exit: what this process's CAN controller saw, for the run's summary."""
    can = _on_can(transport)
    if args.can_report is not None and can is not None:
        args.can_report.parent.mkdir(parents=True, exist_ok=True)
        args.can_report.write_text(can.can.report().to_json())


def write_bus_report(node: Node, args: argparse.Namespace,
                     extra: Mapping[tuple[str, str], int] | None = None) -> None:
    """At exit: what this process dropped and missed (its CAN controller's drops and
    ``extra``, e.g. what the recorder logged malformed, too)."""
    from bus.report import BusReport

    if args.bus_report is None:
        return
    can = _on_can(node.transport)
    more = Counter(extra or {})
    if can is not None:
        more.update(can.can.dropped)
    try:
        BusReport.of(node, more).write(args.bus_report)
    except OSError as err:      # a full disk: say so, the exit status stays the process's
        print(f"{node.name}: could not write {args.bus_report} ({err.strerror or err})",
              file=sys.stderr)


def exit_on_signals() -> threading.Event:
    """SIGTERM and SIGINT set the returned event, so the process can close its session."""
    stop = threading.Event()

    def handler(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    return stop


def watch_parent(node: Node, supervisor_keyexpr: str) -> threading.Event:
    """An event set when the supervisor's token goes or the parent process dies.

    Either means nobody will stop this child any more, so it must stop itself.
    """
    gone = threading.Event()
    parent = os.getppid()

    def on_token(key: str, alive: bool) -> None:
        if not alive:
            gone.set()

    node.transport.watch_tokens(supervisor_keyexpr, on_token)

    def poll() -> None:
        while not gone.wait(PARENT_POLL_S):
            if os.getppid() != parent:
                gone.set()

    threading.Thread(target=poll, name="parent-watch", daemon=True).start()
    return gone
