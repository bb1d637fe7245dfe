"""Face-to-face IR messages (G3): learn which face of which module touches which.

Every ``HELLO_PERIOD_S`` each face sends its module id and face id on its
emitter 0. A face that hears such a message knows its peer; which of its
four detectors heard emitter 0 best gives the mating orientation (the G3
emitter-detector pairs sit at the four edge centres, paper IV-B). It reports
each contact it hears once on the robot bus, and again when it changes.
"""

from __future__ import annotations

from bus.catalogue import FACE_CONTACT
from bus.proto import polybot_pb2 as pb
from modules.hardware import FaceLink
from bus.port import RobotBusPort
from physics.parts.datasheet import datasheet

HELLO_PERIOD_S = 1.0
# Detector of the receiving plate that faces the sender's emitter 0, for each of
# the four mating orientations (quarter turns, as DH alpha / 90) of the G3 layout.
DETECTOR_OF_ORIENTATION = (2, 3, 0, 1)


class FaceTalk:
    def __init__(self, module_id: int, generation: str, port: RobotBusPort) -> None:
        self.module_id, self.port = module_id, port
        self.enabled = datasheet(generation).ir.face_talk
        self._last_hello = -1e9
        self.contacts: dict[int, tuple[int, int, int]] = {}

    def tick(self, now: float, link: FaceLink) -> None:
        if not self.enabled:
            return
        for face, payload, detector in link.heard():
            if len(payload) < 2 or detector > 3:
                self.port.refuse(FACE_CONTACT, f"unreadable face message {payload!r}")
                continue
            contact = (payload[0], payload[1], DETECTOR_OF_ORIENTATION.index(detector))
            if self.contacts.get(face) != contact:
                self.contacts[face] = contact
                self.port.send(FACE_CONTACT, pb.FaceContact(
                    face=face, peer_module=contact[0], peer_face=contact[1],
                    orientation=contact[2]), module=self.module_id)
        if now - self._last_hello >= HELLO_PERIOD_S:
            for face in (0, 1):
                link.send(face, bytes((self.module_id, face)))
            self._last_hello = now
