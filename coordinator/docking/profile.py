"""The docking controller's choices, one profile per generation: every constant, named, with its reason.

A tuning change goes here and nowhere else: the phases read ``ctx.profile``.
A constant tuned on trials names them (tuning stream only; the evaluation
stream is held out). Figures of the parts themselves (sizes, the IR band,
the latch) are the datasheet's (:mod:`physics.parts.datasheet`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from coordinator.medium_range import G2_MIN_GAP


@dataclass(frozen=True)
class DockingProfile:
    """Every constant of the docking controller (SI units)."""

    # -- per generation (no defaults: each profile says)
    approach_gap_m: float
    """Where long range aims: the middle of the band where the IR sees the other plate
    (paper III-A): G2 20-50 mm (blind below 20 mm, III-D), G3 10-50 mm (IV-B; the paper's G3
    long range stopped about 30 mm apart)."""
    medium_end_gap_m: float
    """Medium range ends centred at this gap: G2 just above its blind distance (short range
    closes the rest blind); G3 at what its calibrated kinematic model believes is contact,
    which leaves about a millimetre (paper IV-D: ~1 mm) since the learnt gap error is good to
    a millimetre and a tilted plate's edge leads its centre."""
    yaw_prior_counts_per_deg: float
    """Planar centering: weight of the kinematic model's yaw, counts per degree. Strong on G2,
    whose part errors can balance the equations 10-15 degrees off (the IR sees yaw weakly),
    while the joint encoders know it to about a degree."""
    press_m: float
    """Short range presses this far past contact: G2 only to seat, G3 to snap its latch.
    G3 6 mm, not 12: tuned on tuning trials 0, 1, 2 and 4 of g3_dock_7_1, where pressing
    12 mm into a blocked plate dragged it 1.5 mm sideways in the bores, off its seat."""
    press_search_m: float
    """... and further, while the face still moves freely (G2 cannot see the gap). Tuned on
    tuning trials 28 and 75 of g2_grow_arm (medium range stopped 31 mm away, the model said
    26)."""
    wiggle_m: float
    """Lateral wiggle about the pressed pose (paper III-C, III-D)."""
    standoff_m: float
    """Long range goes first to its goal backed off this much further along the target's
    normal, then closes in straight. G2 80 mm: g2_long_range_24 tuning trials 1, 2, 4, 5 and
    12, where one long move from afar swept the tip through the target plate. G3 0 (one move,
    as in the paper): not tried on its scenarios."""

    # -- the IR link
    slot_us: int = 8000
    """One face's emitter slot: four 2 ms sub-slots (modules/ir.py)."""
    sync_period_s: float = 1.0
    """Re-sync the slots this often: clocks 100 ppm apart drift 0.1 ms a second."""
    status_period_s: float = 1.0
    """A running MissionStatus at least this often."""
    ir_seen_counts: float = 20
    """A reading this far above ambient: the faces see each other."""
    docked_counts: float = 200
    """Plates at contact that see each other read at least this (G3: opposite pairs saturate)."""
    ambient_counts: float = 60.0
    """Assumed room ambient for saturation checks (the readings are differences)."""
    lost_readings_s: float = 0.5
    """No fresh IR for this long: stop moving."""
    give_up_readings_s: float = 5.0
    """... and this long: the phase fails."""

    # -- long range
    acquire_s: float = 1.0
    """How long to look for the other face after a long-range move."""
    spiral_step_m: float = 0.008
    """Spiral search: lateral spacing of the goals' rings (the G3 band sees about +-20 mm)."""
    spiral_rings: int = 4
    guard_min_joints: int = 12
    """Only a moving chain of at least this many joints goes by the standoff and the guarded
    close: a 24-segment arm's model errs by tens of millimetres along the normal
    (g2_long_range_24), a six-segment arm's by a few (g2_grow_arm), where the one move of the
    paper ends in the band and the IR's narrow view at the approach gap is what starts the
    spiral (tests/scenarios/spiral_search.toml: seen from afar, a face 36 mm off)."""
    guard_far_share: float = 0.05
    """G2's guarded close (:mod:`coordinator.docking.guarded`, with a standoff): the far
    pairs' share of the readings that marks the crossing; 5 % is crossed at 55 +- 2 mm on
    sampled plates within 30 mm laterally (nominal model), well clear of the noise."""
    guard_step_m: float = 0.010
    """... looked for in steps of this along the normal ..."""
    guard_steps: int = 20
    """... at most this many ..."""
    guard_settle_s: float = 3.0
    """... each read once the chain is still, or after this (g2_long_range_24 tuning trial 1:
    the tip rang +-40 mm after its joints arrived)."""
    guard_arrived_m: float = 0.005
    """The guarded close ends when the model's face is this close to its goal at the
    approach gap, not when its joints are (:func:`coordinator.docking.guarded.until_at_goal`;
    g2_long_range_24 tuning trials 25 and 31 ended mid-swing, 3 and 19 with the gap alone
    30-37 mm sideways) ..."""
    guard_end_s: float = 3.0
    """... or after this (the stillness of ``guard_settle_s`` hardly ever came sooner)."""
    via_step_m: float = 0.050
    """... by way of poses on the straight line from where the tip is, this far apart: one
    joint-space move of a long chain swept the tip through the target plate even with its
    joints arriving together (g2_long_range_24 tuning trials 6 and 13) ..."""
    via_tolerance_rad: float = math.radians(1.0)
    """... each passed once every joint is within this of it ..."""
    synchronised_floor: float = 0.02
    """A synchronised move's slowest joint, as a fraction of the move's speed (0 would mean
    the firmware's default speed)."""
    long_range_ik_m: float = 0.001
    """Long range's goal counts as reached when IK ends this close (and ``long_range_ik_rad``):
    a chain with fewer joints than the goal constrains reaches a goal a sensor bias has moved
    only to within a fraction of a millimetre; medium range acquires within 30 mm and 20°."""
    long_range_ik_rad: float = math.radians(1.0)
    overload_fraction: float = 1.0
    """Long range refuses a move that loads a joint against gravity with more than this
    fraction of its drive's torque: more than the drive can hold. Near the limit outcomes
    are mixed either side (g3_two_nodes_3d tuning trials: 93 % and 101 % held and docked,
    trial 5 over 100 % collapsed 53°; a random layout at 94 % collapsed), so the limit is
    the drive's torque itself, not a tuned margin."""

    # -- medium range
    medium_max_steps: int = 120
    centred_m: float = 0.0005
    """Computed offset: centred within this laterally ..."""
    centred_rad: float = math.radians(1.0)
    """... and this in every angle."""
    centring_gate_m: float = 0.0003
    """Centering: the gap closes at full rate only within this laterally (as medium range's
    own gate) ..."""
    centring_gate_rad: float = math.radians(0.3)
    """... and this in angle; further off, more slowly."""
    max_close_m: float = 0.002
    """One medium-range move closes the gap by at most this."""
    blocked_within_m: float = 0.005
    """Within a tilted plate's edge of contact, a step asked to close at least
    ``blocked_min_m`` that moved less than ``blocked_fraction`` of it, ``blocked_steps``
    times running: the plates touch."""
    blocked_min_m: float = 0.0002
    blocked_fraction: float = 0.3
    blocked_steps: int = 2
    ir_gap_band_m: tuple[float, float] = (0.011, 0.030)
    """Where the readings measure the gap (G3; saturated closer in): the kinematic model's
    gap error is learnt here."""

    # -- moves
    move_tolerance_rad: float = math.radians(0.25)
    """A joint within this of its target has arrived."""
    loaded_tolerance_rad: float = math.radians(2.0)
    """A joint under gravity stops this short at most (the drive has no integral term)."""
    sag_passes: int = 2
    """Moves re-aimed once by what the joints fell short."""
    ik_tolerance_mm: float = 0.1
    """solve_ik's convergence, in an IK failure's figures."""
    settled_rad: float = math.radians(0.05)
    """No joint moved more than this ..."""
    settle_s: float = 0.5
    """... for this long: the joints have stopped."""
    small_speed_rad_s: float = math.radians(10.0)
    """Joint speed of the small moves of medium and short range."""

    # -- short range and latching
    wiggle_rad: float = math.radians(1.5)
    tilt_step_rad: float = math.radians(1.5)
    """3-D short range, pressed but not latched (:func:`coordinator.docking.press.seek_tilt`):
    the press is tilted this much each way about the two in-face axes ..."""
    tilt_preload_m: float = 0.001
    """... pressed this far past where the face stopped (not the full press) ..."""
    tilt_deeper_m: float = 0.0003
    """... and a tilt kept when the face went at least this much deeper with it ..."""
    tilt_rounds: int = 5
    """... at most this many times (g3_dock_3d tuning trials 1 and 4 ended medium range
    4.6 and 5.9 degrees tilted; 0: never)."""
    forward_step_m: float = 0.003
    """The press goes in straight steps of this: one long joint-space move would swing the
    face off the line between the plates."""
    sma_wait_s: float = 20.0
    """The SMA opens in ~10 s (physics/latch.py)."""
    latch_wait_s: float = 10.0
    """The spring closes in ~7 s."""
    confirm_s: float = 3.0
    """Latch reports and IR must agree within this."""
    short_tries: int = 3
    seat_relax_s: float = 2.0
    """G2's latch phase, while the spring closes: give way this long to the pins' bores, which
    pull the plate toward its seat (``latch.reseat``; tuning trials 31 and 35 of g2_grow_arm;
    the length assumed, not tuned). Planar G3 short range gives way this long too (the
    settling below lost tuning trial 14 of g3_dock_7_1 to the time limit); 3-D G3:
    ``seat_relax_max_s``."""
    seat_relax_max_s: float = 8.0
    """3-D G3 short range gives way until the face stops turning
    (:mod:`coordinator.docking.settle`), at most this long (assumed, not tuned): 2 s left
    tuning trials 0, 4, 16, 18, 22 and 31 of g3_dock_3d turned in the bores, undocked (they
    dock giving way until settled) ..."""
    seat_still_s: float = 1.0
    """... stopped: the kinematic model's face turned less than ``seat_still_rad`` over the
    last this long (the bores pull it home with a ~2 s time constant) ..."""
    seat_still_rad: float = math.radians(0.1)
    """... (the model tracks the face's turn to 0.15-0.33 degrees rms)."""
    seat_drift_m: float = 0.002
    """... or the kinematic model's gap grew this much past contact (or past where it began to
    give way, if further): the face sinks off the plate under the chain's weight (tuning
    trials 7 and 10 of g3_two_nodes_3d backed off 7 mm and collapsed when let go up to the
    cap). The gap, not any move: a plate seating goes 1-2 mm flush and sideways (a 2 mm
    bound on any move lost tuning trials 0 and 10 of g3_dock_3d). Past contact, not past the
    start: a face let go after a press springs back out of it (1 mm past the start cut the
    give-way short on tuning trials 38, 44 and 54 of g3_dock_3d)."""
    relax_s: float = 1.0
    """After latching: hold where the joints are for this long ..."""
    relax_every_s: float = 0.1
    """... again this often, so the joints give way to the latch."""
    back_off_m: float = 0.030
    """Release: how far the face backs away."""


PROFILES: dict[str, DockingProfile] = {
    "G2": DockingProfile(approach_gap_m=0.035, medium_end_gap_m=G2_MIN_GAP + 0.001,
                         yaw_prior_counts_per_deg=200.0, press_m=0.004, press_search_m=0.012,
                         wiggle_m=0.0012, standoff_m=0.080),
    "G3": DockingProfile(approach_gap_m=0.030, medium_end_gap_m=0.0,
                         yaw_prior_counts_per_deg=10.0, press_m=0.006, press_search_m=0.0,
                         wiggle_m=0.0008, standoff_m=0.0),
}


def profile_for(generation: str) -> DockingProfile:
    """The docking profile of a generation; ValueError naming the choices otherwise."""
    try:
        return PROFILES[generation]
    except KeyError:
        raise ValueError(f"no docking profile for generation {generation!r}; use one of: "
                         f"{', '.join(PROFILES)}") from None
