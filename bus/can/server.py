"""``python -m bus.can.server``: a python-can-remote server on 127.0.0.1 for one run.

Several processes on one machine without SocketCAN share a bus through it:
each client's ``can.Bus(interface="remote", channel="ws://127.0.0.1:PORT/")``
becomes a bus of the server's own interface (``virtual`` by default, or
``emulated`` for bit timing and arbitration) on one channel. It listens on
loopback only and says ``listening on ws://...`` once it accepts clients. It binds
with SO_REUSEPORT, so that whoever starts it can hold the port until then
(``bus.zenoh_config.reserve_port``): no other process takes it meanwhile.
The server relays frames in the order it gets them.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from bus.zenoh_config import LOOPBACK


def remote_channel(port: int) -> str:
    return f"ws://{LOOPBACK}:{port}/"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="polybot-can-server", description=__doc__)
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--interface", choices=("virtual", "emulated"), default="virtual")
    parser.add_argument("--channel", default="polybot")
    parser.add_argument("--bitrate", type=int, default=1_000_000)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s")
    from can_remote import RemoteServer

    config = {"interface": args.interface, "channel": args.channel}
    if args.interface == "emulated":
        config["bitrate"] = args.bitrate
    class HeldPortServer(RemoteServer):   # binds the port its launcher holds for it
        allow_reuse_port = True

    server = HeldPortServer(LOOPBACK, args.port, **config)
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()
        threading.Thread(target=server.shutdown, daemon=True).start()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    print(f"listening on {remote_channel(args.port)} ({args.interface} {args.channel})",
          flush=True)
    try:
        server.serve_forever(poll_interval=0.1)
    finally:
        server.server_close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
