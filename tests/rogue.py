"""A hostile publisher on a run's Zenoh network (``python -m tests.intruder rogue``).

Every round it puts, on an open bus anyone may use any key:

* garbage (seeded random bytes) on every key of the catalogue, each round for
  another module;
* joint and latch commands: of an old term (epoch 0), of a term nobody
  announced (epoch 1000), from a module that does not coordinate, and with a
  header that claims another sender than its key;
* fake elections: a lower epoch, the current term with another leader, a
  leader that is not the sender, a leader the robot does not have;
* fake IR sample sets (from a module the robot does not have, in another
  module's name, with a forged header, stamped an hour ahead), topology
  changes (from a module that does not coordinate, of term 0), and a mission
  "succeeded" from a module that does not coordinate;
* liveliness tokens of modules 0 and 99, which the robot does not have.

Each of these is either refused by whoever it reaches (and counted), or
recognised by the module whose key it uses as not its own.
"""

from __future__ import annotations

import random
import threading
import time

from google.protobuf.message import Message

from bus.catalogue import (ELECTION, IR_SAMPLES, JOINT_COMMAND, LATCH_COMMAND, MISSION,
                           SCHEMA_VERSION, TOPICS, TOPOLOGY, Topic, liveliness_key)
from bus.proto import polybot_pb2 as pb
from bus.transport import Transport

ROUND_S = 0.2
MARK = 1.2345        # an angle no coordinator sends: its effect anywhere shows a forgery worked
HOUR_NS = 3600 * 10**9


def _bytes(msg: Message, src: int, seq: int, stamp_ns: int = 0) -> bytes:
    msg.header.schema, msg.header.src, msg.header.seq = SCHEMA_VERSION, src, seq
    msg.header.stamp_ns = stamp_ns
    return msg.SerializeToString()


class Rogue:
    def __init__(self, t: Transport, robot: str, modules: int) -> None:
        self.t, self.robot, self.modules = t, robot, modules
        self.rng = random.Random(16)
        self.sent: dict[str, int] = {}
        self.seq = 0

    def put(self, what: str, topic: Topic, payload: bytes, **ids: int | str) -> None:
        self.t.publish(topic.key(self.robot, **ids), payload)
        self.sent[what] = self.sent.get(what, 0) + 1

    def forged(self, what: str, topic: Topic, msg: Message, key_src: int, src: int,
               stamp_ns: int = 0, **ids: int) -> None:
        self.seq += 1
        self.put(what, topic, _bytes(msg, src, self.seq, stamp_ns), src=key_src, **ids)

    def round(self, n: int) -> None:
        m = 1 + n % self.modules                      # this round's victim
        other = 1 + (n + 2) % self.modules
        for topic in TOPICS:
            garbage = bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 48)))
            self.put("garbage", topic, garbage, src=m, module=other)
        cmd = lambda epoch: pb.JointCommand(target_module=other, epoch=epoch,  # noqa: E731
                                            angle_rad=MARK, max_speed_rad_s=1.0)
        self.forged("stale command", JOINT_COMMAND, cmd(0), 1, 1, module=other)
        self.forged("unannounced command", JOINT_COMMAND, cmd(1000), 1, 1, module=other)
        self.forged("usurper command", JOINT_COMMAND, cmd(1), 3, 3, module=other)
        self.forged("forged command", JOINT_COMMAND, cmd(1), 1, 3, module=other)
        latch = lambda epoch: pb.LatchCommand(target_module=other, epoch=epoch,  # noqa: E731
                                              face=1, action=pb.LATCH_ACTION_OPEN)
        self.forged("stale latch command", LATCH_COMMAND, latch(0), 1, 1, module=other)
        self.forged("usurper latch command", LATCH_COMMAND, latch(1), 4, 4, module=other)
        self.forged("stale election", ELECTION, pb.Election(epoch=0, leader=m), m, m)
        self.forged("conflicting election", ELECTION, pb.Election(epoch=1, leader=5), 5, 5)
        self.forged("misattributed election", ELECTION, pb.Election(epoch=9, leader=2), 3, 3)
        self.forged("unknown leader", ELECTION, pb.Election(epoch=9, leader=99), 99, 99)
        ir = pb.IrSampleSet(face=1, slot=0, cycle=n % 16, n_detectors=2, values=[1000] * 8)
        self.forged("ir from an unknown module", IR_SAMPLES, ir, 99, 99)
        self.forged("ir in another's name", IR_SAMPLES, ir, 3, 3)
        self.forged("ir with a forged header", IR_SAMPLES, ir, self.modules - 1, 3)
        self.forged("ir from the future", IR_SAMPLES, ir, 4, 4, stamp_ns=HOUR_NS)
        change = lambda epoch: pb.TopologyChange(epoch=epoch, module_a=1, face_a=1,  # noqa: E731
                                                 module_b=self.modules, face_b=0, joined=True)
        self.forged("usurper topology", TOPOLOGY, change(1), 3, 3)
        self.forged("stale topology", TOPOLOGY, change(0), 1, 1)
        done = pb.MissionStatus(epoch=1, state=pb.MISSION_SUCCEEDED)
        self.forged("usurper mission", MISSION, done, 4, 4)


def run_rogue(t: Transport, robot: str, modules: int, seconds: float) -> dict[str, object]:
    """Attack for ``seconds`` at most, or until the run's supervisor goes; what was sent."""
    rogue = Rogue(t, robot, modules)
    tokens = [t.declare_token(liveliness_key(robot, "module", m)) for m in (0, 99)]
    seen, gone = threading.Event(), threading.Event()
    t.watch_tokens(liveliness_key(robot, "supervisor", "*"),
                   lambda key, alive: (seen if alive else gone).set())
    deadline = time.monotonic() + seconds
    n = 0
    while time.monotonic() < deadline and not (seen.is_set() and gone.is_set()):
        rogue.round(n)
        n += 1
        time.sleep(ROUND_S)
    t.flush()
    for token in tokens:
        token.undeclare()
    return {"rounds": n, "sent": rogue.sent}
