"""The docking's motion primitives: every move is IK to a face pose, then joint commands.

Each primitive is a generator that yields once a control tick until the move
is over, and returns whether it got there. A joint under load (3-D chains
under gravity) stops short of its command, since the drive's position loop
has no integral term; ``JointState.target_rad - angle_rad`` tells by how
much, so moves are aimed that much further and re-aimed once by what is
still missing (``sag_passes``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Generator, Iterable
from typing import Any

import numpy as np

from bus.flash import Face
from bus.proto import polybot_pb2 as pb
from coordinator.docking.context import DockContext
from coordinator.docking.phase import PhaseFailed
from coordinator.kinematics import DHChain, IKOptions, IKResult, solve_ik

log = logging.getLogger("polybot.coordinator")

Motion = Generator[None, None, Any]


def synchronised_speeds(ctx: DockContext, targets: dict[int, float],
                        speed: float) -> dict[int, float]:
    """Each joint's speed so that all of them arrive together (a straight line in joint space).

    At one speed for all, the joints with little to travel arrive first and the tip of a
    long chain sweeps a wide curve (g2_long_range_24 tuning trials 1, 2, 4, 5 and 12 swept
    through the target plate on their way).
    """
    travel = {m: abs(a - ctx.angles.get(m, a)) for m, a in targets.items()}
    longest = max(travel.values(), default=0.0)
    if longest <= 0.0:
        return {}
    floor = ctx.profile.synchronised_floor * speed
    return {m: max(floor, speed * t / longest) for m, t in travel.items()}


def moved(ctx: DockContext, last: dict[int, float], modules: Iterable[int]) -> bool:
    """Has any of ``modules`` turned more than ``settled_rad`` from its angle in ``last``
    (a joint missing from ``last`` has)?"""
    return any(abs(ctx.angles[m] - last.get(m, math.inf)) > ctx.profile.settled_rad
               for m in modules)


def move(ctx: DockContext, targets: dict[int, float], speed: float | None = None,
         tolerance: float | None = None, patience_s: float = 2.0,
         synchronised: bool = False) -> Motion:
    """Command ``targets``; wait until every joint is there or has stopped.

    True when every joint came within ``tolerance`` (default the profile's
    ``move_tolerance_rad``), or stopped within ``loaded_tolerance_rad`` of its
    target (a joint under load stops short); False when one stopped further
    off or the time ran out. ``synchronised``: every joint arrives at once
    (:func:`synchronised_speeds`).
    """
    p = ctx.profile
    tolerance = p.move_tolerance_rad if tolerance is None else tolerance
    speed = speed or ctx.speed
    start = ctx.now
    travel = max((abs(a - ctx.angles.get(m, a)) for m, a in targets.items()), default=0.0)
    deadline = start + travel / speed + patience_s
    ctx.command(targets, speed, synchronised_speeds(ctx, targets, speed) if synchronised else None)
    still_since, last = ctx.now, dict(ctx.angles)
    while True:
        yield
        live = {m: a for m, a in targets.items() if m not in ctx.dead}
        errors = {m: abs(ctx.angles[m] - a) for m, a in live.items()}
        ctx.wait_for(pb.REASON_JOINTS_STALLED, math.degrees(max(errors.values(), default=0)),
                     math.degrees(tolerance))
        # Two joint states after the command (10 Hz): the reading is not a stale one.
        if ctx.now - start < 0.25:
            continue
        if all(e <= tolerance for e in errors.values()):
            return True
        if moved(ctx, last, live):
            still_since, last = ctx.now, dict(ctx.angles)
        elif ctx.now - still_since >= p.settle_s and ctx.now - start >= travel / speed:
            return all(e <= p.loaded_tolerance_rad for e in errors.values())
        if ctx.now > deadline:
            log.debug("%.2f s move timed out: errors %s", ctx.now,
                      {m: round(math.degrees(e), 3) for m, e in errors.items()})
            return False


SAME_BRANCH = IKOptions(restarts=0)
"""Near the other plate: Newton from where the joints are, and its closest pose if it stops
short. Restarts from random angles find other branches, 50-75 degrees away on 3-D chains,
and swing the plate off the other one (tuning trials of g3_two_nodes_3d)."""


def ik(ctx: DockContext, chain: DHChain, goal: np.ndarray, theta: list[float],
       same_branch: bool = False) -> IKResult:
    """Joint angles of ``chain`` that put its tip face at ``goal``, from ``theta``."""
    return solve_ik(chain, goal, theta, mode=ctx.mode,
                    options=SAME_BRANCH if same_branch else None)


def move_face(ctx: DockContext, goal: np.ndarray, speed: float | None = None,
              tolerance: float | None = None, patience_s: float = 2.0,
              required: bool = True, same_branch: bool = True,
              synchronised: bool = False, aim_past_lag: bool = True) -> Motion:
    """Inverse kinematics of the moving chain to put its tip face at ``goal``, then move.

    ``required``: no IK solution fails the phase (otherwise the closest pose found is used).
    ``same_branch``: stay on the joints' current IK branch (every move but long range's).
    ``synchronised``: the joints arrive together (:func:`move`). ``aim_past_lag``: aim past
    by what each joint falls short (and re-aim); off for a move begun while the joints still
    move, whose shortfall is travel left, not sag, and for a long planar chain, where the
    base joints fall short by what the swinging arm pulls, and aiming past it makes the tip
    swing wider (g2_long_range_24 tuning trials 0 and 13).
    """
    p = ctx.profile
    tolerance = p.move_tolerance_rad if tolerance is None else tolerance
    chain = ctx.model.mover
    result = ik(ctx, chain, goal, ctx.theta(chain), same_branch)
    ctx.debug.on_move(goal, ctx.moving_face, result.converged,
                      result.residual_translation, result.residual_rotation)
    if not result.converged and required:
        raise PhaseFailed(pb.REASON_IK_NO_SOLUTION, result.residual_translation * 1e3,
                          p.ik_tolerance_mm)
    targets = {m: float(t) for m, t in zip(chain.module_ids, result.theta)}

    def clip(a: float) -> float:
        return max(-p.loaded_tolerance_rad, min(p.loaded_tolerance_rad, a))

    # Aim past the target by what each joint stops short of its command
    # now (nothing when unloaded); where it ends the load may differ, so
    # re-aim by what is still missing.
    pad = {m: clip(ctx.lag.get(m, 0.0)) if aim_past_lag else 0.0 for m in targets}
    for _ in range(p.sag_passes if aim_past_lag else 1):
        reached = yield from move(ctx, {m: t + pad[m] for m, t in targets.items()}, speed,
                                  tolerance, patience_s, synchronised)
        short = {m: t - ctx.angles[m] for m, t in targets.items() if m not in ctx.dead}
        if all(abs(e) <= tolerance for e in short.values()):
            break
        pad = {m: clip(pad[m] + short.get(m, 0.0)) for m in targets}
    return reached


def wait_latches(ctx: DockContext, state: int, faces: list[Face], timeout: float,
                 reason: int = pb.REASON_LATCH_NOT_OPEN) -> Motion:
    """Wait until every face's latch reports ``state``; False after ``timeout`` seconds."""
    start = ctx.now
    while not all(ctx.latches.get(f) == state for f in faces):
        ctx.wait_for(reason, ctx.now - start, timeout)
        if ctx.now - start > timeout:
            return False
        yield
    return True


def give_way(ctx: DockContext, seconds: float,
             until: Callable[[], bool] | None = None) -> Motion:
    """Hold the moving chain where its joints are, again and again, for ``seconds``
    (or until ``until()`` is true).

    A position loop holds its setpoint against any push; re-holding where the
    joints now are lets them yield to what pushes the plate (a latch, the pins'
    bores) instead of fighting it.
    """
    p = ctx.profile
    modules = ctx.model.mover.module_ids
    start = next_hold = ctx.now
    while ctx.now - start < seconds and not (until and until()):
        if ctx.now >= next_hold:
            ctx.hold(modules)
            next_hold += p.relax_every_s
        yield
    ctx.hold(modules)


def until_latched(ctx: DockContext, motion: Motion) -> Motion:
    """Run ``motion`` a control tick at a time, and drop it once the docking faces latch: a
    passive latch that snaps mid-press needs no more of the press (tuning trial 48 of
    g3_dock_3d latched at 112 s and pressed on to 119.5 s, its limit 120 s)."""
    for _ in motion:
        if ctx.latched():
            motion.close()
            return
        yield
