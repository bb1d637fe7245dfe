"""The docking task: the phases in order, one step a control tick, and the safety rules.

Long range, medium range, short range, latch and release (the task names a
run of them from the first), each a :class:`~coordinator.docking.phase.Phase`
that the script starts (``PhaseReport`` started), steps once a tick and ends
(``PhaseReport`` ended: ok, or failed with its reason). A new coordinator
resumes at the phase the bus last reported (``coordinator/memory.py``).

Safety: every move goes through the joint limits (IK respects them and the
firmware refuses anything outside); readings lost for a while, a vanished
module or a new coordinator stop the motion first (the firmware also holds
on a new term by itself).
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Iterable

from google.protobuf.message import Message

from bus.catalogue import JOINT_STATE, Topic
from bus.flash import FirmwareConfig
from bus.port import RobotBusPort
from bus.proto import polybot_pb2 as pb
from coordinator.debug import DebugChannel
from coordinator.docking.context import DockContext
from coordinator.docking.latch import Latch
from coordinator.docking.long_range import LongRange
from coordinator.docking.medium_range import MediumRange
from coordinator.docking.phase import Done, Failed, Phase, PhaseFailed, Running, Tick
from coordinator.docking.release import Release
from coordinator.docking.short_range import ShortRange
from coordinator.memory import BusMemory
from physics.parts.mating import nearest_orientation

Script = Generator[None, None, None]


class Dock:
    """Dock the moving face on the target face and, if asked, release a plate (see module doc)."""

    def __init__(self, config: FirmwareConfig, epoch: int, port: RobotBusPort,
                 memory: BusMemory | None = None,
                 live: Callable[[], Iterable[int]] | None = None,
                 debug: DebugChannel | None = None) -> None:
        self.ctx = DockContext(config, epoch, port, memory, live, debug)
        self.failed = self.ended = False
        self._tick = Tick(0.0)
        self.ctx.listen()
        self._script = self._run()

    @property
    def state(self) -> int:
        if self.failed:
            return pb.MISSION_FAILED
        return pb.MISSION_SUCCEEDED if self.ended else pb.MISSION_RUNNING

    def tick(self, now: float, messages: list[tuple[Topic, Message]]) -> None:
        ctx = self.ctx
        self._tick = Tick(now, messages)
        ctx.observe(self._tick)
        if self.failed or self.ended:
            return
        ctx.ir.keep_in_sync(now)
        if now - ctx.last_status >= ctx.profile.status_period_s:
            ctx.mission(pb.MISSION_RUNNING)
        self._watch_modules()
        if self.failed:
            return
        try:
            next(self._script)
        except StopIteration:
            self.ended = True
            ctx.mission(pb.MISSION_SUCCEEDED)
        except PhaseFailed as failure:
            self._fail(failure.result)
        if any(topic is JOINT_STATE for topic, _ in messages):
            ctx.debug_belief()

    def _fail(self, failure: Failed) -> None:
        """Stop moving; the phase and the mission end failed, saying why."""
        self.failed = True
        self.ctx.hold(self.ctx.angles)
        self.ctx.send_phase(pb.PHASE_ENDED, ok=False, failure=failure)
        self.ctx.mission(pb.MISSION_FAILED, failure)

    def _watch_modules(self) -> None:
        ctx = self.ctx
        gone = set(ctx.config.robot_module_ids) - set(ctx.live()) - ctx.dead
        if not gone:
            return
        ctx.dead |= gone
        ctx.hold(ctx.angles)            # stop moving first
        needed = set(ctx.model.mover.module_ids) | {ctx.moving, ctx.target}
        if gone & needed and ctx.task.on_module_loss != "continue":
            self._fail(Failed(pb.REASON_MODULE_LOST, min(gone & needed)))
            return
        # Go on with the dead joints braked where they were.
        ctx.model.brake(ctx.dead, ctx.angles)

    # ----------------------------------------------------------------- script
    def _drive(self, phase: Phase) -> Script:
        """Start ``phase``, step it once a tick until it ends, and report its end."""
        ctx = self.ctx
        ctx.begin(phase.phase, phase.method(ctx))
        while True:
            result = phase.step(ctx, self._tick)
            if isinstance(result, Running):
                yield
                continue
            if isinstance(result, Failed):
                raise PhaseFailed(result.reason, result.value, result.limit)
            assert isinstance(result, Done)
            ctx.end(result.method, result.why)
            return

    def _start(self) -> Script:
        """Wait for every needed joint's first state, then hold them all where they are."""
        ctx = self.ctx
        needed = ctx.model.needed
        while not needed <= set(ctx.angles):
            yield                           # the first joint states are on their way
        ctx.hold(needed)                    # a new coordinator stops the motion first

    def _run(self) -> Script:
        yield from self._start()
        yield from self._phases(self.ctx.memory.resume_phase())

    def _phases(self, resume: int | None) -> Script:
        """The task's phases in order, from ``resume`` (None: from the first)."""
        ctx = self.ctx
        if resume is None or resume <= pb.LONG_RANGE:
            yield from self._drive(LongRange())
        else:
            t_m, t_t = ctx.poses()
            ctx.orientation = nearest_orientation(t_m, t_t)
            ctx.ir.start(ctx.now, ctx.orientation)
        # A phase whose goal is already reached (a passive latch that snapped
        # early) still runs, and ends at once, so that every phase is reported.
        if ctx.task.wants("medium_range") and (resume or 0) <= pb.MEDIUM_RANGE:
            yield from self._drive(MediumRange())
        if ctx.task.wants("short_range"):
            yield from self._drive(ShortRange())
        if ctx.task.wants("latch"):
            yield from self._drive(Latch())
        if ctx.task.wants("release"):
            yield from self._drive(Release())
