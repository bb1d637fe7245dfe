"""``polybot can bridge``: one robot on two buses, Zenoh and CAN, forwarded both ways.

Emulated modules on Zenoh and a real module (or an emulated one) on CAN
form one robot: every robot-bus message on Zenoh goes onto CAN, and every
message from CAN goes onto Zenoh. The bridge learns which modules live on
the CAN side from the sources of the frames it receives, and never sends
those modules' messages back to CAN (its own Zenoh publications come back
to its subscription). Realtime only: lockstep needs every participant's
frames counted (``bus/can/lockstep.py``). A CAN message is stamped on
arrival with the bridge's sense of sim time, which follows the stamps of
the Zenoh side's messages.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter

from google.protobuf.message import DecodeError

from bus.backends.can import CanTransport
from bus.can.clock import FollowingClock
from bus.catalogue import ROOT, topic_of_key
from bus.transport import Transport

log = logging.getLogger("polybot.bridge")


class Bridge:
    """Forwards the robot bus of ``robot`` between ``zenoh`` and ``can``."""

    def __init__(self, zenoh: Transport, can: CanTransport, robot: str,
                 clock: FollowingClock) -> None:
        self.zenoh, self.can, self.clock = zenoh, can, clock
        self.can_sources: set[int] = set()
        self.counts: Counter[str] = Counter()
        self._lock = threading.Lock()
        bus = f"{ROOT}/{robot}/bus/**"
        zenoh.subscribe(bus, self._from_zenoh)
        can.subscribe(bus, self._from_can)

    def _header(self, key: str, payload: bytes):
        topic = topic_of_key(key)
        if topic is None or topic.can is None:
            return None
        try:
            return topic.message.FromString(payload).header
        except DecodeError:
            return None

    def _from_zenoh(self, key: str, payload: bytes) -> None:
        header = self._header(key, payload)
        if header is None:
            self.counts["undecodable_from_zenoh"] += 1
            return
        self.clock.mark(header.stamp_ns)
        with self._lock:
            echoed = header.src in self.can_sources
        if echoed:
            return
        self.can.publish(key, payload)
        self.counts["to_can"] += 1

    def _from_can(self, key: str, payload: bytes) -> None:
        header = self._header(key, payload)
        if header is None:
            return
        with self._lock:
            if header.src not in self.can_sources:
                log.info("module %d is on the CAN side", header.src)
            self.can_sources.add(header.src)
        self.zenoh.publish(key, payload)
        self.counts["to_zenoh"] += 1
