"""Release: the latch opened, the plate moved away, the latch closed again.

Refused if it would split the robot and the task does not allow it (paper:
the robot stays one connected component). Undocking backs the moving face
away; releasing a latched mount lets the grown chain (the released chain now
hangs off the moving one, ``DHChain.join``) lift the plate off its frame.
"""

from __future__ import annotations

from bus.proto import polybot_pb2 as pb
from coordinator.docking.context import DockContext
from coordinator.docking.motion import ik, move, move_face, wait_latches
from coordinator.docking.phase import Done, Phase, PhaseFailed, Script
from coordinator.kinematics import DHChain
from physics.parts.geometry import transform


class Release(Phase):
    phase = pb.RELEASE

    def method(self, ctx: DockContext) -> int:
        return pb.METHOD_RELEASE

    def run(self, ctx: DockContext) -> Script:
        p = ctx.profile
        face = ctx.task.release
        assert face is not None
        undock = face in ctx.faces
        if undock and ctx.topology.would_split(ctx.moving_face) and not ctx.task.allow_split:
            raise PhaseFailed(pb.REASON_RELEASE_SPLITS)
        faces = list(ctx.faces) if undock else [face]
        for f in faces:
            ctx.latch(f, pb.LATCH_ACTION_OPEN)
        if not (yield from wait_latches(ctx, pb.LATCH_OPEN, faces, p.sma_wait_s,
                                        pb.REASON_LATCH_STUCK)):
            raise PhaseFailed(*ctx.waiting)
        if undock:
            t_m, _ = ctx.poses()
            yield from move_face(ctx, t_m @ transform((-p.back_off_m, 0.0, 0.0)), required=False)
            ctx.change_topology(ctx.moving_face, ctx.target_face, joined=False)
        else:
            # The released chain now hangs off the moving chain: one longer arm,
            # whose new tip (the released plate) backs away from its frame.
            mover, target = ctx.model.mover, ctx.model.chains[ctx.target]
            grown = ctx.model.grown(ctx.orientation)
            theta = DHChain.join_angles(ctx.theta(mover), ctx.theta(target))
            tip = grown.fk(theta)
            result = ik(ctx, grown, tip @ transform((-p.back_off_m, 0.0, 0.0)), list(theta),
                        same_branch=True)
            n_m = len(mover.module_ids)
            targets = dict(zip(mover.module_ids, (float(t) for t in result.theta[:n_m])))
            # The joined chain walks the target chain backwards (join_angles' inverse).
            targets.update(zip(target.module_ids,
                               (float(t) for t in DHChain.reverse_angles(result.theta[n_m:]))))
            yield from move(ctx, targets)
            ctx.change_topology(face, (0, 0), joined=False)
        for f in faces:
            ctx.latch(f, pb.LATCH_ACTION_CLOSE)
        return Done(pb.METHOD_RELEASE, "latch opened and the plate moved away")
