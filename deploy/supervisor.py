"""The supervisor: watches a run, ends it when the mission ends, evaluates it.

It is the operator's seat, not part of the robot: it reads the mission status
from the robot bus and the sim status, asks the physics server to stop, and
judges the result against ground truth (evaluation may read truth; modules
and the coordinator may not).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from bus.catalogue import (ELECTION, FACE_CONTACT, JOINT_COMMAND, MISSION, PHASE, SIM_CONTROL,
                           SIM_STATUS, TOPOLOGY, TRUTH, Topic, liveliness_key)
from bus.flash import DOCKING_KINDS
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from bus.reasons import PHASES as PHASE_NAMES
from bus.reasons import describe, describe_wait, reason_name
from coordinator.topology import Contact, Topology
from deploy import judge, truth_figures
from deploy.face_track import FaceTrack
from deploy.judge import Check, DockState
from deploy.progress import Progress
from deploy.terms import TermBook
from physics.plates import bolted_pairs
from physics.scenario import Scenario

MISSION_NAMES = {pb.MISSION_UNKNOWN: "unknown", pb.MISSION_RUNNING: "running",
                 pb.MISSION_SUCCEEDED: "succeeded", pb.MISSION_FAILED: "failed"}


@dataclass
class JointResult:
    module_id: int
    commanded_deg: float
    final_deg: float

    @property
    def error_deg(self) -> float:
        return abs(self.final_deg - self.commanded_deg)


@dataclass
class Evaluation:
    """The judge's verdict: success only if every check passed; ``failure`` the first that did not."""

    success: bool
    failure: str
    joints: list[JointResult] = field(default_factory=list)
    checks: list[Check] = field(default_factory=list)


class Supervisor:
    def __init__(self, node: Node, scenario: Scenario, progress: Progress | None = None) -> None:
        self.node, self.scenario = node, scenario
        self.progress = progress or Progress(enabled=False)
        self.mission: pb.MissionStatus | None = None
        self.status: pb.SimStatus | None = None
        self.last_truth: pb.Truth | None = None
        self.stop_requested = False
        self.book = TermBook(scenario.module_ids)   # the coordinator's terms, and the fence
        self.finished = threading.Event()
        self._lock = threading.Lock()
        node.guard_own(SIM_CONTROL.key(scenario.robot))
        node.subscribe(MISSION, self._fenced(MISSION, self._on_mission))
        node.subscribe(ELECTION, self._on_election)
        self.phases: list[dict[str, Any]] = []
        self.phase_states: dict[int, DockState] = {}   # phase index -> the truth at its end
        self.commanded: dict[int, float] = {}
        node.subscribe(PHASE, self._fenced(PHASE, self._on_phase))
        node.subscribe(JOINT_COMMAND, self._fenced(JOINT_COMMAND, lambda m, k: self.commanded
                                                   .__setitem__(m.target_module,
                                                                math.degrees(m.angle_rad))))
        # What the robot reports of its own topology (G3 face-to-face IR).
        self.topology = Topology(scenario.module_ids)
        node.subscribe(FACE_CONTACT, self._on_contact)
        # What the coordinator says it joined and released (G2 has no face contacts).
        self.changes: list[pb.TopologyChange] = []
        node.subscribe(TOPOLOGY, self._fenced(TOPOLOGY, lambda m, k: self.changes.append(m)))
        node.subscribe(SIM_STATUS, self._on_status)
        # The docking faces over the run, for distance.png (no second pass over the log).
        self.face_track = (FaceTrack(*scenario.task.docking_faces)
                           if scenario.task.kind in DOCKING_KINDS else None)
        node.subscribe(TRUTH, self._on_truth)
        self.token = node.token(liveliness_key(scenario.robot, "supervisor", 0))

    @property
    def terms(self) -> dict[int, int]:
        """Epoch -> leader of every term announced on the bus."""
        return self.book.announced

    def _fenced(self, topic: Topic, handler: Callable[[Any, str], None]
                ) -> Callable[[Any, str], None]:
        """``handler`` for what the newest term's coordinator sent; the rest is counted."""
        def fenced(msg: Any, key: str) -> None:
            problem = self.book.fence(topic, msg)
            if problem:
                self.node.drop(topic.name, problem, key)
            else:
                handler(msg, key)

        return fenced

    def _on_election(self, msg: pb.Election, key: str) -> None:
        problem = self.book.election(msg)
        if problem:
            self.node.drop(ELECTION.name, problem, key)

    def _on_contact(self, m: pb.FaceContact, key: str) -> None:
        if m.header.src not in self.book.modules or m.peer_module not in self.book.modules:
            self.node.drop(FACE_CONTACT.name, f"unknown module in a contact of module "
                           f"{m.header.src} with {m.peer_module}", key)
            return
        self.topology.report(Contact((m.header.src, m.face), (m.peer_module, m.peer_face),
                                     m.orientation))

    def _on_mission(self, msg: pb.MissionStatus, key: str) -> None:
        with self._lock:
            self.mission = msg
            terminal = msg.state in (pb.MISSION_SUCCEEDED, pb.MISSION_FAILED)
            send = terminal and not self.stop_requested
            if send:
                self.stop_requested = True
        if send:
            settle_ns = int(self.scenario.time.settle_s * 1e9)
            self.node.stamp_ns = msg.header.stamp_ns
            self.node.publish(SIM_CONTROL, pb.SimControl(
                command=pb.SIM_STOP, stop_at_ns=msg.header.stamp_ns + settle_ns,
                reason=f"mission {MISSION_NAMES[msg.state]}"))

    def _on_status(self, msg: pb.SimStatus, key: str) -> None:
        self.status = msg
        total = len(self.scenario.module_ids)
        if msg.state == pb.SIM_WAITING:
            doing = "waiting for modules to come alive"
        elif self.mission is None:
            doing = "starting"
        elif self.scenario.task.kind in DOCKING_KINDS:
            doing = (f"mission {MISSION_NAMES[self.mission.state]} "
                     f"({PHASE_NAMES.get(self.mission.phase, 'starting')})")
        else:
            doing = (f"mission {MISSION_NAMES[self.mission.state]} "
                     f"({self.mission.detail} joints at target)")
        self.progress.update(msg.sim_time_s, msg.real_time_factor, msg.live_modules, total,
                             doing, force=msg.state == pb.SIM_FINISHED)
        if msg.state == pb.SIM_FINISHED:
            self.finished.set()

    def _on_phase(self, msg: pb.PhaseReport, key: str) -> None:
        name = PHASE_NAMES.get(msg.phase, "unknown")
        stamp = msg.header.stamp_ns / 1e9
        method = pb.DockMethod.Name(msg.method).removeprefix("METHOD_").lower() \
            if msg.method else ""
        last = self.phases[-1] if self.phases else None
        if msg.event == pb.PHASE_STARTED:
            if last is not None and last["name"] == name and last["end_s"] is None:
                # A new coordinator took the phase over: one phase, two terms.
                last["epochs"].append(msg.epoch)
                return
            self.phases.append({"name": name, "method": method, "start_s": stamp,
                                "end_s": None, "ok": None, "end_error": None,
                                "epochs": [msg.epoch]})
        elif msg.event == pb.PHASE_ENDED and last is not None and last["name"] == name:
            last.update(end_s=stamp, ok=bool(msg.ok))
            if method:
                last["method"] = method
            if not msg.ok:
                last["reason"] = reason_name(msg.reason)
                last["failure"] = describe(msg.reason, msg.value, msg.limit)

    def _on_truth(self, msg: pb.Truth, key: str) -> None:
        self.last_truth = msg
        stamp = msg.header.stamp_ns / 1e9
        for i, phase in enumerate(self.phases):
            if phase["end_s"] is not None and phase["end_error"] is None and stamp >= phase["end_s"]:
                state = truth_figures.dock_state(self.scenario, msg)
                self.phase_states[i] = state
                phase["end_error"] = state.error
                phase["held"] = state.held
                phase["pins"] = judge.PINS_NAMES.get(state.pins, str(state.pins))
                if phase["name"] == "release":
                    phase["released_mm"] = truth_figures.released_mm(self.scenario, msg)
        # Truth is the physics server's heartbeat: everything the robot sent
        # before it has reached this supervisor (one router, FIFO links), so
        # any stop request it caused is already out. Say so.
        period_ns = int(round(self.scenario.time.control_period_ms * 1e6))
        self.node.stamp_ns = msg.header.stamp_ns
        self.node.publish(SIM_CONTROL, pb.SimControl(command=pb.SIM_ACK,
                                                     tick=msg.header.stamp_ns // period_ns))
        if self.face_track is not None:           # after the ACK: off the lockstep's path
            self.face_track.add(stamp, msg)

    def request_stop(self, reason: str) -> None:
        """Stop now (Ctrl-C, a dead child): the physics server ends at its next tick."""
        self.stop_requested = True
        self.node.publish(SIM_CONTROL, pb.SimControl(command=pb.SIM_STOP, stop_at_ns=0,
                                                     reason=reason))

    # -- evaluation ---------------------------------------------------------
    def _joint_results(self) -> list[JointResult]:
        initial = {s.module_id: s.joint_deg for c in self.scenario.chains for s in c.segments}
        if self.last_truth is None:
            return []
        # what the coordinator commanded last (on the bus), or the starting angle
        return [JointResult(jt.module_id,
                            self.commanded.get(jt.module_id, initial.get(jt.module_id, 0.0)),
                            math.degrees(jt.angle_rad)) for jt in self.last_truth.joints]

    def _where_and_wait(self, m: pb.MissionStatus, phase: str) -> str:
        """ " in <phase>, waiting for ...": the phase the reports last started, and what the
        last status said it waited for; a phase begun since that status (one comes a
        second) is named with the wait of the one before it."""
        started = self.phases[-1]["name"] if self.phases else ""
        wait = describe_wait(m.reason, m.value, m.limit)
        if started and phase and started != phase:
            return (f" in {started.replace('_', ' ')}, which had just begun; "
                    f"{phase.replace('_', ' ')} was {wait}")
        current = started or phase
        return (f" in {current.replace('_', ' ')}" if current else "") + ", " + wait

    def mission_check(self) -> Check:
        """The coordinator's own verdict; a failure says where, why and with what figure."""
        state = self.mission.state if self.mission else pb.MISSION_UNKNOWN
        if state == pb.MISSION_SUCCEEDED:
            return Check("mission", True, "the coordinator reported the mission succeeded",
                         {"state": "succeeded"})
        m = self.mission
        phase = PHASE_NAMES.get(m.phase, "") if m else ""
        where = f"{phase.replace('_', ' ')}: " if phase else ""
        if m is None:
            detail = "the coordinator never reported on the mission"
        elif state == pb.MISSION_FAILED:
            detail = where + describe(m.reason, m.value, m.limit)
        else:
            ended = (f"max_duration_s ({self.scenario.time.max_duration_s:g} s) reached"
                     if self.status is not None and self.status.detail == "max_duration_s reached"
                     else f"the run ended with the mission still {MISSION_NAMES[state]}")
            detail = ended + self._where_and_wait(m, phase)
        figures = {"state": MISSION_NAMES[state]}
        if m is not None and m.reason:
            figures.update(reason=reason_name(m.reason), value=round(m.value, 3),
                           limit=round(m.limit, 3))
        return Check("mission", False, detail, figures, {"state": "succeeded"})

    def evaluate(self, aborted: str = "") -> Evaluation:
        """Judge the run by ground truth, check by check (``deploy.judge``)."""
        joints = self._joint_results()
        if aborted:
            return Evaluation(False, aborted, joints, [Check("run", False, aborted)])
        if self.last_truth is None:
            why = "no ground truth was received"
            return Evaluation(False, why, joints, [Check("run", False, why)])
        checks = [self.mission_check()]
        if self.scenario.task.kind in DOCKING_KINDS:
            checks += self._dock_checks()
        else:
            checks.append(self._joints_check(joints))
        failed = [c for c in checks if not c.ok]
        return Evaluation(not failed, judge.first_failure(checks), joints, checks)

    def _joints_check(self, joints: list[JointResult]) -> Check:
        tol = self.scenario.task.tolerance_deg
        worst = max(joints, key=lambda j: j.error_deg, default=None)
        figures = {"worst_error_deg": round(worst.error_deg, 3) if worst else 0.0}
        if worst is None or worst.error_deg <= tol:
            return Check("joints", True, "every joint at its commanded angle", figures,
                         {"error_deg": tol})
        return Check("joints", False, f"module {worst.module_id} ended {worst.error_deg:.2f}° "
                     f"from its commanded angle (tolerance {tol:g}°)", figures, {"error_deg": tol})

    def _dock_checks(self) -> list[Check]:
        task, truth = self.scenario.task, self.last_truth
        assert truth is not None
        checks = [self._phases_check()]
        ran = {p["name"]: p for p in self.phases if p["end_s"] is not None}
        gen = self.scenario.generation.name
        for name in ("long_range", "medium_range", "short_range"):
            if name in task.phases and name in ran:
                bound = judge.phase_bound(name, gen)
                assert bound is not None
                checks.append(judge.check_phase_end(name, ran[name]["end_error"], bound))
        dock = frozenset(task.docking_faces)
        undock = task.release in dock
        latch = next((i for i, p in enumerate(self.phases) if p["name"] == "latch"), None)
        if "latch" in task.phases and latch is not None and "latch" in ran:
            at_end = self.phase_states.get(latch, DockState(None))
            checks.append(judge.check_docked("latch", at_end, "at the end of latch"))
        scenario = self.scenario
        if "latch" in task.phases and not undock:
            checks.append(judge.check_docked("docked", truth_figures.dock_state(scenario, truth),
                                             "at the end of the run"))
        if task.release is not None and "release" in task.phases:
            checks.append(judge.check_released(
                task.release, truth_figures.released_mm(scenario, truth),
                truth_figures.still_connected(scenario, truth, task.release)))
        firsts = [(c.segments[0].module_id, 0) for c in scenario.chains if c.mount == "latched"]
        mounts = {plate: truth_figures.mounted(truth, plate) for plate in firsts}
        if mounts:
            checks.append(judge.check_mounts(mounts, task.release))
        checks.append(judge.check_topology(self.topology_fields()))
        return checks

    def _phases_check(self) -> Check:
        names = [p["name"] for p in self.phases]
        missing = [ph for ph in self.scenario.task.phases if ph not in names]
        failed = next((p for p in self.phases if p["ok"] is not True), None)
        figures = {"ran": names, "failed": failed["name"] if failed else None}
        bound = {"phases": list(self.scenario.task.phases), "ok": True}
        if failed is not None:
            why = failed.get("failure") or ("it never ended" if failed["ok"] is None
                                            else "it did not reach its goal")
            return Check("phases", False, f"{failed['name'].replace('_', ' ')}: {why}",
                         figures, bound)
        if missing:
            return Check("phases", False, f"the coordinator never ran {', '.join(missing)}",
                         figures, bound)
        return Check("phases", True, "every phase of the task reached its goal", figures, bound)

    def coordinator_fields(self) -> dict[str, Any]:
        """Who coordinated, as the robot announced it (brief, section 8)."""
        if not self.terms:
            return {"module_id": None, "epoch": 0, "elections": 0, "terms": []}
        last = max(self.terms)
        return {"module_id": self.terms[last], "epoch": last, "elections": len(self.terms),
                "terms": [{"epoch": e, "leader": self.terms[e]} for e in sorted(self.terms)]}

    def topology_fields(self) -> dict[str, Any]:
        """The topology the robot reported, against the truth (brief, section 8).

        G3 modules discover it by face-to-face IR. G2 cannot (its recessed IR
        parts see nothing at contact): a G2 robot's topology is the
        configuration it was flashed with, changed by every connection its
        coordinator reported joined or released (``TopologyChange``).
        """
        def key(a: tuple[int, int], b: tuple[int, int], k: int) -> tuple:
            return (min(a, b), max(a, b), k)

        truth = {key(a, b, k) for a, b, k in bolted_pairs(self.scenario)}
        if self.last_truth is not None:
            truth |= {key((c.module_a, c.face_a), (c.module_b, c.face_b), c.orientation)
                      for c in self.last_truth.connections if c.held and c.module_b}
        if self.scenario.generation.ir.face_talk:
            source, topology = "face_contacts", self.topology
        else:
            source, topology = "configuration_and_coordinator", Topology(self.scenario.module_ids)
            for a, b, k in bolted_pairs(self.scenario):
                topology.join(a, b, k)
            for change in self.changes:
                topology.apply(change)
        found = {key(c.face, c.peer, c.orientation) for c in topology.connections()}
        return {"source": source,
                "connections": [{"face": list(a), "peer": list(b), "orientation": k}
                                for a, b, k in sorted(found)],
                "chains": [[list(e) for e in topology.chain_from(c.segments[0].module_id)]
                           for c in self.scenario.chains],
                "matches_truth": found == truth}

    def summary_fields(self) -> dict[str, Any]:
        status = self.status
        mission = self.mission
        return {
            "coordinator": self.coordinator_fields(),
            "phases": self.phases,
            "topology": self.topology_fields(),
            "sim_time_s": status.sim_time_s if status else 0.0,
            "sim_wall_time_s": status.wall_time_s if status else 0.0,
            "stop_reason": status.detail if status else "",
            "stop_late": bool(status.stop_late) if status else False,
            "mission": {"state": MISSION_NAMES[mission.state] if mission else "unknown",
                        "epoch": mission.epoch if mission else 0,
                        "stamp_s": mission.header.stamp_ns / 1e9 if mission else None,
                        "coordinator": mission.header.src if mission else None},
        }
