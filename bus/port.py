"""A module's port on the robot bus: send now, receive once per tick.

Like a CAN controller's receive FIFO read at the top of each control cycle,
received messages wait in the port until the firmware's next tick. In
lockstep a tick only takes messages stamped before it, sorted by (stamp,
sender, sequence), so what the firmware sees does not depend on when the
operating system happened to deliver them. Over CAN every frame's stamp is
its own start of frame on the bus (``bus/can/lockstep.py``), so that sort
is the bus's arbitration order.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from google.protobuf.message import Message

from bus.catalogue import Topic
from bus.node import Node

FUTURE_NS = 1_000_000_000   # lockstep: a message stamped this far past now is not a peer's


class RobotBusPort:
    """A module's port on the robot bus (see the module doc)."""

    def __init__(self, node: Node, lockstep: bool,
                 rx_stamp: Callable[[int], int] | None = None) -> None:
        self.node = node
        self.lockstep = lockstep
        self._rx_stamp = rx_stamp or (lambda bus_ns: bus_ns)
        self._listening: set[tuple[str, str | None]] = set()
        self._pending: list[tuple[int, int, int, Topic, Message]] = []
        self._lock = threading.Lock()   # a CAN backend in realtime delivers on its own thread

    def listen(self, topic: Topic, keyexpr: str | None = None) -> None:
        """Start receiving ``topic`` (narrowed to ``keyexpr``) into this port; once per pair."""
        if (topic.name, keyexpr) in self._listening:
            return
        self._listening.add((topic.name, keyexpr))
        self.node.subscribe(topic, lambda msg, key: self._deliver(topic, msg), keyexpr)

    def _deliver(self, topic: Topic, msg: Message) -> None:
        h = msg.header
        with self._lock:
            self._pending.append((h.stamp_ns, h.src, h.seq, topic, msg))

    def receive(self, now_ns: int) -> list[tuple[Topic, Message]]:
        """Messages for this tick, in a deterministic order.

        In lockstep every sender is within a tick of this one, so a message
        stamped more than :data:`FUTURE_NS` ahead is forged or broken: it
        would wait here for ever (a flood of them, grow without bound).
        """
        future: list[tuple[int, int, int, Topic, Message]] = []
        with self._lock:
            if not self._pending:
                return []       # most ticks of most modules: nothing came
            if self.lockstep:
                ready = [p for p in self._pending if p[0] < now_ns]
                future = [p for p in self._pending if p[0] > now_ns + FUTURE_NS]
                self._pending = [p for p in self._pending if now_ns <= p[0] <= now_ns + FUTURE_NS]
            else:
                ready, self._pending = self._pending, []
        for stamp, src, _, topic, _ in future:
            self.refuse(topic, f"future stamp {stamp / 1e9:.3f} s from module {src} at "
                        f"{now_ns / 1e9:.3f} s")
        ready.sort(key=lambda p: (p[0], p[1], p[3].name, p[2]))
        return [(p[3], p[4]) for p in ready]

    def rx_local_ns(self, msg: Message) -> int:
        """When the frame was on the bus, by this module's clock (the controller's rx stamp)."""
        return self._rx_stamp(msg.header.stamp_ns)

    def send(self, topic: Topic, msg: Message, **ids: int | str) -> None:
        self.node.publish(topic, msg, **ids)

    def refuse(self, topic: Topic, reason: str) -> None:
        """Count a well-formed message the firmware will not act on."""
        self.node.drop(topic.name, reason)
