"""Long range's guarded close (G2): from the standoff in along the target's normal, by the IR.

Beyond the paper (III-A aims the kinematic model at the middle of the IR band):
a 24-segment G2 arm's model puts its tip tens of millimetres off along the
normal (encoder bias, backlash, connection slop), more than half the band, so
the model alone ends outside it or in contact. The G2 readings cannot tell the
gap by their level (the lensed parts' curve rises and falls again, and a
lateral offset changes it more), but their *far pairs* (an emitter and the
receiver that see each other only from afar: dark at the aligned pose within
the band) do: their share of the summed readings is nil below about 50 mm
and grows steadily beyond, whatever the lateral offset within 30 mm, the yaw
or the parts' variation (the nominal model with sampled plates: the share
crosses 5 % at 55 +- 2 mm). So the face steps along the normal until that share
crosses ``guard_far_share``, finds by interpolation where the kinematic model
had it at the crossing, and moves on by the crossing gap less the approach gap:
relative moves of a few centimetres the model makes well.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache

import numpy as np

from bus.proto import polybot_pb2 as pb
from coordinator import medium_range as mr
from coordinator.docking.context import DockContext
from coordinator.docking.medium_range import readings
from coordinator.docking.motion import Motion, move_face, moved
from coordinator.docking.phase import PhaseFailed
from physics.parts.mating import aligned_offset


@lru_cache(maxsize=None)
def far_pairs(generation: str) -> np.ndarray:
    """Mask of the centering readings dark at the aligned pose at G2's working gap."""
    return mr.centering_model(generation, aligned_offset(mr.G2_WORKING_GAP)) < 1.0


def far_share(generation: str, r: np.ndarray) -> float:
    """The far pairs' share of the summed readings (0 when nothing is read)."""
    total = float(np.sum(np.maximum(r, 0.0)))
    return float(np.sum(np.maximum(r[far_pairs(generation)], 0.0))) / total if total > 0 else 0.0


@lru_cache(maxsize=None)
def crossing_gap(generation: str, share: float) -> float:
    """The aligned gap (m) at which the nominal far share first exceeds ``share``."""
    gaps = np.arange(0.020, 0.150, 0.0005)
    offsets = np.tile(aligned_offset(0.0), (len(gaps), 1))
    offsets[:, 0] = gaps
    shares = np.array([far_share(generation, r) for r in mr.centering_model(generation, offsets)])
    above = np.nonzero(shares > share)[0]
    if not above.size:
        raise ValueError(f"{generation}: the far pairs' share never reaches {share}")
    return float(gaps[above[0]])


Goal = Callable[[float], np.ndarray]
"""The face's goal on the target's normal at a gap (m) as the kinematic model has it."""


def to_model_gap(ctx: DockContext, goal: Goal, gap: float) -> Motion:
    """Move the face to where the kinematic model puts it ``gap`` from the target."""
    return (yield from move_face(ctx, goal(gap), required=False, synchronised=True,
                                 aim_past_lag=False))


def settle(ctx: DockContext, timeout_s: float) -> Motion:
    """Wait until no joint of the moving chain has moved ``settled_rad`` for ``settle_s``: a
    long chain's tip rings on after its joints arrive, and its readings would mix poses."""
    p = ctx.profile
    modules = ctx.model.mover.module_ids
    start = still_since = ctx.now
    last = {m: ctx.angles[m] for m in modules}
    while ctx.now - still_since < p.settle_s and ctx.now - start < timeout_s:
        yield
        if moved(ctx, last, modules):
            still_since, last = ctx.now, {m: ctx.angles[m] for m in modules}


def until_at_goal(ctx: DockContext, gap: float, timeout_s: float) -> Motion:
    """Wait until the model's face is within ``guard_arrived_m`` of its goal ``gap`` out on
    the target's normal (in gap and laterally), or ``timeout_s``: a long chain's joints come
    within their tolerance while its tip is still centimetres short, and it swings on about
    the goal for seconds, which the model follows; judged mid-swing, it ends anywhere in the
    swing (g2_long_range_24 tuning trials 25 and 31 ended 0.5 s after the last move, 31 mm
    sideways and 52 mm out; waiting 3 s for stillness ended trials 17, 20 and 22 at the
    bottom of the overshoot, 16-20 mm out; the gap alone, trials 3 and 19 at 37 and 30 mm
    sideways)."""
    start = ctx.now
    while ctx.now - start < timeout_s:
        offset = ctx.model_offset()
        if math.hypot(float(offset[0]) - gap, float(offset[1]), float(offset[2])) \
                <= ctx.profile.guard_arrived_m:
            return
        yield


def guarded_close(ctx: DockContext, goal: Goal) -> Motion:
    """Step along the normal until the far share crosses ``guard_far_share``; from there on
    to the approach gap, until the model's face gets there; returns why it ended.
    Fails when no crossing shows within ``guard_steps`` steps."""
    p = ctx.profile
    edge = crossing_gap(ctx.gen, p.guard_far_share)
    previous: tuple[float, float] | None = None            # (model gap, far share)
    for step in range(p.guard_steps):
        ctx.wait_for(pb.REASON_GAP_NOT_FOUND, step, p.guard_steps)
        yield from settle(ctx, p.guard_settle_s)
        r = yield from readings(ctx, ctx.now)
        share, gap = far_share(ctx.gen, r), float(ctx.model_offset()[0])
        far = share > p.guard_far_share
        if previous is not None and (previous[1] > p.guard_far_share) != far:
            at = gap + (previous[0] - gap) * (p.guard_far_share - share) / (previous[1] - share)
            aim = at - (edge - ctx.gap)
            yield from to_model_gap(ctx, goal, aim)
            yield from until_at_goal(ctx, aim, p.guard_end_s)
            return f"the far pairs' share crossed {p.guard_far_share:.2f} at model gap " \
                   f"{at * 1e3:.0f} mm"
        previous = (gap, share)
        yield from to_model_gap(ctx, goal, gap - p.guard_step_m if far else gap + p.guard_step_m)
    raise PhaseFailed(pb.REASON_GAP_NOT_FOUND, p.guard_steps, p.guard_steps)
