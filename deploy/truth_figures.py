"""What ground truth says about a run's docking faces: the end error, the connection, the release.

Read only by the operator's side (the supervisor and its judge), never by robot code.
"""

from __future__ import annotations

import math

import numpy as np

from bus.proto import polybot_pb2 as pb
from deploy.judge import DockState
from physics.model import frame_pose
from physics.parts.geometry import matrix_from_quat
from physics.parts.mating import PlatePose, face_offset, mated_pose, mating_error
from physics.scenario import Scenario


def end_error(scenario: Scenario, truth: pb.Truth) -> dict[str, float] | None:
    """The moving face's offset from its mated pose on the target face (brief, section 8)."""
    task = scenario.task
    poses = {(p.module_id, p.face): p for p in truth.plates}
    moving_face, target_face = task.docking_faces
    if moving_face not in poses or target_face not in poses:
        return None

    def pose(p: pb.PlatePose) -> PlatePose:
        return PlatePose.of((p.px, p.py, p.pz), matrix_from_quat((p.qw, p.qx, p.qy, p.qz)))

    moving, target = pose(poses[moving_face]), pose(poses[target_face])
    e = mating_error(target, moving)
    k = e.orientation
    off = face_offset(moving.transform(), mated_pose(target.transform(), k))
    roll, pitch, yaw = (abs(math.degrees(v)) for v in off[3:])
    return {"translation_mm": round(float(math.hypot(e.gap_m, e.lateral_m)) * 1000, 3),
            "lateral_mm": round(e.lateral_m * 1000, 3), "gap_mm": round(e.gap_m * 1000, 3),
            "roll_deg": round(math.degrees(abs(e.roll_rad)), 3),
            "pitch_deg": round(pitch, 3), "yaw_deg": round(yaw, 3), "orientation": k}


def dock_state(scenario: Scenario, truth: pb.Truth) -> DockState:
    """The docking faces in ``truth``: their end error and the connection between them."""
    faces = set(scenario.task.docking_faces)
    conn = next((c for c in truth.connections
                 if {(c.module_a, c.face_a), (c.module_b, c.face_b)} == faces), None)
    if conn is None:
        return DockState(end_error(scenario, truth))
    return DockState(end_error(scenario, truth), bool(conn.held), int(conn.pins))


def released_mm(scenario: Scenario, truth: pb.Truth) -> float | None:
    """How far the released plate ended from where it was held: its peer or its frame."""
    task = scenario.task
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
        chain = next((c for c in scenario.chains
                      if c.segments[0].module_id == task.release[0]), None)
        if a is None or chain is None:
            return None
        held_at = frame_pose(chain)[0]
    return round(float(np.linalg.norm(np.array([a.px, a.py, a.pz]) - held_at)) * 1000, 2)


def mounted(truth: pb.Truth, plate: tuple[int, int]) -> bool:
    """Whether ``plate`` (a chain's first) is held by its frame in ``truth``."""
    return any(c.held and not c.module_b and (c.module_a, c.face_a) == plate
               for c in truth.connections)


def still_connected(scenario: Scenario, truth: pb.Truth, plate: tuple[int, int]) -> bool:
    """Whether the released plate is still connected to its peer (or its frame) in truth."""
    dock = set(scenario.task.docking_faces)
    for c in truth.connections:
        a, b = (c.module_a, c.face_a), (c.module_b, c.face_b)
        if plate in dock and {a, b} == dock:
            return True
        if plate not in dock and a == plate:
            return True
    return False
