"""The coordinator's debug channel: what it decided and estimated, for people debugging a run.

Not a robot-bus topic (``debug/coordinator`` would never fit CAN): the
module publishes it beside its hardware plane, and the recorder logs it,
so a log says not only what the coordinator did but why. The docking
script calls the few ``on_...`` hooks below; each builds one typed
:class:`~bus.proto.polybot_pb2.CoordinatorDebug` message.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from bus.proto import polybot_pb2 as pb
from physics.parts.geometry import quat_from_matrix

Send = Callable[[pb.CoordinatorDebug], None]


def plate_pose(module_id: int, face: int, t: np.ndarray) -> pb.PlatePose:
    """A 4x4 pose as a ``PlatePose`` (position and unit quaternion)."""
    w, x, y, z = (float(v) for v in quat_from_matrix(t))
    return pb.PlatePose(module_id=module_id, face=face, px=float(t[0, 3]), py=float(t[1, 3]),
                        pz=float(t[2, 3]), qw=w, qx=x, qy=y, qz=z)


def face_offset(p: np.ndarray) -> pb.FaceOffset:
    """A 6-D offset (gap, y, z in m; roll, pitch, yaw in rad) in mm and degrees."""
    mm, deg = (float(v) * 1e3 for v in p[:3]), (math.degrees(float(v)) for v in p[3:])
    return pb.FaceOffset(**dict(zip(("gap_mm", "y_mm", "z_mm"), mm)),
                         **dict(zip(("roll_deg", "pitch_deg", "yaw_deg"), deg)))


def reading_summary(readings: np.ndarray) -> pb.ReadingSummary:
    r = np.asarray(readings, dtype=float).reshape(-1)
    if not r.size:
        return pb.ReadingSummary()
    return pb.ReadingSummary(count=int(r.size), min_counts=float(r.min()),
                             max_counts=float(r.max()), mean_counts=float(r.mean()))


class DebugChannel:
    """Builds and sends the coordinator's debug messages; silent when ``send`` is None."""

    def __init__(self, send: Send | None = None) -> None:
        self._send = send
        self.epoch = 0
        self.phase: int = pb.DOCK_PHASE_NONE
        self.method: int = pb.METHOD_NONE

    @property
    def enabled(self) -> bool:
        return self._send is not None

    def _emit(self, event: int, **fields: object) -> None:
        if self._send is not None:
            self._send(pb.CoordinatorDebug(epoch=self.epoch, event=event, phase=self.phase,
                                           method=self.method, **fields))

    def on_belief(self, faces: Mapping[tuple[int, int], np.ndarray],
                  latches: Mapping[tuple[int, int], int]) -> None:
        """The docking faces where the kinematic model puts them, and their latches."""
        if self._send is None:
            return
        self._emit(pb.DEBUG_TICK,
                   belief=[plate_pose(m, f, t) for (m, f), t in faces.items()],
                   latches=[pb.LatchBelief(module_id=m, face=f, state=latches.get((m, f), 0))
                            for m, f in faces])

    def on_phase(self, phase: int, started: bool, method: int, ok: bool = False,
                 why: str = "", failure: int = 0) -> None:
        self.phase, self.method = phase, method or self.method
        self._emit(pb.DEBUG_PHASE_STARTED if started else pb.DEBUG_PHASE_ENDED, ok=ok,
                   end_reason=why, failure=failure)

    def on_move(self, goal: np.ndarray, face: tuple[int, int], converged: bool,
                residual_m: float, residual_rad: float) -> None:
        """An IK move to a face pose: the goal and how close the solution came."""
        if self._send is None:      # nothing to build the message for
            return
        self._emit(pb.DEBUG_MOVE, ik_goal=plate_pose(face[0], face[1], goal),
                   ik_converged=converged, ik_residual_mm=residual_m * 1e3,
                   ik_residual_deg=math.degrees(residual_rad))

    def on_medium_step(self, method: int, readings: np.ndarray, model: np.ndarray,
                       estimate: np.ndarray, step: np.ndarray,
                       centering: tuple[float, float] | None) -> None:
        """One medium-range step: the readings, the offsets believed, the move asked."""
        self.method = method
        if self._send is None:
            return
        lateral, angle = centering or (0.0, 0.0)
        self._emit(pb.DEBUG_MEDIUM_STEP, readings=reading_summary(readings),
                   model_offset=face_offset(model), estimated_offset=face_offset(estimate),
                   step=face_offset(step), centering_lateral_mm=lateral * 1e3,
                   centering_angle_deg=math.degrees(angle))
