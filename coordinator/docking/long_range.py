"""Long range (paper III-A, IV-A): inverse kinematics to the middle of the IR band, then a spiral.

The kinematic model of both chains (configuration and sensed angles), the
goal the mated pose backed off to the approach gap, IK (Newton/SVD), and the
joints commanded there. The two faces get their emitter slots first. It ends
when each face sees the other; if they do not, goals on rings around the
first one (a spiral search), until they do. A goal the moving chain cannot
reach (:mod:`coordinator.kinematics.feasibility`) fails before anything moves.
A move that stalls on its way goes back and tries the straight line (beyond
the paper, :func:`unstick`).
"""

from __future__ import annotations

import math

import numpy as np

from bus.proto import polybot_pb2 as pb
from coordinator.docking.context import DockContext
from coordinator.docking.guarded import guarded_close
from coordinator.docking.motion import Motion, move, move_face
from coordinator.docking.phase import Done, Phase, PhaseFailed, Script
from coordinator.kinematics import feasibility
from physics.parts.geometry import interpolate_pose, transform
from physics.parts.mating import mated_pose, nearest_orientation


def choose_orientation(ctx: DockContext) -> None:
    """Set ``ctx.orientation`` to the mating orientation nearest the faces' poses now: chosen
    once, before anything moves, so the IR slots and every later goal share it."""
    ctx.orientation = nearest_orientation(*ctx.poses())


def plan(ctx: DockContext, lateral: tuple[float, float] = (0.0, 0.0),
         further: float = 0.0) -> np.ndarray:
    """The goal: mated on the target face in ``ctx.orientation``, the approach gap (and
    ``further``) apart, moved ``lateral`` (y, z in the target face's frame)."""
    return mated_pose(ctx.poses()[1] @ transform((0.0, lateral[0], lateral[1])),
                      ctx.orientation, ctx.gap + further)


def guarded(ctx: DockContext) -> bool:
    """Does this docking go by a standoff and the guarded close (profile: long chains)?"""
    p = ctx.profile
    return p.standoff_m > 0.0 and len(ctx.model.mover.module_ids) >= p.guard_min_joints


def approach(ctx: DockContext, goal: np.ndarray, patience_s: float = 2.0,
             by_vias: bool = False) -> Motion:
    """To ``goal``, or (with a standoff) to the goal backed off by it, along the straight
    line from where the tip is (via poses) when guarded or ``by_vias``; the guarded close
    goes on from there. True when the last move arrived. Beyond the paper (III-A moves
    straight to the goal): a long chain's tip sweeps a wide path in one long joint-space
    move, and it ran through the target plate."""
    p = ctx.profile
    if not guarded(ctx) and not by_vias:
        return (yield from move_face(ctx, goal, patience_s=patience_s,
                                     required=False, same_branch=False))
    start = ctx.poses()[0]
    end = plan(ctx, (0.0, 0.0), p.standoff_m) if guarded(ctx) else goal
    vias = max(1, math.ceil(float(np.linalg.norm(end[:3, 3] - start[:3, 3])) / p.via_step_m))
    reached = False
    for i in range(1, vias + 1):
        reached = yield from move_face(ctx, interpolate_pose(start, end, i / vias),
                                       patience_s=patience_s,
                                       tolerance=p.via_tolerance_rad if i < vias else None,
                                       required=False, synchronised=True, aim_past_lag=False)
    return reached


def unstick(ctx: DockContext, start: dict[int, float], goal: np.ndarray) -> Motion:
    """The one move stalled on its way: back to where it started, then to ``goal`` by via
    poses on the straight line; a stall again fails the phase. Beyond the paper: a sweep
    that passes beside the target plate can catch the target module's side
    (g3_two_nodes_3d tuning trial 25: 5 mm behind its plane, 49 mm beside it, stalled)."""
    if not ((yield from move(ctx, start, patience_s=10.0))
            and (yield from approach(ctx, goal, patience_s=10.0, by_vias=True))):
        raise PhaseFailed(*ctx.waiting)


def check_reach(ctx: DockContext, goal: np.ndarray) -> feasibility.Verdict:
    """Before anything moves: a goal out of reach (the chain's reach, the joint limits, a
    way through the robot itself) fails now, with the figures."""
    p = ctx.profile
    chain = ctx.model.mover
    verdict = feasibility.check(chain, goal, np.array(ctx.theta(chain)), ctx.mode,
                                feasibility.body_of(ctx.sheet.length, ctx.sheet.width,
                                                    ctx.sheet.height, ctx.sheet.mass,
                                                    ctx.sheet.torque_limit, p.overload_fraction),
                                p.long_range_ik_m, p.long_range_ik_rad)
    if not verdict.ok:
        raise PhaseFailed(verdict.reason, verdict.value, verdict.limit)
    return verdict


def look(ctx: DockContext) -> Motion:
    """Look for the other face for ``acquire_s``: True once each face sees the other."""
    since = ctx.now
    while ctx.now - since < ctx.profile.acquire_s:
        yield
        peak = ctx.ir.peak(since)
        ctx.wait_for(pb.REASON_IR_NOT_SEEN, min(peak.values()) if len(peak) == 2 else 0,
                     ctx.profile.ir_seen_counts)
        if ctx.ir.sees(since):
            return True
    return False


def spiral(ctx: DockContext) -> list[tuple[float, float]]:
    """Lateral offsets (y, z in the target face's frame), ring by ring outwards."""
    points = []
    for ring in range(1, ctx.profile.spiral_rings + 1):
        r = ring * ctx.profile.spiral_step_m
        if ctx.planar:
            # In-plane only: a face's z is its hinge axis (DH), so its y lies in the plane.
            points += [(r, 0.0), (-r, 0.0)]
        else:
            n = 4 * ring
            points += [(r * math.cos(2 * math.pi * i / n), r * math.sin(2 * math.pi * i / n))
                       for i in range(n)]
    return points


class LongRange(Phase):
    phase = pb.LONG_RANGE

    def method(self, ctx: DockContext) -> int:
        return pb.METHOD_INVERSE_KINEMATICS

    def run(self, ctx: DockContext) -> Script:
        choose_orientation(ctx)
        goal = plan(ctx)
        verdict = check_reach(ctx, goal)
        ctx.ir.start(ctx.now, ctx.orientation)
        if verdict.alternative is not None:    # the branch clear of the robot, then the goal
            yield from move(ctx, dict(zip(ctx.model.mover.module_ids, verdict.alternative)),
                            patience_s=10.0)
        start = dict(zip(ctx.model.mover.module_ids, ctx.theta(ctx.model.mover)))
        if not (yield from approach(ctx, goal, patience_s=10.0)):
            if guarded(ctx) or ctx.waiting[0] != pb.REASON_JOINTS_STALLED:
                raise PhaseFailed(*ctx.waiting)
            yield from unstick(ctx, start, goal)
        further, why = 0.0, "each face sees the other"
        seen = yield from look(ctx)
        if seen and guarded(ctx):
            # At the standoff: in by the IR, then look again where it ended (the model's
            # gap there is where the spiral goes, if it must).
            why = yield from guarded_close(ctx, lambda gap: plan(ctx, further=gap - ctx.gap))
            further = float(ctx.model_offset()[0]) - ctx.gap
            seen = yield from look(ctx)
        if seen:
            return Done(pb.METHOD_INVERSE_KINEMATICS, why)
        # Spiral search (paper IV-A): goals around the first, ring by ring.
        for point in spiral(ctx):
            goal = plan(ctx, point, further)
            if not (yield from move_face(ctx, goal, required=False,
                                         same_branch=guarded(ctx))):
                continue
            if (yield from look(ctx)):
                return Done(pb.METHOD_SPIRAL_SEARCH, f"each face sees the other at spiral point "
                            f"{point[0] * 1e3:.0f}, {point[1] * 1e3:.0f} mm")
        raise PhaseFailed(*ctx.waiting)
