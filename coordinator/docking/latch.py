"""Latch (paper III-C, III-D, IV-C): the latches closed and confirmed, then the press relaxed.

An SMA (G2) latch is let close over the pins (the spring); while it closes,
the face gives way to the pins' bores and presses on straight from where it
settled (beyond the paper: see :func:`reseat`); then, if not latched, the face
wiggles (the paper's order, III-D: "after the latches are allowed to close,
it is beneficial to add orthogonal perturbations"). If the latches still hold
nothing, legs resting on the pins only need the pins seated again; latches
closed over nothing open and the face presses again. Confirmed from the latch
reports and the IR: plates blind at contact (G2) read nothing, plates that
see each other docked (G3) read at full strength and say who they are. Then
the joints are held where they are, again and again for a moment, so they
give way to the latch, and the connection joins the robot's topology.
"""

from __future__ import annotations

from bus.proto import polybot_pb2 as pb
from coordinator.docking.context import DockContext
from coordinator.docking.motion import Motion, give_way, move_face, wait_latches
from coordinator.docking.phase import Done, Phase, PhaseFailed, Script
from coordinator.docking.press import press, wiggle


def confirmed(ctx: DockContext) -> bool:
    """Latched by the latch sensors, and the IR agrees (paper III-C, IV-C)."""
    if not ctx.latched():
        return False
    peak = ctx.ir.peak(ctx.now - 0.5)
    if ctx.sheet.ir.blind_gap_m is not None:
        # Recessed parts are blind at contact: docked plates read nothing.
        return bool(peak) and max(peak.values()) < ctx.profile.ir_seen_counts
    # Docked plates see each other at full strength, and say who they are.
    peer = ctx.contacts.get(ctx.moving_face)
    return (bool(peak) and min(peak.values()) >= ctx.profile.docked_counts
            and (peer is None or peer[0] == ctx.target))


def reseat(ctx: DockContext) -> Motion:
    """While the spring closes the latch: give way to the pins' bores, which pull the plate
    toward its seat, then press on straight from where it settled (unless latched by then).

    Beyond the paper: a press past contact can hold the plate off its seat (dragged 1.7 mm
    sideways in the chamfers, tuning trial 31 of g2_grow_arm; stopped 0.55 mm short and
    turned 1.3 degrees, trial 35), where the legs of the closing latch only rest on the pins
    and the wiggles about that pressed pose did not bring it home: trial 31 paid a full SMA
    cycle (73.6 s of the 90 s budget), trial 35 the wiggles. Both now latch on closing.
    """
    yield from give_way(ctx, ctx.profile.seat_relax_s, until=ctx.latched)
    if not ctx.latched():
        yield from press(ctx, ctx.poses()[0], 0.0, wiggling=False)


def resting(ctx: DockContext) -> bool:
    """Every latch still closing once the spring had its time: its legs rest on pins that are
    in the holes but not home, and snap in as soon as the pins seat (no SMA cycle needed)."""
    return all(ctx.latches.get(f) == pb.LATCH_CLOSING for f in ctx.faces)


def close_sma(ctx: DockContext) -> Motion:
    """G2: let the latches close, seat the pins (:func:`reseat`, then the wiggles), and if
    they hold nothing try again, ``short_tries`` times in all.

    Legs resting on the pins (:func:`resting`) only need the pins home: seat them again.
    Beyond the paper: tuning trial 31 of g2_grow_arm rested 17 s, then opened, pressed and
    closed again, a full SMA cycle (~17 s more). Latches closed empty open, and the face
    presses again from where medium range left it.
    """
    p = ctx.profile
    faces = ctx.faces
    for attempt in range(p.short_tries):
        ctx.wait_for(pb.REASON_NOT_LATCHED, attempt, p.short_tries)
        on_pins = resting(ctx)
        if not on_pins:
            for face in faces:
                ctx.latch(face, pb.LATCH_ACTION_CLOSE)
        start = ctx.now
        yield from reseat(ctx)
        while not on_pins and ctx.now - start < p.latch_wait_s and not ctx.latched():
            yield
        # Paper III-D: "after the latches are allowed to close, it is beneficial
        # to add orthogonal perturbations ("wiggling") to ensure a proper fit".
        if not ctx.latched():
            yield from wiggle(ctx, ctx.pressed_at)
        if ctx.latched():
            return
        if resting(ctx):
            continue
        # Closed over nothing: the pins were not in the holes. Open, press again, close.
        for face in faces:
            ctx.latch(face, pb.LATCH_ACTION_OPEN)
        if not (yield from wait_latches(ctx, pb.LATCH_OPEN, faces, p.sma_wait_s)):
            raise PhaseFailed(*ctx.waiting)
        yield from move_face(ctx, ctx.press_from[0], required=False)
        yield from press(ctx, *ctx.press_from, wiggling=False)


class Latch(Phase):
    phase = pb.LATCH

    def method(self, ctx: DockContext) -> int:
        return pb.METHOD_LATCHING

    def run(self, ctx: DockContext) -> Script:
        p = ctx.profile
        if not ctx.sheet.latch.passive:
            yield from close_sma(ctx)
        start = ctx.now
        ctx.wait_for(pb.REASON_LATCH_UNCONFIRMED, 0.0, 0.0)
        while not confirmed(ctx):
            if ctx.now - start > p.confirm_s:
                if not ctx.latched():
                    raise PhaseFailed(pb.REASON_NOT_LATCHED, p.short_tries, p.short_tries)
                raise PhaseFailed(pb.REASON_LATCH_UNCONFIRMED)
            yield
        # Latched: stop pressing, then give way to the latch for a moment (hold
        # where the joints are, again and again) so that the joints settle
        # where the closed chain puts them rather than fight it. The robot has
        # one more connection.
        yield from give_way(ctx, p.relax_s)
        ctx.change_topology(ctx.moving_face, ctx.target_face, joined=True)
        return Done(pb.METHOD_LATCHING, "latched, confirmed by the latch sensors and the IR")
