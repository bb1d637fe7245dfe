"""Pins, latches and the plate pair (physics/pins.py, latch.py, connector.py) and plate welds
(physics/weld.py)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from physics.connector import Connector
from physics.latch import LatchState, PassiveLatch, SmaLatch, SmaParams, make_latch
from physics.parts import geometry
from physics.pins import CaptureModel, PinSet, PinState
from physics.parts.mating import (MatingError, PlatePose, mated_rotation, mating_error,
                                  seated_pose)
from physics.weld import (SitePose, WeldManager, WeldSpec, add_welds_to_xml, normal_force_between_bodies,
                          plate_pose, specs_from_model, weld_name, weld_xml)

DEG = math.pi / 180


def rx(angle: float) -> np.ndarray:
    return geometry.rot_x(angle)[:3, :3]


def ry(angle: float) -> np.ndarray:
    return geometry.rot_y(angle)[:3, :3]


def rz(angle: float) -> np.ndarray:
    return geometry.rot_z(angle)[:3, :3]

MM = 1e-3
DT = 0.02   # one control tick


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    return geometry.matrix_from_quat(rng.normal(size=4))


def perturbed(a: PlatePose, k: int, gap: float = 0.0, dy: float = 0.0, dz: float = 0.0,
              tilt: float = 0.0, roll: float = 0.0) -> PlatePose:
    """Plate b: seated on ``a`` in orientation k, then offset (in a's frame) and rotated."""
    rel_rot = ry(tilt) @ rx(roll) @ mated_rotation(k)
    return PlatePose(a.position + a.rotation @ np.array([gap, dy, dz]), a.rotation @ rel_rot)


# ---------------------------------------------------------------- geometry


def test_mating_error_components_in_an_arbitrary_world_frame() -> None:
    rng = np.random.default_rng(1)
    for k in range(4):
        a = PlatePose(rng.normal(size=3), random_rotation(rng))
        b = perturbed(a, k, gap=5 * MM, dy=1 * MM, dz=-2 * MM, tilt=3 * DEG, roll=5 * DEG)
        e = mating_error(a, b)
        assert e.gap_m == pytest.approx(5 * MM, abs=1e-12)
        assert e.lateral_m == pytest.approx(math.hypot(1, 2) * MM, abs=1e-12)
        assert e.tilt_rad == pytest.approx(3 * DEG, abs=1e-9)
        assert e.roll_rad == pytest.approx(5 * DEG, abs=1e-9)
        assert e.orientation == k


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_orientation_detection_and_roll_error_to_the_nearest(k: int) -> None:
    a = PlatePose(np.array([0.1, -0.2, 0.3]), rz(0.4) @ ry(-0.3))
    for roll_deg in (-44, -20, -7.9, 0, 3, 20, 44):
        e = mating_error(a, perturbed(a, k, roll=roll_deg * DEG, tilt=2 * DEG))
        assert e.orientation == k, roll_deg
        assert e.roll_rad == pytest.approx(roll_deg * DEG, abs=1e-9)
    # 50 degrees past k is 40 degrees short of k + 1.
    e = mating_error(a, perturbed(a, k, roll=50 * DEG))
    assert e.orientation == (k + 1) % 4
    assert e.roll_rad == pytest.approx(-40 * DEG, abs=1e-9)
    # Symmetric: the plates agree on the orientation and on the error sizes.
    b = perturbed(a, k, roll=6 * DEG, tilt=1 * DEG)
    ab, ba = mating_error(a, b), mating_error(b, a)
    assert ba.orientation == ab.orientation == k
    assert abs(ba.roll_rad) == pytest.approx(abs(ab.roll_rad), abs=1e-9)
    assert ba.tilt_rad == pytest.approx(ab.tilt_rad, abs=1e-9)


def test_orientation_matches_the_model_builders_alpha() -> None:
    """physics/model.py: plate B is the body frame, the next plate A is Rz(180) in a
    body twisted by alpha about x; that pair mates in orientation alpha / 90."""
    for k in range(4):
        plate_b = PlatePose(np.zeros(3), np.eye(3))
        plate_a_next = PlatePose(np.zeros(3), rx(k * math.pi / 2) @ rz(math.pi))
        e = mating_error(plate_b, plate_a_next)
        assert e.orientation == k and abs(e.roll_rad) < 1e-9 and e.tilt_rad < 1e-9
        s = seated_pose(plate_b, k)
        assert np.allclose(s.rotation, plate_a_next.rotation, atol=1e-12)


# ---------------------------------------------------------------- capture


def test_capture_just_inside_and_no_capture_just_outside_3mm_and_8deg() -> None:
    cap = CaptureModel()
    inside = [MatingError.ideal(lateral_m=2.95 * MM), MatingError.ideal(tilt_rad=7.9 * DEG),
              MatingError.ideal(roll_rad=-7.9 * DEG)]
    outside = [MatingError.ideal(lateral_m=3.05 * MM), MatingError.ideal(tilt_rad=8.1 * DEG),
               MatingError.ideal(roll_rad=8.1 * DEG)]
    rng = np.random.default_rng(7)
    for e in inside:
        assert cap.in_tolerance(e)
        results = [cap.press(e, 20.0, rng, wiggles=10) for _ in range(200)]
        assert all(r.captured and not r.blocked for r in results)
        assert sum(r.seated for r in results) > 150
    for e in outside:
        assert not cap.in_tolerance(e)
        results = [cap.press(e, 50.0, rng, wiggles=50) for _ in range(200)]
        assert all(r.blocked and not r.seated and not r.captured for r in results)
    # The same through real plate poses: 2.9 mm in, 3.1 mm out.
    a = PlatePose(np.zeros(3), np.eye(3))
    assert cap.in_tolerance(mating_error(a, perturbed(a, 2, dy=2.0 * MM, dz=2.0 * MM)))
    assert not cap.in_tolerance(mating_error(a, perturbed(a, 2, dy=2.2 * MM, dz=2.2 * MM)))


def test_deep_inside_a_press_seats_almost_surely_and_soft_presses_do_nothing() -> None:
    cap = CaptureModel()
    rng = np.random.default_rng(11)
    e = MatingError.ideal(lateral_m=1.0 * MM, tilt_rad=2 * DEG, roll_rad=2 * DEG)
    seated = sum(cap.press(e, 10.0, rng).seated for _ in range(500))
    assert seated >= 495
    soft = cap.press(e, 0.5, rng)
    assert soft.captured and not soft.seated and not soft.jammed


def test_near_the_edge_a_press_often_jams_and_wiggling_raises_the_seat_rate() -> None:
    cap = CaptureModel()
    e = MatingError.ideal(lateral_m=2.6 * MM, tilt_rad=4 * DEG)
    n = 500
    single = [cap.press(e, 10.0, np.random.default_rng(seed)) for seed in range(n)]
    wiggled = [cap.press(e, 10.0, np.random.default_rng(seed), wiggles=5) for seed in range(n)]
    single_rate = sum(r.seated for r in single) / n
    jam_rate = sum(r.jammed for r in single) / n
    wiggle_rate = sum(r.seated for r in wiggled) / n
    assert jam_rate > 0.35 and single_rate < 0.65
    assert wiggle_rate > single_rate + 0.25
    assert wiggle_rate > 0.8
    # Half-size wiggles help, but less.
    half = sum(cap.press(e, 10.0, np.random.default_rng(seed), wiggles=5,
                         wiggle_amplitude_m=0.25 * MM).seated for seed in range(n)) / n
    assert single_rate + 0.1 < half < wiggle_rate
    # Same seed, same outcome.
    assert [r.seated for r in single[:50]] == [
        cap.press(e, 10.0, np.random.default_rng(s)).seated for s in range(50)]


def test_pinset_infers_wiggles_from_lateral_motion_while_jammed() -> None:
    """A jammed pin set pressed while the plate moves left and right (paper III-D) comes
    free far more often than one pressed without motion."""
    cap = CaptureModel()

    def trial(seed: int, wiggle_mm: float) -> bool:
        rng = np.random.default_rng(seed)
        pins = PinSet(cap)
        base = 2.5 * MM
        for tick in range(40):
            dy = wiggle_mm * MM * (1 if tick % 2 else -1) if tick >= 2 else 0.0
            e = MatingError(np.array([0.0, base + dy, 0.0]), 0.0, abs(base + dy), 5 * DEG, 0.0, 0, 0.0)
            pins.step(e, 8.0, rng)
            if pins.free:
                return True
        return False

    n = 500
    still = sum(trial(s, 0.0) for s in range(n)) / n
    wiggling = sum(trial(s, 0.3) for s in range(n)) / n
    assert still < 0.7
    assert wiggling > still + 0.25


def test_pinset_states_apart_blocked_entering() -> None:
    rng = np.random.default_rng(0)
    pins = PinSet()
    assert pins.step(MatingError.ideal(gap_m=20 * MM), 0.0, rng) is PinState.APART
    assert pins.step(MatingError.ideal(gap_m=5 * MM, lateral_m=4 * MM), 0.0, rng) is PinState.BLOCKED
    assert pins.step(MatingError.ideal(gap_m=0.0, lateral_m=4 * MM), 30.0, rng) is PinState.BLOCKED
    assert pins.step(MatingError.ideal(gap_m=5 * MM, lateral_m=1 * MM), 0.0, rng) is PinState.ENTERING
    # Pressed, but a closed G2 latch is in the way.
    assert pins.step(MatingError.ideal(lateral_m=1 * MM), 10.0, rng, passage=False) is PinState.ENTERING
    # Pressed home 1 mm off centre: free of the chamfers but not at the seated pose,
    # which the bores' play (0.5 mm, 1 degree) allows only closer in.
    assert pins.step(MatingError.ideal(lateral_m=1 * MM), 10.0, rng) is PinState.SLIDING
    assert pins.step(MatingError.ideal(lateral_m=0.3 * MM), 10.0, rng) is PinState.SEATED
    assert pins.step(MatingError.ideal(lateral_m=0.3 * MM, tilt_rad=2 * DEG), 10.0,
                     rng) is PinState.SLIDING
    assert pins.step(MatingError.ideal(gap_m=2 * MM), 0.0, rng) is PinState.SLIDING
    assert pins.step(MatingError.ideal(gap_m=4 * MM), 0.0, rng) is PinState.ENTERING


def test_held_pins_are_seated_only_at_the_seated_pose() -> None:
    """A latch holds the pins wherever the plates are; they count as seated only within the play."""
    rng = np.random.default_rng(0)
    pins = PinSet()
    assert pins.step(MatingError.ideal(lateral_m=0.2 * MM), 0.0, rng, held=True) is PinState.SEATED
    assert pins.step(MatingError.ideal(lateral_m=2.0 * MM), 0.0, rng, held=True) is PinState.STRAINED
    assert pins.step(MatingError.ideal(tilt_rad=3 * DEG), 0.0, rng, held=True) is PinState.STRAINED
    assert pins.step(MatingError.ideal(gap_m=0.8 * MM), 0.0, rng, held=True) is PinState.STRAINED
    assert pins.step(MatingError.ideal(), 0.0, rng, held=True) is PinState.SEATED


# ---------------------------------------------------------------- latches


def run_latch(latch: SmaLatch, seconds: float, current: float, seated: bool = False,
              inserted: bool = False, force: float = 0.0) -> list:
    out = []
    for _ in range(int(round(seconds / DT))):
        out.append(latch.step(DT, current, seated, pins_inserted=inserted, normal_force_n=force))
    return out


def test_sma_opens_in_about_ten_seconds_and_closes_when_the_current_stops() -> None:
    params = SmaParams()
    latch = SmaLatch(params)
    t_open = None
    states = []
    for i in range(1, int(20 / DT)):
        s = latch.step(DT, params.nominal_current_a, False)
        states.append(s.state)
        if s.state is LatchState.OPEN:
            t_open = i * DT
            break
    assert t_open is not None and 8.0 <= t_open <= 12.0
    assert LatchState.OPENING in states
    assert latch.status.temperature_c > params.austenite_start_c
    assert latch.status.current_a == pytest.approx(params.nominal_current_a)
    # Current off: the wire cools and the spring closes it.
    t_closed = None
    seen = set()
    for i in range(1, int(40 / DT)):
        s = latch.step(DT, 0.0, False)
        seen.add(s.state)
        if s.state is LatchState.CLOSED_EMPTY:
            t_closed = i * DT
            break
    assert t_closed is not None and 2.0 < t_closed < 20.0
    assert LatchState.CLOSING in seen and s.current_a == 0.0
    assert t_closed == pytest.approx(params.close_time_s(), abs=0.5)
    # A longer open time is a slower wire.
    slow = SmaLatch(SmaParams(open_time_s=20.0))
    assert run_latch(slow, 15.0, 0.25)[-1].state is not LatchState.OPEN
    assert run_latch(slow, 6.0, 0.25)[-1].state is LatchState.OPEN


def test_g2_latch_engages_only_on_seated_pins() -> None:
    # Opened and closed with nothing in the holes: closed and empty.
    empty = SmaLatch()
    assert run_latch(empty, 12.0, 0.25)[-1].state is LatchState.OPEN
    assert run_latch(empty, 20.0, 0.0)[-1].state is LatchState.CLOSED_EMPTY
    assert not empty.engaged
    # Opened, pins seated, current off: the spring closes it into the grooves.
    full = SmaLatch()
    run_latch(full, 12.0, 0.25)
    closing = run_latch(full, 20.0, 0.0, seated=True)
    assert closing[-1].state is LatchState.LATCHED and full.engaged
    # A closed G2 latch is not pushed aside, however hard the pins press.
    closed = SmaLatch()
    assert run_latch(closed, 2.0, 0.0, seated=True, force=100.0)[-1].state is LatchState.CLOSED_EMPTY
    # Closing on pins that are in but not home: a leg rests on a pin, then snaps in once seated.
    resting = SmaLatch()
    run_latch(resting, 12.0, 0.25)
    s = run_latch(resting, 20.0, 0.0, inserted=True)[-1]
    assert s.state is LatchState.CLOSING and s.position == pytest.approx(resting.params.clear_fraction)
    assert resting.step(DT, 0.0, True).state is LatchState.LATCHED
    # Release: heating opens the legs out of the grooves.
    assert run_latch(full, 12.0, 0.25, seated=True)[-1].state is LatchState.OPEN and not full.engaged


def test_g3_passive_latch_below_and_above_15_newtons() -> None:
    latch = PassiveLatch()
    assert latch.snap_force_n == pytest.approx(15.0)
    below = run_latch(latch, 2.0, 0.0, seated=True, force=12.0)
    assert below[-1].state is LatchState.CLOSED_EMPTY and not latch.engaged
    snap = latch.step(DT, 0.0, True, normal_force_n=16.0)
    assert snap.state is LatchState.LATCHED and snap.engaged
    # Stays latched with no force and no current (passive when engaged, paper III).
    assert run_latch(latch, 5.0, 0.0, seated=True)[-1].state is LatchState.LATCHED
    # Force without seated pins (e.g. misaligned) does not latch.
    other = PassiveLatch()
    assert other.step(DT, 0.0, False, normal_force_n=50.0).state is LatchState.CLOSED_EMPTY
    # Release still needs the SMA.
    assert run_latch(latch, 12.0, 0.25, seated=True)[-1].state is LatchState.OPEN
    assert make_latch("G3").passive and not make_latch("G2").passive


# ---------------------------------------------------------------- the pair


def test_connector_g2_dock_latch_and_release() -> None:
    c = Connector("G2", rng=np.random.default_rng(3))
    good = MatingError.ideal(lateral_m=0.5 * MM, tilt_rad=1 * DEG)
    # Closed G2 latches: the pins cannot get home.
    st = c.step(DT, good, 10.0)
    assert st.pins is PinState.ENTERING and not st.held
    # Open both latches (about 10 s), press: seated but not held while open.
    for _ in range(int(11 / DT)):
        st = c.step(DT, good, 10.0, current_a=0.25)
    assert st.latch_a.state is LatchState.OPEN and st.pins is PinState.SEATED and not st.held
    # Current off: the springs close the legs over the grooves.
    events = []
    for _ in range(int(15 / DT)):
        st = c.step(DT, good, 5.0, current_a=0.0)
        events.append(st.latched_now)
    assert st.held and st.connected and st.latch_b.state is LatchState.LATCHED
    assert sum(events) == 1
    # Pulling while latched: still held.
    st = c.step(DT, MatingError.ideal(gap_m=0.2 * MM), 0.0)
    assert st.held
    # Open, then move apart: unlatched at the opening, released at separation.
    unl = rel = 0
    for _ in range(int(11 / DT)):
        st = c.step(DT, good, 0.0, current_a=0.25)
        unl += st.unlatched_now
        rel += st.released_now
    assert unl == 1 and rel == 0 and st.connected and not st.held
    st = c.step(DT, MatingError.ideal(gap_m=5 * MM), 0.0, current_a=0.25)
    assert st.released_now and not st.connected and st.pins is PinState.ENTERING


def test_connector_g3_passive_dock_outside_tolerance_never() -> None:
    c = Connector("G3", rng=np.random.default_rng(5))
    good = MatingError.ideal(lateral_m=0.3 * MM, orientation=2)
    st = c.step(DT, good, 8.0)
    assert st.pins is PinState.SEATED and not st.held
    st = c.step(DT, good, 20.0)
    assert st.held and st.latched_now and st.orientation == 2
    # Pulled apart without heating: the latch holds, off the seated pose.
    st = c.step(DT, MatingError.ideal(gap_m=5 * MM), 0.0)
    assert st.held and st.pins is PinState.STRAINED
    bad = Connector("G3", rng=np.random.default_rng(5))
    for _ in range(100):
        st = bad.step(DT, MatingError.ideal(lateral_m=3.5 * MM), 40.0)
    assert st.pins is PinState.BLOCKED and not st.held


def test_connector_is_deterministic_given_the_rng() -> None:
    def run(seed: int) -> list[str]:
        c = Connector("G3", rng=np.random.default_rng(seed))
        out = []
        for tick in range(300):
            lat = (2.7 + 0.3 * math.sin(tick * 0.7)) * MM
            st = c.step(DT, MatingError.ideal(lateral_m=lat, tilt_rad=3 * DEG), 18.0 if tick % 50 > 5 else 0.0)
            out.append(st.pins.value + st.latch_a.state.value)
        return out

    assert run(9) == run(9)


# ---------------------------------------------------------------- welds

HALF = 0.025
BOXES = f"""<mujoco model="weld_test">
  <option timestep="0.002" gravity="0 0 -9.81" integrator="implicitfast"/>
  <worldbody>
    <body name="driver" mocap="true" pos="0 0 0.5"/>
    <body name="a" pos="0 0 0.5">
      <freejoint/>
      <geom type="box" size="{HALF} {HALF} {HALF}" mass="0.2"/>
      <site name="a_plate" pos="{HALF} 0 0"/>
    </body>
    <body name="b" pos="0.3 0 0.5">
      <freejoint/>
      <geom type="box" size="{HALF} {HALF} {HALF}" mass="0.2"/>
      <site name="b_plate" pos="{-HALF} 0 0" quat="0 0 0 1"/>
    </body>
  </worldbody>
  <equality>
    <!-- not a plate weld: a mocap body drives a, which is dynamic like a robot's link -->
    <weld name="drive" body1="driver" body2="a" solref="0.02 1"/>
  </equality>
</mujoco>
"""


def welded_model() -> tuple[str, mujoco.MjModel, mujoco.MjData]:
    base = mujoco.MjModel.from_xml_string(BOXES)
    specs = specs_from_model(base, [("a_plate", "b_plate")])
    xml = add_welds_to_xml(BOXES, specs)
    model = mujoco.MjModel.from_xml_string(xml)
    return xml, model, mujoco.MjData(model)


def place_b(model: mujoco.MjModel, data: mujoco.MjData, plate: PlatePose) -> None:
    """Put body b so its plate site has the given world pose."""
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "b_plate")
    s_rot = np.zeros(9)
    mujoco.mju_quat2Mat(s_rot, model.site_quat[sid])
    body_rot = plate.rotation @ s_rot.reshape(3, 3).T
    body_pos = plate.position - body_rot @ model.site_pos[sid]
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, body_rot.reshape(9))
    data.qpos[7:10], data.qpos[10:14] = body_pos, q
    data.qvel[:] = 0
    mujoco.mj_forward(model, data)


def test_weld_xml_declares_inactive_welds_that_compile() -> None:
    spec = WeldSpec("a", "b", "a_plate", "b_plate", SitePose((HALF, 0, 0)),
                    SitePose((-HALF, 0, 0), (0, 0, 0, 1)))
    snippet = weld_xml([spec])
    assert snippet.startswith("<equality>") and 'active="false"' in snippet
    assert spec.name == weld_name("a_plate", "b_plate")
    _, model, data = welded_model()
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, spec.name)
    assert model.neq == 2 and i >= 0 and not model.eq_active0[i] and not data.eq_active[i]
    assert model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD
    # Orientation-0 seated pose in the declaration: anchor at b's plate, point at a's.
    assert np.allclose(model.eq_data[i, 0:3], [-HALF, 0, 0])
    assert np.allclose(model.eq_data[i, 3:6], [HALF, 0, 0])
    assert WeldManager(model, data).names == [spec.name]   # the drive weld is not a plate weld


def test_weld_snaps_to_the_nearest_orientation_holds_through_motion_and_releases() -> None:
    xml, model, data = welded_model()
    welds = WeldManager(model, data)
    name = weld_name("a_plate", "b_plate")
    assert welds.names == [name] and not welds.is_active(name)
    mujoco.mj_forward(model, data)
    a0 = plate_pose(model, data, "a_plate")
    # Off by 2 mm, 1 mm gap, 6 degrees roll and 3 degrees tilt, near orientation 1.
    place_b(model, data, perturbed(a0, 1, gap=1 * MM, dy=2 * MM, tilt=3 * DEG, roll=6 * DEG))
    assert welds.activate(name) == 1 and welds.is_active(name)
    for _ in range(100):
        mujoco.mj_step(model, data)
    pos_err, ang_err = welds.seat_error(name)
    assert pos_err < 0.2 * MM and ang_err < 0.2 * DEG
    e = mating_error(plate_pose(model, data, "a_plate"), plate_pose(model, data, "b_plate"))
    assert e.orientation == 1 and e.lateral_m < 0.2 * MM and abs(e.roll_rad) < 0.2 * DEG

    # Drive a around while turning it; b follows within 1 mm / 1 degree.
    worst_pos = worst_ang = moved = 0.0
    t0 = data.time
    for i in range(1000):
        t = data.time - t0
        # Starts from rest (a robot arm cannot jump in velocity, a mocap body could).
        data.mocap_pos[0] = [0.05 * (1 - math.cos(math.pi * t)), 0.04 * (1 - math.cos(2 * t)), 0.5]
        turn = rz(0.4 * (1 - math.cos(math.pi * t))) @ rx(0.3 * (1 - math.cos(2 * t)))
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, turn.reshape(9))
        data.mocap_quat[0] = q
        mujoco.mj_step(model, data)
        pos_err, ang_err = welds.seat_error(name)
        worst_pos, worst_ang = max(worst_pos, pos_err), max(worst_ang, ang_err)
        moved = max(moved, float(np.linalg.norm(plate_pose(model, data, "b_plate").position
                                                - a0.position)))
    assert moved > 0.05
    assert worst_pos < 1 * MM and worst_ang < 1 * DEG

    # Recompile: the state kept in Python comes back.
    model2 = mujoco.MjModel.from_xml_string(xml)
    data2 = mujoco.MjData(model2)
    data2.qpos[:], data2.mocap_pos[:], data2.mocap_quat[:] = data.qpos, data.mocap_pos, data.mocap_quat
    mujoco.mj_forward(model2, data2)
    i = welds.eq_id(name)
    assert not data2.eq_active[i]
    welds.reapply(model2, data2)
    assert welds.is_active(name) and welds.orientation(name) == 1
    assert np.allclose(model2.eq_data[i, :10], model.eq_data[i, :10])
    for _ in range(100):
        mujoco.mj_step(model2, data2)
    assert welds.seat_error(name)[0] < 1 * MM

    # Deactivate and push b away along a's normal: it separates.
    welds.deactivate(name)
    assert not welds.is_active(name) and welds.active == []
    n = plate_pose(model2, data2, "a_plate").normal
    data2.xfrc_applied[mujoco.mj_name2id(model2, mujoco.mjtObj.mjOBJ_BODY, "b"), :3] = 3.0 * n
    for _ in range(150):
        mujoco.mj_step(model2, data2)
    e = mating_error(plate_pose(model2, data2, "a_plate"), plate_pose(model2, data2, "b_plate"))
    assert e.gap_m > 10 * MM


def test_weld_activate_in_a_given_orientation_and_normal_force() -> None:
    _, model, data = welded_model()
    welds = WeldManager(model, data)
    name = weld_name("a_plate", "b_plate")
    mujoco.mj_forward(model, data)
    a0 = plate_pose(model, data, "a_plate")
    place_b(model, data, perturbed(a0, 0, gap=0.5 * MM, roll=4 * DEG))
    assert welds.activate(name, orientation=3) == 3
    for _ in range(500):
        mujoco.mj_step(model, data)
    e = mating_error(plate_pose(model, data, "a_plate"), plate_pose(model, data, "b_plate"))
    assert e.orientation == 3 and abs(e.roll_rad) < 0.5 * DEG
    welds.deactivate(name)

    # Normal force: b resting on top of a (turned so a's plate faces up) weighs 0.2 kg.
    data.mocap_quat[0] = [math.cos(-math.pi / 4), 0, math.sin(-math.pi / 4), 0]
    for _ in range(300):
        mujoco.mj_step(model, data)
    up = plate_pose(model, data, "a_plate")
    assert up.normal[2] == pytest.approx(1.0, abs=1e-3)
    place_b(model, data, seated_pose(up, 0, gap_m=0.0))
    for _ in range(300):
        mujoco.mj_step(model, data)
    force = normal_force_between_bodies(model, data, "a", "b")
    assert force == pytest.approx(0.2 * 9.81, rel=0.05)
