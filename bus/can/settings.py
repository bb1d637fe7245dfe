"""Which CAN bus a process opens: any python-can interface, chosen by configuration.

``--can-interface``, ``--can-channel``, ``--can-bitrate`` and ``--can-fd``
pick the bus; without ``--can-interface`` python-can's own configuration
(``~/.canrc``, ``can.ini``, ``CAN_INTERFACE`` / ``CAN_CHANNEL`` /
``CAN_BITRATE``) decides. ``socketcan can0``, ``pcan``, ``kvaser``,
``gs_usb``, ``slcan``, python-can-remote's ``remote`` and this project's
``emulated`` bus are all reached this way, with no code change.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from bus.errors import TransportError

if TYPE_CHECKING:
    import can

DEFAULT_BITRATE = 1_000_000
FORBIDDEN = {"udp_multicast": "it sends to a multicast group that leaves loopback; use "
                              "python-can-remote on 127.0.0.1 (the launcher starts one)"}


@dataclass(frozen=True)
class CanSettings:
    """What one process needs to open its CAN bus."""

    interface: str | None = None      # None: python-can's config file and environment
    channel: str | None = None
    bitrate: int = DEFAULT_BITRATE
    fd: bool = False
    data_bitrate: int | None = None   # CAN FD with a bit rate switch

    def __post_init__(self) -> None:
        if self.interface is not None:
            check_interface(self.interface)
        if self.bitrate <= 0 or (self.data_bitrate is not None and self.data_bitrate <= 0):
            raise TransportError(f"CAN bit rate {self.bitrate} / {self.data_bitrate} must be "
                                 "positive; pass e.g. --can-bitrate 1000000")

    def resolved(self) -> CanSettings:
        """These settings with python-can's configuration filled in where they leave a gap."""
        if self.interface is not None:
            return self
        found = configured()
        if found is None:
            raise TransportError("no CAN interface given and python-can has none configured; "
                                 "pass --can-interface (e.g. socketcan) and --can-channel, or "
                                 "set CAN_INTERFACE / ~/.canrc")
        return replace(self, interface=found.interface,
                       channel=self.channel if self.channel is not None else found.channel)

    def bus_kwargs(self) -> dict[str, Any]:
        kwargs: dict[str, Any] = {"interface": self.interface, "bitrate": self.bitrate}
        if self.channel is not None:
            kwargs["channel"] = self.channel
        if self.fd:
            kwargs["fd"] = True
            if self.data_bitrate:
                kwargs["data_bitrate"] = self.data_bitrate
        return kwargs

    def to_args(self) -> list[str]:
        """Command-line arguments a child passes back to :func:`settings_from_args`."""
        args = ["--can-bitrate", str(self.bitrate)]
        if self.interface is not None:
            args += ["--can-interface", self.interface]
        if self.channel is not None:
            args += ["--can-channel", self.channel]
        if self.fd:
            args.append("--can-fd")
        if self.data_bitrate:
            args += ["--can-data-bitrate", str(self.data_bitrate)]
        return args

    def describe(self) -> str:
        fd = ", CAN FD" if self.fd else ""
        return f"{self.interface} {self.channel or '(default channel)'} at {self.bitrate} bit/s{fd}"


def valid_interfaces() -> list[str]:
    import can

    return sorted(set(can.VALID_INTERFACES) - set(FORBIDDEN))


def check_interface(name: str) -> None:
    if name in FORBIDDEN:
        raise TransportError(f"CAN interface {name!r} is not allowed: {FORBIDDEN[name]}")
    if name not in valid_interfaces():
        raise TransportError(f"unknown CAN interface {name!r}; python-can knows: "
                             f"{', '.join(valid_interfaces())}")


def configured() -> CanSettings | None:
    """The interface python-can's config file or environment names, if any."""
    import can

    try:
        config = can.util.load_config()
    except (can.CanInterfaceNotImplementedError, ValueError, TypeError):
        return None
    interface = config.get("interface")
    if not interface:
        return None
    check_interface(interface)
    channel = config.get("channel")
    return CanSettings(interface, None if channel is None else str(channel))


def add_can_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("CAN (the robot bus, --transport can)")
    g.add_argument("--can-interface", default=None, metavar="NAME",
                   help="a python-can interface: socketcan, pcan, kvaser, gs_usb, slcan, remote, "
                        "virtual, emulated ... (default: python-can's config, else a "
                        "python-can-remote server the launcher starts on 127.0.0.1)")
    g.add_argument("--can-channel", default=None, metavar="CHANNEL",
                   help="e.g. can0 for socketcan, ws://127.0.0.1:PORT/ for remote")
    g.add_argument("--can-bitrate", type=int, default=DEFAULT_BITRATE, metavar="BIT/S",
                   help="nominal bit rate (default 1000000); bus load is reported against it")
    g.add_argument("--can-fd", action="store_true",
                   help="CAN FD frames (64 data bytes: an IR sample set in one frame)")
    g.add_argument("--can-data-bitrate", type=int, default=None, metavar="BIT/S",
                   help="CAN FD data-phase bit rate (a bit rate switch); default: none")


def settings_from_args(args: argparse.Namespace) -> CanSettings:
    return CanSettings(args.can_interface, args.can_channel, args.can_bitrate, args.can_fd,
                       args.can_data_bitrate)


def open_bus(settings: CanSettings) -> can.BusABC:
    """Open the bus, or raise :class:`TransportError` in one line saying what to check."""
    import can

    settings = settings.resolved()
    try:
        return can.Bus(**settings.bus_kwargs())
    except can.CanInterfaceNotImplementedError as err:
        raise TransportError(f"CAN interface {settings.interface!r} cannot be used here "
                             f"({_first_line(err)}); install its driver or pick another of: "
                             f"{', '.join(valid_interfaces())}") from None
    except (can.CanError, OSError, ValueError, TypeError, ImportError) as err:
        raise TransportError(f"could not open CAN channel {settings.channel!r} on "
                             f"{settings.interface} ({_first_line(err)}); check that the channel "
                             "exists and is up (docs/can.md)") from None


def _first_line(err: BaseException) -> str:
    text = str(err).strip() or type(err).__name__
    return text.splitlines()[0]
