"""The cycle task: dock, latch, undock, again (the soak's task, ``bench/soak.py``).

Each round is the dock task's phases, long range to latch, then the release of
the moving face: the latch opens and the arm backs away, and the next round
starts from there with long range. ``[task] cycles`` rounds make the task a
success (0: round after round until the run ends). A new coordinator finishes
the round the bus last reported, as the dock task resumes.
"""

from __future__ import annotations

from bus.proto import polybot_pb2 as pb
from coordinator.docking.script import Dock, Script


class Cycle(Dock):
    """:class:`~coordinator.docking.script.Dock`, round after round."""

    def _run(self) -> Script:
        ctx = self.ctx
        yield from self._start()
        resume = ctx.memory.resume_phase()
        if resume is not None and resume > pb.RELEASE:
            resume = None                   # the last round had ended: a new one
        rounds = 0
        while not ctx.task.cycles or rounds < ctx.task.cycles:
            yield from self._phases(resume)
            resume = None
            rounds += 1
