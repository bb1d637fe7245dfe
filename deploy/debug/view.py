"""``polybot view [RUN_DIR | --live --connect ENDPOINT]``: a Foxglove WebSocket server on 127.0.0.1.

Foxglove (the app, or its web page) connects to ``ws://127.0.0.1:PORT`` and
shows the run: every logged channel with its protobuf schema, and the 3-D
scene (``bus.log.scene``: truth and belief as frames and plate boxes, the
phase log). A log plays at its recorded pace times ``--rate``, over and over
until Ctrl-C (``--once``: one pass); ``--live`` joins a running run's Zenoh
router (``polybot run`` prints it) and forwards what it hears, deriving the
scene on the way. The server is foxglove-sdk's; ``docs/foxglove_layout.json``
is a layout for it.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from pathlib import Path
from typing import Any

from bus.catalogue import ROOT, file_descriptor_set, topic_of_key
from bus.decoding import decode
from bus.errors import MalformedMessage, PolybotError
from bus.log.reader import LogMessage
from bus.log.scene import SceneDeriver, protobuf_schema
from bus.recorder import METADATA_NAME, read_polybot_log

DEFAULT_PORT = 8765
DEFAULT_PLATE_M = 0.05


class FoxgloveServer:
    """foxglove-sdk's WebSocket server on 127.0.0.1 with one channel per topic, made on first use."""

    def __init__(self, port: int, name: str = "polybot") -> None:
        import foxglove

        # A client too slow for the stream has messages dropped, each one logged: a viewer
        # can live with that, a terminal (or a pipe nobody reads) cannot.
        logging.getLogger("foxglove").setLevel(logging.ERROR)
        self._fg = foxglove
        self.context = foxglove.Context()
        from foxglove.websocket import Capability

        try:
            self.server = foxglove.start_server(name=name, host="127.0.0.1", port=port,
                                                context=self.context,
                                                capabilities=[Capability.Time])
        except RuntimeError as err:             # foxglove-sdk's FoxgloveError
            raise PolybotError(f"--port {port}: cannot serve on 127.0.0.1 ({err}); pass "
                               "another --port, or --port 0 for any free one") from None
        self._time = -1
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()

    @property
    def port(self) -> int:
        return int(self.server.port)

    def log(self, topic: str, data: bytes, log_time: int, schema: str, schema_encoding: str,
            schema_data: bytes, encoding: str = "protobuf") -> None:
        channel = self._channels.get(topic)
        if channel is None:
            with self._lock:
                channel = self._channels.get(topic)
                if channel is None:
                    fg_schema = (self._fg.Schema(name=schema, encoding=schema_encoding,
                                                 data=schema_data) if schema else None)
                    channel = self._fg.Channel(topic, message_encoding=encoding,
                                               schema=fg_schema, context=self.context)
                    self._channels[topic] = channel
        channel.log(data, log_time=log_time)

    def time(self, ns: int) -> None:
        """Tell the clients the time, at most every 10 ms of it."""
        if ns - self._time >= 10_000_000 or ns < self._time:
            self._time = ns
            self.server.broadcast_time(ns)

    def close(self) -> None:
        self.server.stop()


def serve_log(server: FoxgloveServer, messages: list[LogMessage], rate: float, once: bool,
              stop: threading.Event) -> int:
    """Play ``messages`` at ``rate`` times their pace, looping unless ``once``; messages sent."""
    sent = 0
    while not stop.is_set():
        wall0, sim0 = time.perf_counter(), messages[0].log_time
        for m in messages:
            wait = wall0 + (m.log_time - sim0) / 1e9 / rate - time.perf_counter()
            if wait > 0 and stop.wait(wait):
                break
            server.log(m.topic, m.data, m.log_time, m.schema, m.schema_encoding, m.schema_data,
                       m.encoding or "protobuf")
            server.time(m.log_time)
            sent += 1
        if once:
            break
    return sent


class LiveBridge:
    """Forwards a live run's Zenoh traffic to the server, deriving the 3-D scene on the way."""

    def __init__(self, server: FoxgloveServer, connect: str, plate_m: float) -> None:
        from bus.transport import open_transport
        from bus.zenoh_config import ZenohSettings

        self.server = server
        self.polybot = file_descriptor_set()
        self.derivers: dict[str, SceneDeriver] = {}
        self.derived_schemas: dict[type, Any] = {}
        self.plate_m = plate_m
        self.received = 0
        self.transport = open_transport("zenoh", settings=ZenohSettings(mode="client",
                                                                        connect=(connect,)))
        self.transport.subscribe(f"{ROOT}/**", self._on_sample)

    def _on_sample(self, key: str, payload: bytes) -> None:
        topic = topic_of_key(key)
        if topic is None:
            return
        try:
            msg = decode(topic, payload)
        except MalformedMessage:
            return
        stamp = msg.header.stamp_ns
        self.received += 1
        self.server.log(key, payload, stamp, topic.schema_name, "protobuf", self.polybot)
        robot = key.split("/")[1]
        deriver = self.derivers.get(robot)
        if deriver is None:
            deriver = self.derivers[robot] = SceneDeriver(robot, self.plate_m)
        if topic in SceneDeriver.INPUTS:
            for dkey, dmsg in deriver.derive(topic, msg):
                ref = self.derived_schemas.get(type(dmsg))
                if ref is None:
                    ref = self.derived_schemas[type(dmsg)] = protobuf_schema(type(dmsg))
                self.server.log(dkey, dmsg.SerializeToString(), stamp, ref.name, ref.encoding,
                                ref.data)
        self.server.time(stamp)

    def close(self) -> None:
        self.transport.close()


# -------------------------------------------------------------------- command
def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="a Foxglove WebSocket server on 127.0.0.1 for a run's log "
                       "or a live run (3-D truth and belief, IR, joints, phase log)")
    p.add_argument("run_dir", type=Path, nargs="?", help="a run folder or log.mcap")
    p.add_argument("--live", action="store_true", help="a running run instead of a log")
    p.add_argument("--connect", default=None, metavar="ENDPOINT",
                   help="--live: the run's Zenoh router, as `polybot run` prints it")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="0: any free port")
    p.add_argument("--rate", type=float, default=1.0, help="a log's pace (times recorded)")
    p.add_argument("--once", action="store_true", help="play a log once, then stop")
    p.add_argument("--plate-mm", type=float, default=DEFAULT_PLATE_M * 1e3,
                   help="--live: the plate size of the 3-D boxes")


def run(args: argparse.Namespace) -> int:
    if args.live == (args.run_dir is not None):
        raise PolybotError("pass a run folder or --live (with --connect), not both or neither")
    if args.live and not args.connect:
        raise PolybotError("--live needs --connect ENDPOINT: the run's router, which "
                           "`polybot run` prints (router at tcp/127.0.0.1:PORT)")
    if args.rate <= 0 or not 0 <= args.port <= 65535:
        raise PolybotError(f"--rate {args.rate} must be above 0 and --port {args.port} a port")
    messages: list[LogMessage] = []
    if not args.live:
        reader = read_polybot_log(args.run_dir)
        messages = list(reader.messages())
        if not messages:
            raise PolybotError(f"{reader.path}: holds no message to show")
        name = reader.metadata.get(METADATA_NAME, {}).get("scenario", "polybot")
    else:
        name = "polybot live"
    server = FoxgloveServer(args.port, name)
    stop = threading.Event()
    bridge = None
    try:
        if args.live:                   # joined first: a wrong endpoint says so, and only that
            bridge = LiveBridge(server, args.connect, args.plate_mm / 1e3)
        url = f"ws://127.0.0.1:{server.port}"
        print(f"view: Foxglove WebSocket server at {url} (open it in Foxglove: Open connection, "
              "Foxglove WebSocket; layout: docs/foxglove_layout.json); Ctrl-C stops", flush=True)
        if args.live:
            while True:
                time.sleep(0.5)
        else:
            sent = serve_log(server, messages, args.rate, args.once, stop)
            print(f"view: sent {sent} messages", flush=True)
    except KeyboardInterrupt:
        print("view: stopped", file=sys.stderr)
    finally:
        stop.set()
        if bridge is not None:
            bridge.close()
        server.close()
    return 0
