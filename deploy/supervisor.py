"""The supervisor: watches a run, ends it when the mission ends, evaluates it.

It is the operator's seat, not part of the robot: it reads the mission status
from the robot bus and the sim status, asks the physics server to stop, and
judges the result against ground truth (evaluation may read truth; modules
and the coordinator may not).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bus.catalogue import (ELECTION, FACE_CONTACT, JOINT_COMMAND, MISSION, PHASE, SIM_CONTROL,
                           SIM_STATUS, TOPOLOGY, TRUTH, liveliness_key)
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from coordinator.docking import REASONS
from coordinator.kinematics import face_offset, mated_pose, nearest_orientation
from coordinator.topology import Contact, Topology
from deploy.progress import Progress
from physics.latch import PlatePose, matrix_from_quat, mating_error
from physics.model import frame_pose
from physics.plates import bolted_pairs
from physics.scenario import Scenario

PHASE_NAMES = {pb.LONG_RANGE: "long_range", pb.MEDIUM_RANGE: "medium_range",
               pb.SHORT_RANGE: "short_range", pb.LATCH: "latch", pb.RELEASE: "release"}
# Where long range must end (paper III and the brief, section 5): inside the
# medium phase's acquisition region, the gap within the band the IR sees.
ACQUISITION = {"lateral_mm": 30.0, "roll_deg": 20.0, "pitch_deg": 40.0, "yaw_deg": 40.0}
IR_BAND_MM = {"G2": (20.0, 50.0), "G3": (10.0, 50.0)}
# Where medium range must end: inside short range's tolerance (paper III-C:
# pins capture within about 3 mm and 8 degrees).
MEDIUM_BOUNDS = {"lateral_mm": 3.0, "roll_deg": 8.0, "pitch_deg": 8.0, "yaw_deg": 8.0}

MISSION_NAMES = {pb.MISSION_UNKNOWN: "unknown", pb.MISSION_RUNNING: "running",
                 pb.MISSION_SUCCEEDED: "succeeded", pb.MISSION_FAILED: "failed"}


def _beyond(error: dict[str, float], bounds: dict[str, float]) -> list[str]:
    """The components of a phase's end error past their bounds, as "name value > bound"."""
    return [f"{k} {error[k]:.1f} > {v:g}" for k, v in bounds.items() if error[k] > v]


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
    success: bool
    failure: str
    joints: list[JointResult] = field(default_factory=list)


class Supervisor:
    def __init__(self, node: Node, scenario: Scenario, progress: Progress | None = None) -> None:
        self.node, self.scenario = node, scenario
        self.progress = progress or Progress(enabled=False)
        self.mission: pb.MissionStatus | None = None
        self.status: pb.SimStatus | None = None
        self.last_truth: pb.Truth | None = None
        self.stop_requested = False
        self.terms: dict[int, int] = {}     # epoch -> leader, as announced on the bus
        self.finished = threading.Event()
        self._lock = threading.Lock()
        node.subscribe(MISSION, self._on_mission)
        node.subscribe(ELECTION, lambda m, k: self.terms.setdefault(m.epoch, m.leader))
        self.phases: list[dict[str, Any]] = []
        self.commanded: dict[int, float] = {}
        node.subscribe(PHASE, self._on_phase)
        node.subscribe(JOINT_COMMAND, lambda m, k: self.commanded.__setitem__(
            m.target_module, math.degrees(m.angle_rad)))
        # What the robot reports of its own topology (G3 face-to-face IR).
        self.topology = Topology(scenario.module_ids)
        node.subscribe(FACE_CONTACT, lambda m, k: self.topology.report(Contact(
            (m.header.src, m.face), (m.peer_module, m.peer_face), m.orientation)))
        # What the coordinator says it joined and released (G2 has no face contacts).
        self.changes: list[pb.TopologyChange] = []
        node.subscribe(TOPOLOGY, lambda m, k: self.changes.append(m))
        node.subscribe(SIM_STATUS, self._on_status)
        node.subscribe(TRUTH, self._on_truth)
        self.token = node.token(liveliness_key(scenario.robot, "supervisor", 0))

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
        elif self.scenario.task.kind == "dock":
            doing = (f"mission {MISSION_NAMES[self.mission.state]} "
                     f"({PHASE_NAMES.get(self.mission.detail, 'starting')})")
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
                last["reason"] = REASONS.get(msg.reason, f"reason {msg.reason}")

    def end_error(self, truth: pb.Truth) -> dict[str, float] | None:
        """The moving face's offset from its mated pose on the target face (brief, section 8)."""
        task = self.scenario.task
        poses = {(p.module_id, p.face): p for p in truth.plates}
        moving_face, target_face = task.docking_faces
        if moving_face not in poses or target_face not in poses:
            return None

        def pose(p: pb.PlatePose) -> PlatePose:
            return PlatePose.of((p.px, p.py, p.pz), matrix_from_quat((p.qw, p.qx, p.qy, p.qz)))

        moving, target = pose(poses[moving_face]), pose(poses[target_face])
        e = mating_error(target, moving)
        k = nearest_orientation(moving.transform(), target.transform())
        off = face_offset(moving.transform(), mated_pose(target.transform(), k))
        roll, pitch, yaw = (abs(math.degrees(v)) for v in off[3:])
        return {"translation_mm": round(float(math.hypot(e.gap_m, e.lateral_m)) * 1000, 3),
                "lateral_mm": round(e.lateral_m * 1000, 3), "gap_mm": round(e.gap_m * 1000, 3),
                "roll_deg": round(math.degrees(abs(e.roll_rad)), 3),
                "pitch_deg": round(pitch, 3), "yaw_deg": round(yaw, 3), "orientation": k}

    def released_mm(self, truth: pb.Truth) -> float | None:
        """How far the released plate ended from where it was held: its peer or its frame."""
        task = self.scenario.task
        if task.release is None:
            return None
        poses = {(p.module_id, p.face): p for p in truth.plates}
        dock = task.docking_faces
        if task.release in dock:
            a, b = (poses.get(f) for f in dock)
            if a is None or b is None:
                return None
            held_at = np.array([b.px, b.py, b.pz])
        else:
            a = poses.get(task.release)
            chain = next((c for c in self.scenario.chains
                          if c.segments[0].module_id == task.release[0]), None)
            if a is None or chain is None:
                return None
            held_at = frame_pose(chain)[0]
        return round(float(np.linalg.norm(np.array([a.px, a.py, a.pz]) - held_at)) * 1000, 2)

    def _on_truth(self, msg: pb.Truth, key: str) -> None:
        self.last_truth = msg
        stamp = msg.header.stamp_ns / 1e9
        for phase in self.phases:
            if phase["end_s"] is not None and phase["end_error"] is None and stamp >= phase["end_s"]:
                phase["end_error"] = self.end_error(msg)
                if phase["name"] == "release":
                    phase["released_mm"] = self.released_mm(msg)
        # Truth is the physics server's heartbeat: everything the robot sent
        # before it has reached this supervisor (one router, FIFO links), so
        # any stop request it caused is already out. Say so.
        period_ns = int(round(self.scenario.time.control_period_ms * 1e6))
        self.node.stamp_ns = msg.header.stamp_ns
        self.node.publish(SIM_CONTROL, pb.SimControl(command=pb.SIM_ACK,
                                                     tick=msg.header.stamp_ns // period_ns))

    def request_stop(self, reason: str) -> None:
        """Stop now (Ctrl-C, a dead child): the physics server ends at its next tick."""
        self.stop_requested = True
        self.node.publish(SIM_CONTROL, pb.SimControl(command=pb.SIM_STOP, stop_at_ns=0,
                                                     reason=reason))

    # -- evaluation ---------------------------------------------------------
    def evaluate(self, aborted: str = "") -> Evaluation:
        """Judge the run: the mission's own verdict, checked against ground truth."""
        task = self.scenario.task
        initial = {s.module_id: s.joint_deg for c in self.scenario.chains for s in c.segments}
        joints = []
        if self.last_truth is not None:
            for jt in self.last_truth.joints:
                # what the coordinator commanded last (on the bus), or the starting angle
                commanded = self.commanded.get(jt.module_id, initial.get(jt.module_id, 0.0))
                joints.append(JointResult(jt.module_id, commanded, math.degrees(jt.angle_rad)))
        if aborted:
            return Evaluation(False, aborted, joints)
        if self.last_truth is None:
            return Evaluation(False, "no ground truth was received", joints)
        state = self.mission.state if self.mission else pb.MISSION_UNKNOWN
        if state != pb.MISSION_SUCCEEDED:
            why = ("the coordinator never reported" if self.mission is None
                   else f"the coordinator reported the mission {MISSION_NAMES[state]}")
            if self.status is not None and self.status.detail == "max_duration_s reached":
                why += f" before max_duration_s ({self.scenario.time.max_duration_s:g} s)"
            return Evaluation(False, why, joints)
        if task.kind == "dock":
            return self._evaluate_dock(joints)
        bad = [j for j in joints if j.error_deg > task.tolerance_deg]
        if bad:
            worst = max(bad, key=lambda j: j.error_deg)
            return Evaluation(False, f"module {worst.module_id} ended {worst.error_deg:.2f} deg "
                              f"from its commanded angle (tolerance {task.tolerance_deg:g})", joints)
        return Evaluation(True, "", joints)

    def _evaluate_dock(self, joints: list[JointResult]) -> Evaluation:
        names = [p["name"] for p in self.phases]
        missing = [ph for ph in self.scenario.task.phases if ph not in names]
        if missing:
            return Evaluation(False, f"the coordinator never ran {', '.join(missing)}", joints)
        for phase in self.phases:
            if not phase["ok"]:
                return Evaluation(False, f"{phase['name']} ended without reaching its goal", joints)
            err = phase["end_error"]
            if err is None:
                return Evaluation(False, f"no ground truth after {phase['name']} ended", joints)
            if phase["name"] == "long_range":
                low, high = IR_BAND_MM[self.scenario.generation.name]
                over = _beyond(err, ACQUISITION)
                if not low <= err["gap_mm"] <= high:
                    over.append(f"gap {err['gap_mm']:.1f} mm outside the IR band {low:g}-{high:g}")
                if over:
                    return Evaluation(False, "long range ended outside the acquisition region: "
                                      + ", ".join(over), joints)
            elif phase["name"] == "medium_range":
                over = _beyond(err, MEDIUM_BOUNDS)
                if over:
                    return Evaluation(False, "medium range ended outside the short range's "
                                      "tolerance: " + ", ".join(over), joints)
        return self._evaluate_connections(joints)

    def _evaluate_connections(self, joints: list[JointResult]) -> Evaluation:
        """Latched where the task docks, released where it asks and nowhere else (truth)."""
        task = self.scenario.task
        assert self.last_truth is not None
        held = {frozenset(((c.module_a, c.face_a), (c.module_b, c.face_b)))
                for c in self.last_truth.connections if c.held and c.module_b}
        mounted = {(c.module_a, c.face_a) for c in self.last_truth.connections
                   if c.held and not c.module_b}
        dock = frozenset(task.docking_faces)
        undock = task.release in dock
        if "latch" in task.phases and (dock in held) == undock:
            return Evaluation(False, "ground truth: the docking faces are "
                              + ("still latched after the release" if undock else "not latched"),
                              joints)
        for chain in self.scenario.chains:
            plate = (chain.segments[0].module_id, 0)
            if chain.mount != "latched":
                continue
            if (plate in mounted) == (task.release == plate):
                what = "is still on" if plate in mounted else "left"
                return Evaluation(False, f"ground truth: plate {list(plate)} {what} its frame, "
                                  "against the task", joints)
        return Evaluation(True, "", joints)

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
        if self.scenario.generation.name == "G3":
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
