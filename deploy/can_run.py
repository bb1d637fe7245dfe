"""The robot bus on CAN in a run: which bus, its python-can-remote server, the summary.

``--transport can`` puts the robot bus of every process on one CAN bus.
With no interface given (and none in python-can's configuration) the
launcher starts a python-can-remote server on 127.0.0.1 at a free port as a
child of the run (``bus/can/server.py``: python-can's ``virtual`` bus
behind it, or the ``emulated`` one for ``--can-interface emulated``), and
every process connects to it as interface ``remote``. A real interface
(``socketcan can0``, ``pcan`` ...) is opened by every process itself.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from bus.can.load import CanReport
from bus.can.server import remote_channel
from bus.can.settings import CanSettings, configured
from bus.errors import RunError, TransportError
from bus.zenoh_config import LOOPBACK, reserve_port
from deploy.processes import ProcessSpec

SERVER_START_S = 10.0
IN_PROCESS = ("virtual",)           # python-can interfaces that cannot cross processes
SERVED = ("emulated",)              # interfaces the launcher serves through python-can-remote


@dataclass(frozen=True)
class CanPlan:
    """What every process opens, and which server (if any) the launcher must start first."""

    settings: CanSettings
    server_interface: str | None = None


def plan_bus(requested: CanSettings, multiprocess: bool) -> CanPlan:
    """Decide the bus of a run from the flags and python-can's configuration."""
    if requested.interface is None:
        found = configured()
        if found is not None:
            channel = requested.channel if requested.channel is not None else found.channel
            return CanPlan(replace(requested, interface=found.interface, channel=channel))
        if not multiprocess:
            return CanPlan(replace(requested, interface="virtual"))
        return CanPlan(requested, "virtual")
    if multiprocess and requested.interface in IN_PROCESS:
        raise TransportError(f"CAN interface {requested.interface!r} lives inside one process; "
                             "use --transport local for it, or leave --can-interface out and "
                             "the run starts a python-can-remote server")
    if multiprocess and requested.interface in SERVED:
        return CanPlan(requested, requested.interface)
    return CanPlan(requested)


def wait_listening(port: int, alive: Callable[[], bool]) -> None:
    """Wait until the run's python-can-remote server accepts connections on ``port``."""
    deadline = time.monotonic() + SERVER_START_S
    while True:
        try:
            with socket.create_connection((LOOPBACK, port), timeout=0.2):
                return
        except OSError:
            if not alive():
                raise RunError("the python-can-remote server exited at start (see "
                               "logs/can-server.log)") from None
            if time.monotonic() > deadline:
                raise RunError(f"the python-can-remote server did not listen on port {port} "
                               f"within {SERVER_START_S:.0f} s") from None
            time.sleep(0.05)


def server_spec(plan: CanPlan, robot: str
                ) -> tuple[ProcessSpec, CanSettings, socket.socket]:
    """The run's python-can-remote server, the settings every process reaches it by, and its
    port, held (close it once the server listens): a port only probed as free could be
    taken by another process (a router of a run beside this one, say) while the server
    starts, and then answer in its place."""
    assert plan.server_interface is not None
    held = reserve_port()
    port = held.getsockname()[1]
    spec = ProcessSpec("can-server", robot, args=(
        "--port", str(port), "--interface", plan.server_interface,
        "--bitrate", str(plan.settings.bitrate)))
    return spec, replace(plan.settings, interface="remote", channel=remote_channel(port)), held


def with_can(specs: list[ProcessSpec], settings: CanSettings, mode: str,
             can_modules: tuple[int, ...]) -> list[ProcessSpec]:
    """The run's processes with the robot bus on CAN: every module and the recorder, or
    (``can_modules``, bridged) just those modules; the physics server counts frames."""
    args = tuple(settings.to_args())
    out = []
    for spec in specs:
        on_can = (spec.module_id in can_modules if can_modules
                  else spec.role in ("module", "recorder"))
        if on_can:
            spec = replace(spec, robot_bus=args)
        elif spec.role == "physics" and not can_modules:
            spec = replace(spec, can_ticks=mode == "lockstep")
        out.append(spec)
    return out


def bridge_spec(robot: str, settings: CanSettings) -> ProcessSpec:
    return ProcessSpec("bridge", robot, robot_bus=tuple(settings.to_args()))


def can_summary(plan: CanPlan, settings: CanSettings, bus: CanReport,
                reports: list[CanReport], sim_time_s: float) -> dict[str, Any]:
    """``summary.json``'s ``can``: the bus as the supervisor saw it, every controller's faults."""
    everyone = [bus, *reports]

    def total(counter: str) -> int:
        return sum(r.counters.get(counter, 0) for r in everyone)

    return {
        "interface": settings.interface, "channel": settings.channel,
        "server": plan.server_interface, "requested_interface": plan.settings.interface,
        "bitrate": settings.bitrate, "fd": settings.fd, "data_bitrate": settings.data_bitrate,
        "mode": bus.mode,
        **bus.load,
        "error_frames": total("error_frames"),
        "bus_off": [r.participant for r in everyone if r.counters.get("bus_off", 0)],
        "send_errors": total("send_errors"),
        "frames_missing": total("frames_missing"),
        "dropped": {r.participant: r.dropped for r in everyone if r.dropped},
        "values_saturated": sum(r.values_saturated for r in everyone),
        "participants": [{"participant": r.participant, **r.counters} for r in everyone],
        "sim_time_s": sim_time_s,
    }


def read_reports(folder: Path) -> list[CanReport]:
    """The reports the children wrote at exit (a killed child leaves none)."""
    return [CanReport.from_json(p.read_text()) for p in sorted(folder.glob("*.json"))]
