"""Medium range's decisions on the fake bus: centering on the IR, its end, its limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bus.catalogue import JOINT_COMMAND, LATCH_COMMAND
from bus.proto import polybot_pb2 as pb
from coordinator.docking.medium_range import MediumRange
from coordinator.docking.phase import Done, Failed
from tests.docking_fakes import Rig, rigs, run_phase, shifted  # noqa: F401 (rigs: a fixture)

OFF_M = 0.003       # the target sits this far off where the robot believes it


def off_target(rigs, scenario: str, chain: str, axis: int, **options: object) -> Rig:
    """A rig whose target face is ``OFF_M`` along its own ``axis`` (1: y, 2: z) from its
    declared pose, the moving face at the approach gap in front of the declared one (where
    long range leaves it), resumed there."""
    direction = rigs(scenario).modules.poses()[1][:3, axis]
    rig = rigs(scenario, world=shifted(chain, OFF_M * direction),
               task={"medium_method": "centering"}, **options)
    lateral = (-OFF_M, 0.0) if axis == 1 else (0.0, -OFF_M)
    rig.modules.place(rig.ctx.profile.approach_gap_m, lateral)
    rig.warm_up()
    for _ in range(rig.config.state_every_ticks):      # the joint states of the new pose
        rig.tick()
    rig.resume()
    return rig


def lateral_mm(offset: np.ndarray) -> float:
    return math.hypot(offset[1], offset[2]) * 1e3


@pytest.mark.parametrize("scenario, chain, axis", [("g2_grow_arm", "single", 1),
                                                   ("g3_dock_7_1", "eighth", 1),
                                                   ("g3_dock_3d", "wall", 2)])
def test_centering_follows_the_ir_not_the_model_and_ends_at_the_end_gap(
        rigs, scenario: str, chain: str, axis: int) -> None:
    rig = off_target(rigs, scenario, chain, axis)
    assert lateral_mm(rig.modules.offset()) == pytest.approx(OFF_M * 1e3, abs=0.05)
    assert lateral_mm(rig.ctx.model_offset()) < 0.05          # the model believes it centred
    result = run_phase(rig, MediumRange())

    assert result == Done(pb.METHOD_CENTERING, "centred at the end gap")
    steps = [d for d in rig.bus.debug if d.event == pb.DEBUG_MEDIUM_STEP]
    assert len(steps) >= 2
    # The first step moves sideways as the IR says (the model saw nothing to correct) ...
    assert math.hypot(steps[0].step.y_mm, steps[0].step.z_mm) > 0.5
    # ... and the faces end centred by the IR, at the profile's end gap; the model
    # still puts the face where the declared target would have it.
    true = rig.modules.offset()
    assert lateral_mm(true) < 0.3
    assert true[0] == pytest.approx(rig.ctx.profile.medium_end_gap_m, abs=6e-4)
    assert lateral_mm(rig.ctx.model_offset()) == pytest.approx(OFF_M * 1e3, abs=0.3)
    # It ends holding the joints where they are.
    last = {c.target_module: c.angle_rad for c in rig.bus.sent(JOINT_COMMAND)}
    for m in rig.ctx.model.mover.module_ids:
        assert last[m] == pytest.approx(rig.ctx.angles[m], abs=1e-6)


@pytest.mark.parametrize("scenario", ["g3_dock_7_1", "g3_dock_3d"])
def test_auto_hands_over_from_computed_offset_to_centering_on_clean_readings(
        rigs, scenario: str) -> None:
    # Noise-free readings: the computed offset's approach must end inside centering's
    # side of the handover, or the two methods wait for each other at the band's edge.
    rig = rigs(scenario, task={"medium_method": "auto"})
    rig.modules.place(rig.ctx.profile.approach_gap_m, (0.0, 0.0))
    rig.warm_up()
    for _ in range(rig.config.state_every_ticks):
        rig.tick()
    rig.resume()
    result = run_phase(rig, MediumRange())

    assert result == Done(pb.METHOD_CENTERING, "centred at the end gap")
    methods = [d.method for d in rig.bus.debug if d.event == pb.DEBUG_MEDIUM_STEP]
    assert methods[0] == pb.METHOD_COMPUTED_OFFSET and methods[-1] == pb.METHOD_CENTERING
    assert rig.modules.offset()[0] == pytest.approx(rig.ctx.profile.medium_end_gap_m, abs=6e-4)


def test_g2_opens_its_sma_latches_as_medium_range_starts(rigs) -> None:
    rig = off_target(rigs, "g2_grow_arm", "single", 1, profile={"medium_max_steps": 1})
    run_phase(rig, MediumRange())
    first_move = next(c.header.stamp_ns for c in rig.bus.sent(JOINT_COMMAND)
                      if c.header.stamp_ns > 0)
    opens = [(c.target_module, c.face) for c in rig.bus.sent(LATCH_COMMAND)
             if c.action == pb.LATCH_ACTION_OPEN and c.header.stamp_ns < first_move]
    assert opens == [(6, 1), (7, 1)]


def test_g3_leaves_its_passive_latches_alone(rigs) -> None:
    rig = off_target(rigs, "g3_dock_7_1", "eighth", 1, profile={"medium_max_steps": 2})
    run_phase(rig, MediumRange())
    assert rig.bus.sent(LATCH_COMMAND) == []


def test_fails_not_centred_after_the_step_limit(rigs) -> None:
    rig = off_target(rigs, "g2_grow_arm", "single", 1, profile={"medium_max_steps": 3})
    result = run_phase(rig, MediumRange())

    assert result == Failed(pb.REASON_NOT_CENTRED, 3, 3)
    steps = [d for d in rig.bus.debug if d.event == pb.DEBUG_MEDIUM_STEP]
    assert len(steps) == 3 and len(rig.bus.ik_goals()) == 3


def test_lost_readings_stop_the_motion_then_fail_the_phase(rigs) -> None:
    rig = off_target(rigs, "g2_grow_arm", "single", 1)
    rig.modules.ir = False
    start = rig.clock.now
    result = run_phase(rig, MediumRange())

    p = rig.ctx.profile
    assert isinstance(result, Failed) and result.reason == pb.REASON_IR_LOST
    assert result.value > p.give_up_readings_s and result.limit == p.give_up_readings_s
    # Nothing moved; after lost_readings_s the joints were held where they stood.
    holds = [c for c in rig.bus.sent(JOINT_COMMAND) if c.header.stamp_ns / 1e9 > start]
    assert {c.target_module for c in holds} == set(rig.ctx.model.mover.module_ids)
    assert all(c.header.stamp_ns / 1e9 - start >= p.lost_readings_s for c in holds)
    assert all(c.angle_rad == pytest.approx(rig.ctx.angles[c.target_module], abs=1e-6)
               for c in holds)
    assert rig.bus.ik_goals() == []


def test_g2_refuses_an_orientation_its_ir_cannot_guide(rigs) -> None:
    rig = off_target(rigs, "g2_grow_arm", "single", 1)
    rig.ctx.orientation = 1
    assert run_phase(rig, MediumRange()) == Failed(pb.REASON_ORIENTATION_UNGUIDED, 90)
    assert rig.bus.ik_goals() == []
