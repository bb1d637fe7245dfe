"""``emulated``: a python-can interface that behaves like a real bus in time.

python-can's ``virtual`` bus hands a frame over at once, however busy the
bus. This one (registered through python-can's ``can.interface`` entry
point, so ``can.Bus(interface="emulated", channel=..., bitrate=...)`` opens
it) delivers a frame no earlier than its last bit would be on a real bus
at the bit rate, stuffing and interframe space included, and when frames
queue up the lowest identifier goes first (``bus/can/arbitration.py``): a
saturated bus delays frames instead of passing them silently. Every bus
opened on one channel in one process shares the medium; several processes
share it through a python-can-remote server whose interface is
``emulated`` (``python -m bus.can.server --interface emulated``).
"""

from __future__ import annotations

import threading
import time
from typing import Any, ClassVar

import can

from bus.can.arbitration import ArbitratedBus
from bus.can.bits import frame_bits


class _Medium:
    """The wire of one channel: one frame at a time, in arbitration order."""

    def __init__(self, bitrate: int, data_bitrate: int | None) -> None:
        self.bitrate, self.data_bitrate = bitrate, data_bitrate
        self.bus = ArbitratedBus()
        self.nodes: list[EmulatedBus] = []
        self.cond = threading.Condition()
        self.thread = threading.Thread(target=self._run, name="emulated-can", daemon=True)
        self.thread.start()

    def send(self, sender: EmulatedBus, msg: can.Message) -> None:
        bits = frame_bits(msg.arbitration_id, bytes(msg.data), msg.is_fd, msg.is_extended_id,
                          msg.bitrate_switch)
        with self.cond:
            duration = bits.duration_ns(self.bitrate,
                                        self.data_bitrate if msg.bitrate_switch else None)
            self.bus.offer(time.monotonic_ns(), msg.arbitration_id, duration, (sender, msg))
            self.cond.notify_all()

    def _run(self) -> None:
        while True:
            with self.cond:
                while True:
                    when = self.bus.next_event_ns()
                    now = time.monotonic_ns()
                    if when is not None and when <= now:
                        break
                    self.cond.wait(None if when is None else (when - now) / 1e9)
                done = self.bus.run_until(time.monotonic_ns())
                nodes = list(self.nodes)
            for t in done:
                sender, msg = t.item
                for node in nodes:
                    if node is not sender or node.receive_own_messages:
                        node._arrive(msg, t.eof_ns, node is not sender)


class EmulatedBus(can.BusABC):
    """One controller on an emulated bus (timing, arbitration) shared by channel name."""

    _media: ClassVar[dict[Any, _Medium]] = {}
    _lock: ClassVar[threading.Lock] = threading.Lock()

    def __init__(self, channel: Any = "emulated", bitrate: int = 1_000_000,
                 data_bitrate: int | None = None, fd: bool = False,
                 receive_own_messages: bool = False, **kwargs: Any) -> None:
        self.channel_info = f"emulated CAN bus {channel!r} at {bitrate} bit/s"
        self.receive_own_messages = receive_own_messages
        self._rx: list[can.Message] = []
        self._rx_cond = threading.Condition()
        self._open = True
        with self._lock:
            medium = self._media.get(channel)
            if medium is None:
                medium = self._media[channel] = _Medium(int(bitrate), data_bitrate)
            elif medium.bitrate != int(bitrate):
                raise can.CanInitializationError(
                    f"channel {channel!r} runs at {medium.bitrate} bit/s, not {bitrate}")
        self._medium = medium
        with medium.cond:
            medium.nodes.append(self)
        super().__init__(channel=channel, **kwargs)

    def _arrive(self, msg: can.Message, eof_ns: int, rx: bool) -> None:
        copy = can.Message(timestamp=eof_ns / 1e9, arbitration_id=msg.arbitration_id,
                           is_extended_id=msg.is_extended_id, is_fd=msg.is_fd,
                           bitrate_switch=msg.bitrate_switch, data=bytes(msg.data),
                           is_rx=rx, channel=self.channel_info)
        with self._rx_cond:
            self._rx.append(copy)
            self._rx_cond.notify()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("this emulated bus is shut down")
        self._medium.send(self, msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        with self._rx_cond:
            if not self._rx:
                self._rx_cond.wait(timeout)
            if not self._rx:
                return None, False
            return self._rx.pop(0), False

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            with self._medium.cond:
                if self in self._medium.nodes:
                    self._medium.nodes.remove(self)
        super().shutdown()
