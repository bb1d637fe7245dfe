"""Medium range (paper III-B, IV-B): small incremental moves ``T_g = T . T_o`` from the IR readings.

By computed offset, centering or ``auto`` (computed offset in its
well-conditioned band, else centering), until the faces are centred at the
profile's end gap (G2: just above its blind distance; G3: about a
millimetre), or a step asked to close in and the face barely moved: the
plates touch (a tilted plate's edge). The IR readings come from
:mod:`coordinator.ir_readings`, in a virtual target frame turned so that every
mating orientation looks like the optics' aligned pose. On G2 the latches are
opened here already: the SMA takes about ten seconds (paper III-D).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Generator

import numpy as np

from bus.proto import polybot_pb2 as pb
from coordinator import medium_range as mr
from coordinator.docking.centering import CenteringPolicy, Step
from coordinator.docking.context import DockContext
from coordinator.docking.motion import move_face
from coordinator.docking.phase import Done, Phase, PhaseFailed, Script
from physics.parts.geometry import invert
from physics.parts.mating import offset_transform

log = logging.getLogger("polybot.coordinator")

METHODS = {"auto": pb.METHOD_AUTO, "centering": pb.METHOD_CENTERING,
           "computed_offset": pb.METHOD_COMPUTED_OFFSET}


def _mm_deg(offset: np.ndarray) -> np.ndarray:
    """A 6-D offset in mm and degrees, for the debug log."""
    return np.round(offset * np.array([1e3, 1e3, 1e3, *(3 * [180 / math.pi])]), 3)


def readings(ctx: DockContext, since: float) -> Generator[None, None, np.ndarray]:
    """Wait for a fresh, overlap-free set of both faces' readings; stop moving if they stop."""
    assert ctx.ir.readings is not None
    p = ctx.profile
    held = False
    while True:
        r = ctx.ir.readings.centering_readings(since)
        if r is not None:
            return r
        waited = ctx.now - since
        if waited > p.lost_readings_s and not held:
            ctx.hold(ctx.model.mover.module_ids)
            held = True
        if waited > p.give_up_readings_s:
            raise PhaseFailed(pb.REASON_IR_LOST, waited, p.give_up_readings_s)
        yield


class MediumRange(Phase):
    phase = pb.MEDIUM_RANGE

    def method(self, ctx: DockContext) -> int:
        return METHODS[ctx.task.medium_method]

    def run(self, ctx: DockContext) -> Script:
        p = ctx.profile
        method_name = ctx.task.medium_method
        if ctx.latched():
            return Done(pb.METHOD_LATCHING, "already latched: nothing to centre")
        if not ctx.sheet.ir.guides(ctx.orientation):
            raise PhaseFailed(pb.REASON_ORIENTATION_UNGUIDED, ctx.orientation * 90)
        ctx.ir.renew(ctx.orientation)
        if not ctx.sheet.latch.passive and ctx.task.wants("short_range"):
            # "The two latches are opened" (paper III-D): the SMA needs ~10 s; start now.
            for face in ctx.faces:
                ctx.latch(face, pb.LATCH_ACTION_OPEN)
        policy = CenteringPolicy(ctx.sheet, p, ctx.planar)
        end_gap = p.medium_end_gap_m
        last: mr.OffsetEstimate | None = None
        used = METHODS[method_name]
        since = ctx.now
        asked_close, model_gap, blocked = 0.0, math.inf, 0
        for steps in range(p.medium_max_steps):
            ctx.wait_for(pb.REASON_NOT_CENTRED, steps, p.medium_max_steps)
            r = yield from readings(ctx, since)
            model = ctx.model_offset()
            chosen = method_name
            if method_name == "auto":
                chosen = "centering" if policy.handed_over else mr.choose_method(
                    ctx.gen, r, last, ambient=p.ambient_counts).method
            step: Step | None = None
            if chosen == "computed_offset":
                assert ctx.ir.readings is not None
                r16 = ctx.ir.readings.estimate_readings(since)
                est = mr.estimate_offset(ctx.gen, r16, last.offset if last and last.converged
                                         else model, ambient=p.ambient_counts)
                last = est
                if est.converged:
                    policy.calibrate_gap(model, est.gap)
                    step = policy.offset(est.offset, end_gap,
                                         translation_only=method_name == "auto")
                    used = pb.METHOD_COMPUTED_OFFSET
                elif method_name == "computed_offset":
                    raise PhaseFailed(pb.REASON_NOT_CENTRED, steps, p.medium_max_steps)
            if step is None:
                step = policy.centering(r, model, end_gap)
                used = pb.METHOD_CENTERING
            at, delta, done = step
            stuck = (float(at[0]) < p.blocked_within_m and asked_close < -p.blocked_min_m
                     and model[0] - model_gap > p.blocked_fraction * asked_close)
            blocked = blocked + 1 if stuck else 0
            why = "centred at the end gap"
            if blocked >= p.blocked_steps:
                why = "the face stopped moving in: the plates touch"
                # Steps asked to close in and the face barely moved: the plates
                # touch (an edge, when tilted). Short range takes it from here.
                log.debug("%.2f s medium: blocked at model gap %.2f mm", ctx.now, model[0] * 1e3)
                done = True
            log.debug("%.2f s medium %s: model %s est %s delta %s done %s", ctx.now, chosen,
                      _mm_deg(model), _mm_deg(at), _mm_deg(delta), done)
            ctx.debug.on_medium_step(used, r, model, at, delta,
                                     policy.error if used == pb.METHOD_CENTERING else None)
            if done:
                ctx.hold(ctx.model.mover.module_ids)
                return Done(used, why)
            asked_close, model_gap = float(delta[0]), float(model[0])
            t_o = invert(offset_transform(at)) @ offset_transform(at + delta)
            t_m, _ = ctx.poses()
            yield from move_face(ctx, t_m @ t_o, speed=p.small_speed_rad_s, patience_s=0.6,
                                 required=False)
            since = ctx.now
        raise PhaseFailed(pb.REASON_NOT_CENTRED, p.medium_max_steps, p.medium_max_steps)
