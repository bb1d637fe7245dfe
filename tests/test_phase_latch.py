"""The latch phase's decisions on the fake bus: close and wait, wiggle (G2), confirm, relax, join."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bus.catalogue import FACE_CONTACT, JOINT_COMMAND, LATCH_COMMAND, TOPOLOGY
from bus.proto import polybot_pb2 as pb
from coordinator.docking.latch import Latch
from coordinator.docking.phase import Done, Failed
from coordinator.docking.short_range import ShortRange
from physics.parts.geometry import invert, matrix_from_quat, transform
from tests.docking_fakes import Rig, at_medium_end, pressed, rigs, run_phase  # noqa: F401 (rigs: a fixture)

LATCHED = Done(pb.METHOD_LATCHING, "latched, confirmed by the latch sensors and the IR")


def pressed_in(rigs, scenario: str, **options: object) -> Rig:
    """A rig where short range has just ended (G2: latches open, face pressed in)."""
    rig = at_medium_end(rigs, scenario, **options)
    assert isinstance(run_phase(rig, ShortRange()), Done)
    return rig


def since(rig: Rig, start_ns: int, topic) -> list:
    return [m for m in rig.bus.sent(topic) if m.header.stamp_ns >= start_ns]


def wiggled_home(offset: np.ndarray) -> bool:
    """Pins home only when pressed and moved sideways at rest (one wiggle)."""
    return pressed(offset, within_m=0.01) and math.hypot(offset[1], offset[2]) >= 6e-4


def test_g2_closes_its_latches_waits_relaxes_and_joins_the_topology(rigs) -> None:
    rig = pressed_in(rigs, "g2_grow_arm")
    start, goals = rig.clock.now_ns, len(rig.bus.ik_goals())
    result = run_phase(rig, Latch())

    assert result == LATCHED
    closes = [(c.target_module, c.face) for c in since(rig, start, LATCH_COMMAND)]
    assert closes == [(6, 1), (7, 1)]
    assert all(c.action == pb.LATCH_ACTION_CLOSE for c in since(rig, start, LATCH_COMMAND))
    assert len(rig.bus.ik_goals()) == goals                  # latched on closing: no wiggle
    # Relaxed: the moving chain held where it is, again and again, nothing else.
    holds = since(rig, start, JOINT_COMMAND)
    mover = rig.ctx.model.mover.module_ids
    p = rig.ctx.profile
    assert len(holds) >= len(mover) * p.relax_s / p.relax_every_s
    assert all(h.angle_rad == pytest.approx(rig.modules.angles[h.target_module], abs=1e-6)
               for h in holds)
    (joined,) = rig.bus.sent(TOPOLOGY)
    assert (joined.module_a, joined.face_a, joined.module_b, joined.face_b, joined.joined) == (
        6, 1, 7, 1, True)
    assert rig.ctx.topology.neighbour((6, 1)).peer == (7, 1)


def moves_since(rig: Rig, start_ns: int) -> list[tuple[int, np.ndarray]]:
    """(stamp, face goal) of every IK move the coordinator asked for since ``start_ns``."""
    out = []
    for d, stamp_ns in zip(rig.bus.debug, rig.bus.debug_stamps_ns):
        if d.event == pb.DEBUG_MOVE and stamp_ns >= start_ns:
            g = d.ik_goal
            pose = np.eye(4)
            pose[:3, :3] = matrix_from_quat((g.qw, g.qx, g.qy, g.qz))
            pose[:3, 3] = (g.px, g.py, g.pz)
            out.append((stamp_ns, pose))
    return out


def test_g2_wiggles_only_after_its_latches_were_let_close(rigs) -> None:
    rig = pressed_in(rigs, "g2_grow_arm", seated=wiggled_home)
    start = rig.clock.now_ns
    from_pose = rig.ctx.poses()[0]
    result = run_phase(rig, Latch())

    assert result == LATCHED
    close_at = since(rig, start, LATCH_COMMAND)[0].header.stamp_ns
    moves = moves_since(rig, start)
    w = transform((0.0, rig.ctx.profile.wiggle_m, 0.0))
    first = next(i for i, (_, g) in enumerate(moves)
                 if np.allclose(invert(rig.ctx.pressed_at) @ g, w, atol=1e-9))
    # Before it, only the press straight on from where the plate settled (no sideways move).
    for _, goal in moves[:first]:
        np.testing.assert_allclose((invert(from_pose) @ goal)[1:3, 3], 0.0, atol=1e-6)
    # It gave the spring latch_wait_s first.
    assert moves[first][0] - close_at >= rig.ctx.profile.latch_wait_s * 1e9


def test_g2_gives_way_and_presses_on_while_the_latch_closes(rigs) -> None:
    """Pins held off the seat by the press (tuning trial 31): home after giving way and
    pressing on, before any wiggle, with no second SMA cycle."""
    depth = {"home_m": -math.inf}
    rig = pressed_in(rigs, "g2_grow_arm",
                     seated=lambda offset: offset[0] <= depth["home_m"])
    depth["home_m"] = float(rig.modules.offset()[0]) - 0.002    # deeper than this press went
    start = rig.clock.now_ns
    from_pose = rig.ctx.poses()[0]
    result = run_phase(rig, Latch())

    assert result == LATCHED
    actions = [c.action for c in since(rig, start, LATCH_COMMAND)]
    assert actions == [pb.LATCH_ACTION_CLOSE] * 2                 # never opened again
    close_at = since(rig, start, LATCH_COMMAND)[0].header.stamp_ns
    moves = moves_since(rig, start)
    assert moves
    p = rig.ctx.profile
    assert moves[0][0] - close_at >= p.seat_relax_s * 1e9 - 1     # gave way first
    for _, goal in moves:                                           # straight on, no wiggle
        rel = invert(from_pose) @ goal
        assert rel[0, 3] > 0.0
        np.testing.assert_allclose(rel[1:3, 3], 0.0, atol=1e-6)


def test_g2_seats_the_pins_again_while_the_legs_rest_on_them(rigs) -> None:
    """Legs resting on pins in the holes (tuning trial 31): no SMA cycle, only the press."""
    depth = {"home_m": -math.inf}
    rig = pressed_in(rigs, "g2_grow_arm", rests=True, profile={"latch_wait_s": 1.0},
                     seated=lambda offset: offset[0] <= depth["home_m"])
    # Home only after two more presses (the fake's plates pass through: 16 mm a press).
    depth["home_m"] = float(rig.modules.offset()[0]) - 0.020
    start = rig.clock.now_ns
    result = run_phase(rig, Latch())

    assert result == LATCHED
    assert [c.action for c in since(rig, start, LATCH_COMMAND)] == [pb.LATCH_ACTION_CLOSE] * 2


def test_g2_opens_presses_again_and_fails_not_latched(rigs) -> None:
    rig = pressed_in(rigs, "g2_grow_arm", seated=lambda offset: False,
                     profile={"short_tries": 2, "latch_wait_s": 1.0})
    start = rig.clock.now_ns
    result = run_phase(rig, Latch())

    assert result == Failed(pb.REASON_NOT_LATCHED, 2, 2)
    actions = [c.action for c in since(rig, start, LATCH_COMMAND) if c.target_module == 6]
    assert actions == [pb.LATCH_ACTION_CLOSE, pb.LATCH_ACTION_OPEN] * 2
    assert rig.bus.sent(TOPOLOGY) == []


def contact(rig: Rig, peer: int) -> None:
    """The moving face's module says whose plate it touches (G3 faces talk)."""
    rig.bus.inject(FACE_CONTACT, pb.FaceContact(face=1, peer_module=peer, peer_face=1,
                                                orientation=rig.ctx.orientation),
                   src=rig.ctx.moving)


def test_g3_confirms_by_the_ir_and_the_peer_the_face_names(rigs) -> None:
    rig = pressed_in(rigs, "g3_dock_7_1")
    contact(rig, rig.ctx.target)
    start = rig.clock.now_ns
    assert run_phase(rig, Latch()) == LATCHED
    assert since(rig, start, LATCH_COMMAND) == []                # passive latch
    assert len(rig.bus.sent(TOPOLOGY)) == 1


@pytest.mark.parametrize("what", ["dark IR", "another peer"])
def test_g3_latch_reports_alone_are_not_a_dock(rigs, what: str) -> None:
    rig = pressed_in(rigs, "g3_dock_7_1")
    if what == "dark IR":
        rig.modules.sees = lambda offset: False
        for _ in range(3):                  # until the last lit sets are past
            rig.tick()
    else:
        contact(rig, 3)
    result = run_phase(rig, Latch())
    assert result == Failed(pb.REASON_LATCH_UNCONFIRMED)
    assert rig.bus.sent(TOPOLOGY) == []
