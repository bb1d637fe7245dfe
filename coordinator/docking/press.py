"""Pressing past contact: along the face normal, a push once the face is blocked, the 3-D
tilt search and the wiggle (paper III-C, III-D), built on :mod:`coordinator.docking.motion`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from coordinator.docking.context import DockContext
from coordinator.docking.motion import Motion, move, move_face
from physics.parts.geometry import invert, transform


def wiggle_offsets(ctx: DockContext) -> list[np.ndarray]:
    """Orthogonal perturbations: left/right and yaw, in 3-D also up/down and pitch, then back."""
    w, a = ctx.profile.wiggle_m, ctx.profile.wiggle_rad
    moves = [(0, w, 0, 0, 0, 0), (0, -w, 0, 0, 0, 0), (0, 0, 0, 0, 0, a), (0, 0, 0, 0, 0, -a)]
    if not ctx.planar:
        moves += [(0, 0, w, 0, 0, 0), (0, 0, -w, 0, 0, 0), (0, 0, 0, 0, a, 0),
                  (0, 0, 0, 0, -a, 0)]
    moves.append((0, 0, 0, 0, 0, 0))
    return [transform(m[:3], m[3:]) for m in moves]


def wiggle(ctx: DockContext, press: np.ndarray) -> Motion:
    """Orthogonal perturbations about the pressed pose, until latched (paper III-C, III-D)."""
    for offset in wiggle_offsets(ctx):
        if ctx.latched():
            return
        yield from move_face(ctx, press @ offset, speed=ctx.profile.small_speed_rad_s,
                             patience_s=0.3, required=False)


def seek_tilt(ctx: DockContext, t_m: np.ndarray, depth: Callable[[], float]) -> Motion:
    """3-D, pressed at a tilted plate's edge: lightly pressed (``tilt_preload_m`` past where
    the face stopped), tilt the face by ``tilt_step_rad`` each way about the two in-face
    axes and keep a tilt it goes deeper with (a plate flush with the other one goes in
    further than one standing on its edge). Returns the tilt found, in ``t_m``'s frame.

    Beyond the paper: medium range in 3-D can end 4-6 degrees tilted that the IR's
    balance never showed (g3_dock_3d tuning trials 1 and 4: the readings balanced 5-6
    degrees off in tilt at 11-16 mm, where the nominal model sees a degree), and the
    pins seat only within a degree. The contact is the only sensor left there; a full
    press drives the joints to their torque limit, where they no longer follow a tilt.
    """
    p = ctx.profile
    a = p.tilt_step_rad
    probes = [transform((0, 0, 0), rpy) for rpy in
              ((0, a, 0), (0, -a, 0), (0, 0, a), (0, 0, -a))]
    tilt = np.eye(4)

    def light(at: float, r: np.ndarray) -> Motion:
        return (yield from move_face(ctx, t_m @ transform((at, 0, 0)) @ r,
                                     speed=p.small_speed_rad_s, patience_s=0.3,
                                     required=False))

    # Every probe and its untilted reference aim at the same depth: a face that moves
    # freely reaches it either way, and nothing is kept.
    goal = depth() + p.tilt_preload_m
    yield from light(goal, tilt)
    for _ in range(p.tilt_rounds):
        kept = False
        for probe in probes:
            if ctx.latched():
                return tilt
            ref = depth()
            yield from light(goal, tilt @ probe)
            kept = depth() - ref > p.tilt_deeper_m
            if kept:
                tilt, goal = tilt @ probe, depth() + p.tilt_preload_m
            yield from light(goal, tilt)
            if kept:
                break
        if not kept:
            break
    return tilt


def push_along(ctx: DockContext, held: dict[int, float], normal: np.ndarray,
               depth: float) -> Motion:
    """Push the face ``depth`` along ``normal`` from the joints' targets ``held``: the joints
    turned along J_v^T n, the direction in which equal position loops make a pure force
    along the normal once the face is blocked.

    An IK goal past a blocked face is a pose the joints cannot reach; what they can is the
    nearest pose in joint space, which slides and twists the face as it presses (the
    further, the more: g3_two_nodes_3d tuning trial 52 twisted 1.4 -> 4.7 degrees over a
    6 mm press, and the pins seat within a degree). Beyond the paper.
    """
    chain = ctx.model.mover
    jv = chain.jacobian(ctx.theta(chain))[:3]
    g = jv.T @ normal
    g[[j for j, m in enumerate(chain.module_ids) if m in ctx.dead]] = 0.0
    norm2 = float(g @ g)
    if norm2 <= 0.0:
        return False
    scale = depth / norm2
    targets = {m: held[m] + scale * float(gj) for m, gj in zip(chain.module_ids, g)}
    return (yield from move(ctx, targets, ctx.profile.small_speed_rad_s, patience_s=1.0,
                            synchronised=True))


def press(ctx: DockContext, t_m: np.ndarray, gap: float, wiggling: bool = True) -> Motion:
    """From pose ``t_m``, ``gap`` from contact: forward along the face normal past contact,
    then (``wiggling``) wiggle while pressing until latched. Leaves the pressed pose in
    ``ctx.pressed_at``."""
    p = ctx.profile
    travel = gap + p.press_m

    def along() -> float:          # how far the face has gone along the press
        return float((invert(t_m) @ ctx.poses()[0])[0, 3])

    # In short straight steps: one long joint-space move would swing the
    # face off the line between the plates.
    steps = max(1, math.ceil(travel / p.forward_step_m))
    free = True
    for i in range(1, steps + 1):
        before, held = along(), ctx.held_targets()
        goal = t_m @ transform((travel * i / steps, 0.0, 0.0))
        yield from move_face(ctx, goal, speed=p.small_speed_rad_s,
                             patience_s=1.0 if i == steps else 0.3, required=False)
        free = along() - before > 0.5 * travel / steps
        if not free and not ctx.planar and travel > before:
            # Blocked: the rest of the press as a push (see push_along).
            yield from push_along(ctx, held, t_m[:3, 0], travel - before)
            goal = t_m @ transform((travel, 0.0, 0.0))
            break
    # Still moving freely at the end: the plates are further apart than the
    # model believes (G2 cannot see the gap). Go on until they touch.
    extra = 0.0
    while free and extra < p.press_search_m:
        before = along()
        extra += p.forward_step_m
        goal = t_m @ transform((travel + extra, 0.0, 0.0))
        yield from move_face(ctx, goal, speed=p.small_speed_rad_s, patience_s=0.5,
                             required=False)
        free = along() - before > 0.5 * p.forward_step_m
    if wiggling and not ctx.planar and p.tilt_rounds and not ctx.latched():
        tilt = yield from seek_tilt(ctx, t_m, along)
        goal = goal @ tilt
        yield from move_face(ctx, goal, speed=p.small_speed_rad_s, patience_s=0.5,
                             required=False)
    ctx.pressed_at = goal
    if wiggling:
        yield from wiggle(ctx, goal)
