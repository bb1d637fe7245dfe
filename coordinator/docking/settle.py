"""Giving way until the plate has settled: the pins' bores stop turning it.

A G3 plate pressed in but not latched sits turned in its bores: the joints
pressing it are at their torque limit and the plate turns until the bores'
guide balances what they push (beyond the paper). Held limp (re-held where
the joints are) the bores pull it home over a few seconds, at a rate no fixed
wait fits; the joint encoders see the face turn (the kinematic model tracks a
change of the face's angle to a few tenths of a degree), so the face is let
go until that change stops.

A planar chain keeps the fixed wait (``seat_relax_s``) and retries from
medium range's end as it was: the settling was measured on 3-D chains only,
and the longer give-way timed out tuning trial 14 of g3_dock_7_1.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from coordinator.docking.context import DockContext
from coordinator.docking.motion import Motion, give_way
from physics.parts.geometry import rotation_angle


def still(ctx: DockContext, window_s: float, within_rad: float) -> Callable[[], bool]:
    """A test that is true once the model's moving face turned less than ``within_rad`` over
    the last ``window_s`` seconds (never before ``window_s`` has passed)."""
    history: list[tuple[float, np.ndarray]] = []

    def settled() -> bool:
        pose = ctx.poses()[0]
        history.append((ctx.now, pose))
        while len(history) > 1 and history[1][0] <= ctx.now - window_s:
            history.pop(0)
        then, old = history[0]
        if ctx.now - then < window_s - 1e-9:
            return False
        return rotation_angle(old[:3, :3].T @ pose[:3, :3]) < within_rad

    return settled


def give_way_until_settled(ctx: DockContext) -> Motion:
    """Give way (:func:`~coordinator.docking.motion.give_way`) until latched, or the face has
    stopped turning (``seat_still_s``, ``seat_still_rad``), or has backed ``seat_drift_m``
    off the other plate (it sinks under the chain's weight), or ``seat_relax_max_s``."""
    p = ctx.profile
    settled = still(ctx, p.seat_still_s, p.seat_still_rad)
    # From contact at the nearest: a face let go after a press springs back that far.
    gap = max(0.0, float(ctx.model_offset()[0]))

    def falling() -> bool:      # the chain sinks off the plate under its weight: not seating
        return float(ctx.model_offset()[0]) - gap > p.seat_drift_m

    yield from give_way(ctx, p.seat_relax_max_s,
                        until=lambda: ctx.latched() or falling() or settled())


def give_way_to_bores(ctx: DockContext) -> Motion:
    """A planar chain gives way ``seat_relax_s``; a 3-D one until settled
    (:func:`give_way_until_settled`)."""
    if ctx.planar:
        return give_way(ctx, ctx.profile.seat_relax_s)
    return give_way_until_settled(ctx)


def retry_from(ctx: DockContext, settled: np.ndarray) -> np.ndarray:
    """Where the next try starts: medium range's end, for a 3-D chain turned as the plate
    settled (:func:`keeping_turn`), for a planar one as medium range left it."""
    origin = ctx.press_from[0]
    return origin if ctx.planar else keeping_turn(origin, settled)


def keeping_turn(origin: np.ndarray, settled: np.ndarray) -> np.ndarray:
    """``origin``'s position with ``settled``'s orientation: a retry starts where medium
    range left the face, but turned as the bores had turned it, not back to the twist the
    stiff press had."""
    goal = settled.copy()
    goal[:3, 3] = origin[:3, 3]
    return goal
