"""Zenoh configuration that stays on loopback unless a user asks for more.

Zenoh's own defaults scout by multicast and listen on every interface. Every
config built here turns multicast (and gossip) scouting off, lists endpoints
explicitly and binds to 127.0.0.1; a user who wants more passes a config file
or explicit endpoints.
"""

from __future__ import annotations

import json
import socket
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from bus.errors import TransportError

if TYPE_CHECKING:
    import zenoh

LOOPBACK = "127.0.0.1"
MODES = ("peer", "client", "router")


def free_port(host: str = LOOPBACK) -> int:
    """A TCP port free on ``host`` right now, so that runs can go side by side."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def reserve_port(host: str = LOOPBACK) -> socket.socket:
    """A free TCP port on ``host``, held until the socket is closed.

    The socket is bound, not listening, with SO_REUSEPORT: nobody else can bind the port,
    nor does the kernel hand it out, while a server that sets SO_REUSEPORT too
    (``bus/can/server.py``) can. A child told the port gets it however long it takes to
    start. Close the socket once the server listens.
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.bind((host, 0))
    return sock


def loopback_endpoint(port: int) -> str:
    return f"tcp/{LOOPBACK}:{port}"


@dataclass(frozen=True)
class TlsFiles:
    """Mutual TLS: the CA every peer must be signed by, and this identity's certificate and key.

    A router listens and connects with them; a client connects with them.
    Zenoh's access control then knows each link by its certificate's
    common name (``deploy/hosts/access.py``).
    """

    ca: str
    cert: str
    key: str

    def config(self, mode: str) -> dict[str, object]:
        tls: dict[str, object] = {"root_ca_certificate": self.ca, "enable_mtls": True,
                                  "connect_certificate": self.cert,
                                  "connect_private_key": self.key,
                                  "verify_name_on_connect": True}
        if mode == "router":
            tls.update(listen_certificate=self.cert, listen_private_key=self.key)
        return tls


@dataclass(frozen=True)
class ZenohSettings:
    """What a process needs to join a polybot Zenoh network."""

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    extra: dict[str, object] = field(default_factory=dict)
    tls: TlsFiles | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise TransportError(f"zenoh mode {self.mode!r} is not one of {', '.join(MODES)}")
        plain = [ep for ep in (*self.connect, *self.listen) if not ep.startswith("tls/")]
        if self.tls is not None and plain:
            raise TransportError(f"endpoint {plain[0]} is not tls/ but this identity uses mutual "
                                 "TLS; write it as tls/HOST:PORT")

    def to_args(self) -> list[str]:
        """Command-line arguments a child process passes back to :func:`settings_from_args`."""
        args = ["--zenoh-mode", self.mode]
        for ep in self.connect:
            args += ["--zenoh-connect", ep]
        for ep in self.listen:
            args += ["--zenoh-listen", ep]
        if self.config_file:
            args += ["--zenoh-config", self.config_file]
        if self.tls is not None:
            args += ["--zenoh-tls-ca", self.tls.ca, "--zenoh-tls-cert", self.tls.cert,
                     "--zenoh-tls-key", self.tls.key]
        return args


def build_config(settings: ZenohSettings) -> zenoh.Config:
    """A ``zenoh.Config`` for ``settings``: no multicast scouting, explicit endpoints."""
    import zenoh

    if settings.config_file:
        try:
            config = zenoh.Config.from_file(settings.config_file)
        except Exception as err:  # zenoh raises its own ZError with a long text
            raise TransportError(
                f"{settings.config_file}: not a valid Zenoh config ({str(err).splitlines()[0]}); "
                "fix the file or leave out --zenoh-config"
            ) from None
    else:
        config = zenoh.Config()
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("scouting/gossip/enabled", "false")
        config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    config.insert_json5("mode", json.dumps(settings.mode))
    if settings.connect:
        config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    if settings.listen and settings.config_file:
        config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    if settings.tls is not None:
        config.insert_json5("transport/link/tls", json.dumps(settings.tls.config(settings.mode)))
        # Only TLS links: a plain TCP connection to a secured router is refused outright.
        config.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    for key, value in settings.extra.items():
        config.insert_json5(key, json.dumps(value))
    return config
