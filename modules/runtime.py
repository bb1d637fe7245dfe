"""One module, wired to a node: the same object runs in a process or in-process."""

from __future__ import annotations

import logging
from operator import attrgetter

from google.protobuf.message import Message

from bus.catalogue import (COORDINATOR_DEBUG, ELECTION, JOINT_COMMAND, LATCH_COMMAND,
                           LIVELINESS_SEEN, PHASE, SENSES, SIM_STATUS, SLOT_ASSIGN, SLOT_SYNC,
                           TOPOLOGY, Topic, liveliness_key, sender_keyexprs)
from bus.decoding import check_part
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from coordinator.debug import DebugChannel
from coordinator.election import Election, Elector
from coordinator.memory import REMEMBERED, BusMemory
from coordinator.role import CoordinatorRole
from bus.flash import ModuleConfig
from modules.emulated import EmulatedSegment
from modules.firmware import SegmentFirmware
from modules.face_talk import FaceTalk
from modules.fencing import election_problem, report_problem
from modules.ir import IrDriver
from modules.latch_driver import LatchDriver
from bus.port import RobotBusPort

log = logging.getLogger("polybot.module")

_MODULE_OF_PART = attrgetter("module")
_last_frame: tuple[pb.SenseFrame, dict[int, int]] | None = None


def _parts_by_module(frame: pb.SenseFrame) -> dict[int, int]:
    """Where each module's first part sits in ``frame``; worked out once per frame object
    (the ``local`` hub hands one decoded frame to every module of the run)."""
    global _last_frame
    last = _last_frame
    if last is not None and last[0] is frame:
        return last[1]
    index: dict[int, int] = {}
    for i, module in enumerate(map(_MODULE_OF_PART, frame.senses)):
        index.setdefault(module, i)
    _last_frame = (frame, index)
    return index


class ModuleRuntime:
    """A segment: emulated hardware, firmware and, if elected, the coordinator role."""

    def __init__(self, node: Node, config: ModuleConfig) -> None:
        fw = config.firmware
        self.node, self.config = node, config
        self.module_id = fw.module_id
        self.hw = EmulatedSegment(node, fw.module_id, fw.encoder_counts_per_rev)
        self.port = RobotBusPort(node, fw.lockstep, self.hw.clock.local_ns_at)
        self.firmware = SegmentFirmware(fw, self.hw, self.port)
        self.ir = IrDriver(fw.module_id, fw.generation, self.port)
        self.latches = LatchDriver(fw.module_id, self.port)
        self.talk = FaceTalk(fw.module_id, fw.generation, self.port)
        self._window_end_ns: int | None = None
        self._last_local_ns: int | None = None
        self.elector = Elector(fw.robot_module_ids)
        self.memory = BusMemory()
        self.coordinator: CoordinatorRole | None = None
        self.terms: dict[int, int] = {}     # every term this module took part in -> its leader
        self._announce = False
        self._take_role(self.elector.term)
        self.finished = False
        self.ticks = 0
        self.port.listen(JOINT_COMMAND, JOINT_COMMAND.keyexpr(fw.robot, module=fw.module_id))
        self.port.listen(SLOT_ASSIGN)   # every face's slot: who emits when
        self.port.listen(SLOT_SYNC)
        self.port.listen(LATCH_COMMAND, LATCH_COMMAND.keyexpr(fw.robot, module=fw.module_id))
        self.port.listen(ELECTION)
        for topic in REMEMBERED:        # any module may have to take over, however many die
            self.port.listen(topic)
        node.watch(liveliness_key(fw.robot, "module", "*"), self._on_token)
        node.subscribe(SIM_STATUS, self._on_status)
        node.subscribe(SENSES, self._on_senses)
        node.guard_own(*sender_keyexprs(fw.robot, fw.module_id))
        # Declared last: whoever sees the token can count on the subscriptions.
        self.token = node.token(liveliness_key(fw.robot, "module", fw.module_id))

    def _on_senses(self, frame: pb.SenseFrame, key: str) -> None:
        """A tick: run it if the frame has this module's wires (it has not while the physics
        server does not count this module live)."""
        at = _parts_by_module(frame).get(self.module_id)
        if at is None:
            return
        sense = frame.senses[at]
        problem = check_part(SENSES, sense)
        if problem:
            self.node.drop(SENSES.name, problem, key)
            return
        self._tick(frame, sense)

    def _tick(self, frame: pb.SenseFrame, sense: pb.Sense) -> None:
        self.node.stamp_ns = frame.header.stamp_ns
        self.hw.load(frame, sense)
        self.ir.receive(self.hw.ir.levels())
        received = self.port.receive(frame.header.stamp_ns)
        messages = self._from_the_robot(received) if received else received   # most ticks: none
        for topic, msg in messages:
            if topic is ELECTION:
                term = self.elector.term
                problem = election_problem(msg, term.epoch, term.leader, self.elector.configured)
                if problem:
                    self.port.refuse(ELECTION, problem)
                elif self.elector.observe(Election(msg.leader, msg.epoch)):
                    self._take_role(self.elector.term)
            elif topic is SLOT_ASSIGN or topic is SLOT_SYNC:
                self.ir.handle(topic, msg, self.port.rx_local_ns(msg))
        before = set(self.elector.live) if self.elector.pending else None
        new_term = self.elector.tick()
        for module in sorted(before ^ self.elector.live) if before is not None else ():
            self.node.publish(LIVELINESS_SEEN, pb.LivelinessChange(
                module_id=module, alive=module in self.elector.live), src=self.module_id)
        if new_term is not None:
            self._take_role(new_term)
        if messages:
            self.memory.observe(self._reports_of_leaders(messages))
        self.firmware.tick(messages)
        now = self.hw.clock.now()
        for topic, msg in messages:
            self.latches.handle(topic, msg)
        self.latches.tick(now, self.hw.latches)
        self.talk.tick(now, self.hw.link)
        if self.coordinator is not None:
            if self._announce:
                self.port.send(ELECTION, pb.Election(epoch=self.elector.term.epoch,
                                                     leader=self.module_id,
                                                     live_count=len(self.elector.live)))
                self._announce = False
            self.coordinator.tick(now, messages)
        self._plan_ir(frame.period_ns)
        self.hw.flush()
        self.ticks += 1

    def _from_the_robot(self, messages: list[tuple[Topic, Message]]
                        ) -> list[tuple[Topic, Message]]:
        """Robot-bus messages of the robot's own modules; others are counted and dropped."""
        kept = []
        for topic, msg in messages:
            if msg.header.src in self.elector.configured:
                kept.append((topic, msg))
            else:
                self.port.refuse(topic, f"unknown module {msg.header.src} (not a module of "
                                 "this robot)")
        return kept

    def _reports_of_leaders(self, messages: list[tuple[Topic, Message]]
                            ) -> list[tuple[Topic, Message]]:
        """What the memory may keep: a phase or topology report only from its term's leader."""
        kept = []
        for topic, msg in messages:
            if topic is PHASE or topic is TOPOLOGY:
                problem = report_problem(msg, self.terms)
                if problem:
                    self.port.refuse(topic, problem)
                    continue
            kept.append((topic, msg))
        return kept

    def _on_token(self, key: str, alive: bool) -> None:
        ident = key.rsplit("/", 1)[-1]
        if ident.isdigit():
            self.elector.token(int(ident), alive)

    def _take_role(self, term: Election) -> None:
        """Fence older terms everywhere; become (or stop being) the coordinator."""
        self.terms[term.epoch] = term.leader
        if term.epoch > self.firmware.epoch and term.epoch > 1:
            self.firmware.hold()        # a new coordinator: stop moving first
        for part in (self.firmware, self.ir, self.latches):
            part.epoch = max(part.epoch, term.epoch)
            part.leader = term.leader
        if term.leader == self.module_id:
            # Nothing survives from a dead coordinator's memory: the role
            # starts from what this module kept of the bus, and the sensors.
            self.coordinator = CoordinatorRole(self.config.firmware, term, self.port,
                                               memory=self.memory,
                                               live=lambda: self.elector.live,
                                               debug=DebugChannel(self._send_debug))
            self._announce = True
        else:
            self.coordinator = None

    def _send_debug(self, msg: pb.CoordinatorDebug) -> None:
        """The coordinator's debug channel: beside the hardware plane, never on the robot bus."""
        self.node.publish(COORDINATOR_DEBUG, msg, src=self.module_id)

    def _plan_ir(self, period_ns: int) -> None:
        """Plan the IR of the coming tick: from where the last window ended to one tick on."""
        now = int(round(self.hw.clock.now() * 1e9))
        tick_local = now - self._last_local_ns if self._last_local_ns is not None else period_ns
        start = self._window_end_ns if self._window_end_ns is not None else now
        end = now + tick_local
        self.ir.plan(start, end, self.hw.ir)
        self._window_end_ns, self._last_local_ns = end, now

    def _on_status(self, status: pb.SimStatus, key: str) -> None:
        if status.state == pb.SIM_FINISHED:
            self.finished = True
