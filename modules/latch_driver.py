"""The latch driver of a segment's firmware.

``LATCH_ACTION_OPEN`` heats a face's SMA wires (and keeps them hot);
``LATCH_ACTION_CLOSE`` lets them cool so the return spring closes the latch
(paper III). The driver cuts the current if the wire overheats, and reports
each face's latch on the robot bus when its state changes and every second.
"""

from __future__ import annotations

from google.protobuf.message import Message

from bus.catalogue import LATCH_COMMAND, LATCH_REPORT, Topic
from bus.proto import polybot_pb2 as pb
from modules.fencing import fence_problem
from modules.hardware import LatchHardware, LatchReading
from bus.port import RobotBusPort

SMA_CURRENT_A = 0.25     # the SMA model's nominal current (physics/latch.py, assumed)
OVERHEAT_C = 130.0       # cut the current above this wire temperature (assumed)
REPORT_PERIOD_S = 1.0
OPEN_POSITION = 0.95
CLOSED_POSITION = 0.05


def classify(reading: LatchReading, opening: bool) -> int:
    """What the latch is doing, from its sensors and what the driver asks of it."""
    if reading.engaged:
        return pb.LATCH_LATCHED
    if reading.position >= OPEN_POSITION:
        return pb.LATCH_OPEN if opening else pb.LATCH_CLOSING
    if reading.position <= CLOSED_POSITION and not opening:
        return pb.LATCH_CLOSED_EMPTY
    return pb.LATCH_OPENING if opening else pb.LATCH_CLOSING


class LatchDriver:
    def __init__(self, module_id: int, port: RobotBusPort) -> None:
        self.module_id, self.port = module_id, port
        self.opening = {0: False, 1: False}
        self.epoch = 0
        self.leader: int | None = None
        self._reported: dict[int, int] = {}
        self._last_report = -1e9

    def handle(self, topic: Topic, msg: Message) -> None:
        if topic is not LATCH_COMMAND or msg.target_module != self.module_id:
            return
        problem = fence_problem(msg, self.epoch, self.leader)
        if problem:
            self.port.refuse(topic, problem)
            return
        if msg.face > 1 or msg.action not in (pb.LATCH_ACTION_OPEN, pb.LATCH_ACTION_CLOSE):
            self.port.refuse(topic, f"bad latch command: face {msg.face}, action {msg.action}")
            return
        self.epoch = msg.epoch
        self.opening[msg.face] = msg.action == pb.LATCH_ACTION_OPEN

    def tick(self, now: float, hw: LatchHardware) -> None:
        due = now - self._last_report >= REPORT_PERIOD_S
        for face in (0, 1):     # driving sends nothing: each face's report can follow its drive
            reading = hw.read(face)
            opening = self.opening[face]
            hot = reading.temperature_c >= OVERHEAT_C
            hw.drive(face, SMA_CURRENT_A if opening and not hot else 0.0)
            state = classify(reading, opening)
            if due or self._reported.get(face) != state:
                self.port.send(LATCH_REPORT, pb.LatchReport(
                    face=face, state=state, engaged=reading.engaged,
                    temperature_c=reading.temperature_c), module=self.module_id)
                self._reported[face] = state
        if due:
            self._last_report = now
