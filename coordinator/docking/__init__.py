"""Docking, phase by phase (paper III and IV): long, medium and short range, latch, release.

The coordinator's side of the paper's docking, from sensed information only
(joint encoders, IR sample sets, latch reports, G3 face contacts) and the
robot's flashed configuration. One file per part:

* :mod:`~coordinator.docking.script`: :class:`Dock`, the task: the phases in
  order, one step a tick, and the safety rules;
* :mod:`~coordinator.docking.cycle`: :class:`Cycle`, the same round after round
  (dock, latch, undock, again);
* :mod:`~coordinator.docking.phase`: what a phase is and what a step returns;
* :mod:`~coordinator.docking.context`: what the phases share (the task, the
  kinematic model, what was sensed) and their only way out to the bus;
* :mod:`~coordinator.docking.robot_model`, :mod:`~coordinator.docking.ir_link`:
  the two chains' kinematic model; the two faces' emitter slots and readings;
* :mod:`~coordinator.docking.motion`: moves (IK, sag, press, wiggle);
* the phases: :mod:`~coordinator.docking.long_range`,
  :mod:`~coordinator.docking.medium_range` (its policy in
  :mod:`~coordinator.docking.centering`), :mod:`~coordinator.docking.short_range`,
  :mod:`~coordinator.docking.latch`, :mod:`~coordinator.docking.release`;
* :mod:`~coordinator.docking.profile`: every tuning constant, per generation.
"""

from coordinator.docking.cycle import Cycle
from coordinator.docking.script import Dock

__all__ = ["Cycle", "Dock"]
