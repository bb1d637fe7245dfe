"""The robot bus on CAN, everything else beside it: one transport that routes by plane.

Keys under ``polybot/<robot>/bus/`` (and the raw ``can/frames``) go to the
CAN backend; the hardware plane, sim control, truth and liveliness go to
the transport beside it (Zenoh or ``local``). So ``bus.node.Node`` and
every component run unchanged over CAN. In lockstep it also feeds the
physics server's ``CanTick`` (sim plane) to the CAN backend, before the
tick's ``Sense`` that follows it on the same link (``bus/can/lockstep.py``).
"""

from __future__ import annotations

from collections.abc import Callable

from bus.backends.can import CanTransport
from bus.can.settings import CanSettings
from bus.catalogue import CAN_TICK, ROOT
from bus.decoding import decode
from bus.errors import MalformedMessage
from bus.transport import Handle, SampleCallback, TokenCallback, Transport, keyexprs_intersect

CAN_PLANES = ("bus", "can")


class _Both(Handle):
    def __init__(self, *handles: Handle) -> None:
        self.handles = handles

    def undeclare(self) -> None:
        for handle in self.handles:
            handle.undeclare()


class RobotBusOnCan(Transport):
    """``inner`` for every plane but the robot bus, which goes on ``can``."""

    backend = "can"

    def __init__(self, inner: Transport, can: CanTransport) -> None:
        self.inner, self.can = inner, can
        self._prefixes = tuple(f"{ROOT}/{can.robot}/{plane}/" for plane in CAN_PLANES)
        self._closed = False
        if can.lockstep:
            inner.subscribe(CAN_TICK.key(can.robot), self._on_tick)

    def _on_tick(self, key: str, payload: bytes) -> None:
        try:
            tick = decode(CAN_TICK, payload)
        except MalformedMessage as err:
            self.can.drop(err.topic, err.reason)
            return
        self.can.on_tick(tick)

    def _on_can(self, key: str) -> bool:
        return key.startswith(self._prefixes)

    def publish(self, key: str, payload: bytes) -> None:
        (self.can if self._on_can(key) else self.inner).publish(key, payload)

    def subscribe(self, keyexpr: str, callback: SampleCallback) -> Handle:
        return self._subscribe(keyexpr, callback, self.inner.subscribe)

    def subscribe_others(self, keyexpr: str, callback: SampleCallback) -> Handle:
        """Others' publications on the inner transport; on CAN, own frames too (delivered
        locally: they are not verbatim, so nobody recognises them by their bytes)."""
        return self._subscribe(keyexpr, callback, self.inner.subscribe_others)

    def _subscribe(self, keyexpr: str, callback: SampleCallback,
                   inner: Callable[[str, SampleCallback], Handle]) -> Handle:
        can_side = any(keyexprs_intersect(keyexpr, p + "**") for p in self._prefixes)
        chunks = keyexpr.split("/")
        only_can = len(chunks) > 2 and chunks[2] in CAN_PLANES and "**" not in chunks[:3]
        handles = []
        if can_side:
            handles.append(self.can.subscribe(keyexpr, callback))
        if not only_can:
            handles.append(inner(keyexpr, callback))
        return _Both(*handles)

    def declare_token(self, key: str) -> Handle:
        return self.inner.declare_token(key)

    def watch_tokens(self, keyexpr: str, callback: TokenCallback) -> Handle:
        return self.inner.watch_tokens(keyexpr, callback)

    def verbatim(self, key: str) -> bool:
        return not self._on_can(key) and self.inner.verbatim(key)

    def frames_sent(self) -> int:
        return self.can.frames_sent()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.inner.close()      # no more CanTicks, then the controller
        self.can.close()


def robot_bus_on_can(inner: Transport, robot: str, settings: CanSettings, *, lockstep: bool,
                     name: str, clock: Callable[[], int] | None = None) -> RobotBusOnCan:
    """``inner`` with the robot bus of ``robot`` moved onto a CAN bus opened from ``settings``."""
    try:
        can = CanTransport(robot, settings, lockstep=lockstep, clock=clock, name=name)
    except BaseException:
        inner.close()
        raise
    return RobotBusOnCan(inner, can)
