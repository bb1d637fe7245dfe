"""Short range (paper III-C, III-D, IV-C): forward past contact, wiggling until latched.

Open-loop forward moves along the face normal past contact, in short
steps. A G2 (SMA) latch is opened first (medium range already asked for it)
and short range only presses with the latches open: the wiggles come after
the latches are allowed to close (paper III-D), in the latch phase. A
passive (G3) latch is snapped shut by the press itself, so short range
presses and wiggles (left/right and yaw, in 3-D also up/down and pitch)
until latched, each retry from where medium range left the face, and stops
whatever move it is in once the latch snaps. Pressed in
but not latched, it gives way to the pins' bores (which pull the plate toward
its seat) and presses on straight from where the plate settled; a 3-D chain
gives way until the face stops turning and a retry keeps the turn the plate
settled to (the stiff press had held it turned in its bores), a planar one
gives way a fixed while (:mod:`coordinator.docking.settle`).

In 3-D a press, once the face is blocked, pushes the rest of its depth as a
force along the normal rather than aiming at a pose past the other plate
(:func:`~coordinator.docking.press.push_along`): the pose-aimed press slid
and twisted the plate out of reach of its bores (beyond the paper; on tuning
trials 0-127 g3_two_nodes_3d went from 109 to 125 docked, g3_dock_3d from 118
to 121).

In 3-D each try does that twice: first with a straight press alone, then
with the tilt search and the wiggle (beyond the paper). Most 3-D plates
seat once given way to the bores, and the tilt search and wiggle before
the give-way took about 40 of the 120 s a trial has: tuning trials 2 and 5
of g3_dock_3d and 7 of g3_two_nodes_3d latched pressing on after giving
way, 42-52 s into short range, and those that ran out of time did so on
their second try.
"""

from __future__ import annotations

from collections.abc import Generator

import numpy as np

from bus.proto import polybot_pb2 as pb
from coordinator.docking.context import DockContext
from coordinator.docking.motion import move_face, until_latched, wait_latches
from coordinator.docking.phase import Done, Phase, PhaseFailed, Script
from coordinator.docking.press import press
from coordinator.docking.settle import give_way_to_bores, retry_from


class ShortRange(Phase):
    phase = pb.SHORT_RANGE

    def method(self, ctx: DockContext) -> int:
        return pb.METHOD_WIGGLE

    def run(self, ctx: DockContext) -> Script:
        p = ctx.profile
        faces = ctx.faces
        if ctx.latched():
            return Done(pb.METHOD_WIGGLE, "already latched (a passive latch snapped in medium range)")
        # Every press starts from where medium range left the face: a press
        # that went wrong (an edge caught, the plate turned) is not built on.
        ctx.press_from = ctx.poses()[0], max(0.0, float(ctx.model_offset()[0]))
        if not ctx.sheet.latch.passive:
            for face in faces:
                ctx.latch(face, pb.LATCH_ACTION_OPEN)
            if not (yield from wait_latches(ctx, pb.LATCH_OPEN, faces, p.sma_wait_s)):
                raise PhaseFailed(*ctx.waiting)
            # Paper III-D: forward moves with the latches open; the wiggles come after the
            # latches are allowed to close (the latch phase).
            yield from press(ctx, *ctx.press_from, wiggling=False)
            return Done(pb.METHOD_INVERSE_KINEMATICS,
                        "pressed past contact with the latches open (G2 is blind here)")
        start = ctx.press_from[0]
        # 3-D: a straight press first, then one with the tilt search and the wiggle.
        passes = (True,) if ctx.planar else (False, True)
        for attempt in range(p.short_tries):
            ctx.wait_for(pb.REASON_PINS_NOT_SEATED, attempt, p.short_tries)
            if attempt:
                yield from until_latched(ctx, move_face(ctx, start, required=False))
            for wiggling in passes:
                label = f"press {attempt + 1}" + ("" if wiggling else ", before the tilt search")
                seated = yield from seat(ctx, start, wiggling, label)
                if isinstance(seated, Done):
                    return seated
                settled = seated
            # The next try from medium range's end (3-D: turned as the bores turned the plate).
            start = retry_from(ctx, settled)
        raise PhaseFailed(pb.REASON_PINS_NOT_SEATED, p.short_tries, p.short_tries)


def seat(ctx: DockContext, start: np.ndarray, wiggling: bool,
         label: str) -> Generator[None, None, Done | np.ndarray]:
    """Press from ``start`` (``wiggling``: with the tilt search and the wiggle), give way to the
    bores, press on straight from where the plate settled. Returns the phase's ``Done`` once
    latched (``label`` names the press in it), or the settled pose if not."""
    yield from until_latched(ctx, press(ctx, start, ctx.press_from[1], wiggling))
    if ctx.latched():
        return Done(pb.METHOD_WIGGLE, f"latched on {label}")
    # Pressed in but not home: let the bores pull the plate to the seat, then
    # press on straight from where it settled.
    yield from until_latched(ctx, give_way_to_bores(ctx))
    if ctx.latched():
        return Done(pb.METHOD_WIGGLE, f"latched giving way, {label}")
    settled = ctx.poses()[0]
    yield from until_latched(ctx, press(ctx, settled, 0.0, wiggling=False))
    if ctx.latched():
        return Done(pb.METHOD_WIGGLE, f"latched after giving way, {label}")
    return settled
