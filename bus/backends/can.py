"""The CAN backend: robot-bus messages as frames on any python-can ``can.Bus``.

It carries only catalogue topics of the robot bus (``polybot/<robot>/bus/...``),
packed by their :class:`~bus.catalogue.CanLayout` (``bus/can/codec.py``);
everything else stays on another transport (``bus/can/routing.py``). The
header's stamp is not sent: the receiver stamps each message, in
``realtime`` on arrival with its ``clock`` and in ``lockstep`` with its
start of frame on the modelled bus (``bus/can/lockstep.py``). Source and
destination travel in the identifier (``bus/can/identifier.py``).

Semantics against ``bus/transport.py``: publish is reliable per sender (a
send that fails is counted, as on a real controller); subscriptions see
their own publications (a CAN controller never receives its own frames,
so they are delivered locally, in bus order); callbacks run on the receive
thread (realtime) or on the thread that delivers the ``CanTick``
(lockstep); deliveries go through one FIFO, so a publication from inside a
callback lands after what caused it. No liveliness tokens: they are not
the robot's bus.

A frame that cannot be placed (unknown identifier, wrong length,
out-of-range value) is counted and dropped (:attr:`CanTransport.dropped`),
logged once per kind; error frames and a controller in bus-off are counted
too. Every frame seen (own and received) also goes to subscribers of
``polybot/<robot>/can/frames`` as a raw ``CanFrame``, for the recorder.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable

import can
from google.protobuf.message import DecodeError

from bus.can.bits import frame_bits
from bus.can.codec import Decoded, FrameDecoder, FrameEncoder, topic_of_code
from bus.can.identifier import FrameId
from bus.can.load import CanReport, LoadMeter
from bus.can.lockstep import LockstepRelease, RawFrame
from bus.can.settings import CanSettings, open_bus
from bus.catalogue import CAN_FRAME, SCHEMA_VERSION, Plane, Topic, topic_of_key
from bus.errors import MalformedMessage, TransportError
from bus.proto import polybot_pb2 as pb
from bus.transport import (DeliveryFifo, Handle, SampleCallback, TokenCallback, Transport,
                           keyexpr_matches)

log = logging.getLogger("polybot.can")

RECV_POLL_S = 0.1
TICK_WAIT_S = 10.0     # lockstep: how long a CanTick waits for the frames it counts


class _Sub(Handle):
    def __init__(self, owner: CanTransport, keyexpr: str, callback: SampleCallback) -> None:
        self.owner, self.keyexpr, self.callback = owner, keyexpr, callback

    def undeclare(self) -> None:
        self.owner._unsubscribe(self)


class CanTransport(Transport):
    """One participant's CAN controller on the robot bus."""

    backend = "can"

    def __init__(self, robot: str, settings: CanSettings | None = None, *,
                 lockstep: bool = False, clock: Callable[[], int] | None = None,
                 bus: can.BusABC | None = None, name: str = "can",
                 self_delivery: bool = True) -> None:
        self.robot, self.name, self.lockstep = robot, name, lockstep
        self.self_delivery = self_delivery   # False: a bridge, which must not hear itself
        self.settings = settings or CanSettings(interface="virtual", channel="polybot")
        self.clock = clock or time.monotonic_ns
        self._bus = bus if bus is not None else open_bus(self.settings)
        self._encoder = FrameEncoder(self.settings.fd)
        self._decoder = FrameDecoder()
        self._release = LockstepRelease(self.settings.bitrate, self.settings.data_bitrate)
        self.load = LoadMeter(self.settings.bitrate, self.settings.data_bitrate)
        self.counters: Counter[str] = Counter()
        self.dropped: Counter[tuple[str, str]] = Counter()
        self._subs: list[_Sub] = []
        self._routes: dict[str, list[_Sub]] = {}
        self._lock = threading.RLock()
        self._post = DeliveryFifo().post
        self._sent = 0
        self._closed = False
        self._raw_key = CAN_FRAME.key(robot)
        self._thread: threading.Thread | None = None
        if not lockstep:
            self._thread = threading.Thread(target=self._receive_loop, name=f"{name}-rx",
                                            daemon=True)
            self._thread.start()

    # -- sending ------------------------------------------------------------
    def publish(self, key: str, payload: bytes) -> None:
        self._check_open()
        topic = topic_of_key(key)
        if topic is None or topic.plane is not Plane.BUS or topic.can is None:
            raise TransportError(f"{key}: only robot-bus topics of the catalogue travel on CAN; "
                                 "send the other planes over zenoh or local (bus/can/routing.py)")
        try:
            msg = topic.message.FromString(payload)
        except DecodeError as err:
            raise TransportError(f"{key}: not a {topic.schema_name} ({err})") from None
        sender = topic.sender_of(key)
        if sender is not None and sender != msg.header.src:
            raise TransportError(f"{key}: the key names sender {sender}, the header "
                                 f"{msg.header.src}; on CAN the identifier carries one source")
        for frame in self._encoder.encode(topic, msg):
            out = can.Message(arbitration_id=frame.arbitration_id, is_extended_id=True,
                              data=frame.data, is_fd=frame.fd,
                              bitrate_switch=frame.fd and bool(self.settings.data_bitrate))
            try:
                self._bus.send(out, timeout=1.0)
            except can.CanError as err:
                self._send_failed(err)
                continue
            self._sent += 1
            self.counters["frames_sent"] += 1
            self._accept(frame.arbitration_id, frame.data, frame.fd, rx=False)

    def verbatim(self, key: str) -> bool:
        return False    # each message is rebuilt from its frames

    def frames_sent(self) -> int:
        return self._sent

    def _send_failed(self, err: can.CanError) -> None:
        self.counters["send_errors"] += 1
        try:
            off = self._bus.state == can.BusState.ERROR
        except (NotImplementedError, AttributeError):
            off = False
        if off:
            self.counters["bus_off"] += 1
        if self.counters["send_errors"] == 1:
            log.warning("%s: a CAN send failed (%s)%s; further failures are counted", self.name,
                        err, ", the controller is bus-off" if off else "")

    # -- receiving ----------------------------------------------------------
    def _receive_loop(self) -> None:
        while not self._closed:
            self._receive_one(RECV_POLL_S)

    def _receive_one(self, timeout: float) -> bool:
        """Take one frame off the bus (or time out); False when the interface failed."""
        try:
            msg = self._bus.recv(timeout=timeout)
        except Exception as err:    # interfaces raise their own kinds (a closed websocket)
            if self._closed:
                return False
            self.counters["receive_errors"] += 1
            if self.counters["receive_errors"] == 1:
                log.warning("%s: CAN receive failed (%s); further failures are counted",
                            self.name, str(err).splitlines()[0] if str(err) else type(err))
            time.sleep(RECV_POLL_S)
            return False
        if msg is not None:
            self._on_bus_message(msg)
        return True

    def _on_bus_message(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.counters["error_frames"] += 1
            return
        if not msg.is_rx:           # an interface echoing our own transmission
            return
        if msg.is_remote_frame or not msg.is_extended_id:
            self.drop("can", f"unknown identifier 0x{msg.arbitration_id:X} "
                      f"({'remote frame' if msg.is_remote_frame else '11-bit'})")
            return
        self.counters["frames_received"] += 1
        self._accept(msg.arbitration_id, bytes(msg.data), bool(msg.is_fd), rx=True)

    def _accept(self, arbitration_id: int, data: bytes, fd: bool, rx: bool) -> None:
        fid = FrameId.unpack(arbitration_id)
        frame = RawFrame(arbitration_id, data, fd, fid.src if fid else -1, rx,
                         frame_bits(arbitration_id, data, fd, bitrate_switch=fd and bool(
                             self.settings.data_bitrate)))
        if not self.lockstep:
            self._post(lambda: self._deliver_frame(frame, self.clock(), 0))
        elif fid is None:
            self._post(lambda: self._deliver_frame(frame, 0, 0))   # counted and dropped there
        else:
            with self._lock:
                self._release.hold(frame)

    def on_tick(self, tick: pb.CanTick) -> None:
        """Lockstep: wait for the frames ``tick`` counts, then hand on what the bus delivered."""
        deadline = time.monotonic() + TICK_WAIT_S
        while True:
            with self._lock:
                missing = self._release.still_missing(tick)
            if not missing or self._closed:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                log.error("%s: %d frames counted for tick %d never came; going on without them",
                          self.name, missing, tick.tick)
                break
            self._receive_one(min(left, RECV_POLL_S))
        with self._lock:
            done = self._release.release(tick)
            self.counters["frames_missing"] = self._release.missing
        for t in done:
            self._post(lambda t=t: self._deliver_frame(t.item, t.sof_ns, t.latency_ns))

    def _deliver_frame(self, frame: RawFrame, stamp_ns: int, latency_ns: int) -> None:
        fid = FrameId.unpack(frame.arbitration_id)
        topic = topic_of_code(fid.code) if fid else None
        self.load.add(stamp_ns, topic.name if topic else "unknown", frame.bits, latency_ns)
        raw_subs = self._route(self._raw_key)
        if raw_subs:
            raw = pb.CanFrame(arbitration_id=frame.arbitration_id, extended=True, fd=frame.fd,
                              bitrate_switch=frame.fd and bool(self.settings.data_bitrate),
                              rx=frame.rx, data=frame.data)
            raw.header.schema, raw.header.stamp_ns = SCHEMA_VERSION, stamp_ns
            raw.header.src = max(frame.src, 0)
            payload = raw.SerializeToString()
            for sub in raw_subs:
                sub.callback(self._raw_key, payload)
        if not frame.rx and not self.self_delivery:
            return
        if topic is not None and fid is not None and not self._route(self._key(topic, fid)):
            self._decoder.skip(frame.arbitration_id)     # nobody listens: no need to decode
            return
        try:
            decoded = self._decoder.feed(frame.arbitration_id, frame.data, frame.fd, stamp_ns)
        except MalformedMessage as err:
            self.drop(err.topic, err.reason)
            return
        if decoded is not None:
            self._deliver(decoded)

    def _key(self, topic: Topic, fid: FrameId) -> str:
        """The key a frame's message travels under: its sender, and a command's target."""
        return topic.key(self.robot, src=fid.src, module=fid.dst)

    def _deliver(self, decoded: Decoded) -> None:
        topic = decoded.topic
        key = topic.key(self.robot, src=decoded.message.header.src, module=decoded.module)
        decoded.message.header.stamp_ns = decoded.stamp_ns
        payload = decoded.message.SerializeToString()
        for sub in self._route(key):
            sub.callback(key, payload)

    def drop(self, topic: str, reason: str) -> None:
        """Count a frame that could not be placed; log the first of each kind."""
        kind = reason.split(" ", 1)[0]
        self.dropped[(topic, kind)] += 1
        if self.dropped[(topic, kind)] == 1:
            log.warning("%s: dropped a %s frame: %s (further ones are counted, not logged)",
                        self.name, topic, reason)

    def _route(self, key: str) -> list[_Sub]:
        with self._lock:
            subs = self._routes.get(key)
            if subs is None:
                subs = [s for s in self._subs if keyexpr_matches(s.keyexpr, key)]
                self._routes[key] = subs
            return subs

    # -- the Transport interface ---------------------------------------------
    def subscribe(self, keyexpr: str, callback: SampleCallback) -> Handle:
        self._check_open()
        sub = _Sub(self, keyexpr, callback)
        with self._lock:
            self._subs.append(sub)
            self._routes.clear()
        return sub

    def _unsubscribe(self, sub: _Sub) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)
                self._routes.clear()

    def declare_token(self, key: str) -> Handle:
        raise TransportError("liveliness tokens do not travel on CAN; declare them on the "
                             "transport beside it (bus/can/routing.py)")

    def watch_tokens(self, keyexpr: str, callback: TokenCallback) -> Handle:
        raise TransportError("liveliness tokens do not travel on CAN; watch them on the "
                             "transport beside it (bus/can/routing.py)")

    def _check_open(self) -> None:
        if self._closed:
            raise TransportError("this CAN transport is closed; open a new one")

    def report(self, duration_ns: int | None = None) -> CanReport:
        """What this participant saw: load, counters, drops (summary.json's ``can``)."""
        return CanReport(self.name, self.settings.interface, self.settings.channel,
                         self.settings.fd, "lockstep" if self.lockstep else "realtime",
                         dict(sorted(self.counters.items())),
                         {f"{t}: {k}": n for (t, k), n in sorted(self.dropped.items())},
                         self._encoder.saturated,
                         self._release.backlog if self.lockstep else 0,
                         self.load.summary(duration_ns))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self._thread.join(timeout=2 * RECV_POLL_S + 1.0)
        with self._lock:
            self._subs.clear()
            self._routes.clear()
        try:
            self._bus.shutdown()
        except Exception as err:        # the far end may be gone already (a stopped server)
            log.info("%s: closing the CAN bus: %s", self.name, err)
            can.BusABC.shutdown(self._bus)   # marked shut down, so it is not retried at exit
