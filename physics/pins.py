"""Pins and chamfered holes of a plate pair: capture, jamming, wiggling, seating (pure numpy).

Do the pins go into the chamfered holes (lateral <= 3 mm and rotation <= 8
degrees, paper III), and do they seat or jam? Jamming is a seeded
statistical model (a numpy ``Generator`` is passed in); each lateral
perturbation ("wiggling", paper III-D) gives a jammed pin set another
chance. :class:`CaptureModel` is the statistics of one press,
:class:`PinSet` the stateful pins stepped once per control tick. How far the
plates are from mated is :func:`physics.parts.mating.mating_error`.

Every figure has its source next to it: the paper's words where it gives
them, "assumed" otherwise. Everything is deterministic given the rng.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from physics import bounds
from physics.parts.mating import MatingError


@dataclass(frozen=True)
class CaptureParams:
    """Figures of the pin-and-chamfer capture model."""

    max_lateral_m: float = bounds.CAPTURE_LATERAL_MM * 1e-3
    """Paper III: the chamfered holes (6 mm at the face) and pointed pins remove
    "up to 3mm of translational error"."""
    max_rotation_rad: float = math.radians(bounds.CAPTURE_ROTATION_DEG)
    """Paper III: "... or 8° of rotational error" (applied to tilt and to roll)."""
    pin_length_m: float = bounds.PIN_LENGTH_MM * 1e-3
    """How far the pin tips stand proud of the face: pins meet the other plate
    (hole or face) when the gap is below this (``physics.bounds``)."""
    seat_gap_m: float = 0.001
    """Gap at or below which the plates touch for a press (assumed; absorbs the
    soft-contact penetration of the simulator)."""
    seated_lateral_m: float = bounds.SEATED_LATERAL_MM * 1e-3
    seated_rotation_rad: float = math.radians(bounds.SEATED_ROTATION_DEG)
    seated_gap_m: float = bounds.SEATED_GAP_MM * 1e-3
    """The seated pose's mechanical play (``physics.bounds``): pins count as
    home only this close to the seated pose, latched or not."""
    release_gap_m: float = 0.003
    """Separation beyond which seated, unlatched pins are no longer home and a
    connection counts as released (assumed: "a few mm")."""
    plate_half_m: float = 0.0225
    """Half a plate's side (G3 45 mm; G2's 50 mm plates a little more): a
    tilted plate touches first at its edge, its centre still this times
    sin(tilt) away, and pins pressed in there are guided home by their
    chamfers (within the tolerance)."""
    seat_force_n: float = 2.0
    """Plate-to-plate normal force needed to slide the pins home through the
    chamfer and an open latch (assumed; friction only)."""
    extract_force_n: float = 2.0
    """Pull needed to draw seated, unlatched pins out of their bores (assumed;
    friction only, as for pushing them in)."""
    safe_fraction: float = 0.6
    """Below this fraction of the tolerance (combined, see
    :meth:`CaptureModel.utilisation`) a press never jams (assumed)."""
    jam_prob_edge: float = 0.7
    """Probability that a single press jams at the edge of the tolerance
    (assumed; the paper says only that wiggling "greatly increased the
    probability of a successful secure docking", III-D)."""
    jam_exponent: float = 2.0
    """Shape of the rise of the jam probability from the safe fraction to the
    edge (assumed)."""
    wiggle_ref_amplitude_m: float = 0.0005
    """A lateral perturbation of at least this size is a full wiggle; smaller
    ones count in proportion (assumed)."""
    wiggle_deadband_m: float = 2e-5
    """Per-tick lateral motion below this is simulator jitter, not a
    perturbation, when wiggles are inferred from motion (assumed)."""


@dataclass(frozen=True)
class PressResult:
    """Outcome of one press (:meth:`CaptureModel.press`)."""

    captured: bool          # pins inside the chamfers (within 3 mm / 8 degrees)
    seated: bool            # pins home
    jammed: bool            # pins in the chamfers but wedged, not home
    blocked: bool           # outside the tolerance: pin tips hit the other plate's face
    wiggles_used: int       # wiggles spent before seating (or all of them if still jammed)
    jam_probability: float  # the per-press jam probability for this error


class CaptureModel:
    """Statistical model of pins entering chamfered holes.

    * Capture is a box: lateral <= ``max_lateral_m`` and tilt, |roll error| <=
      ``max_rotation_rad`` (paper III). Outside it nothing ever seats.
    * Inside it, a press (normal force >= ``seat_force_n``) jams with
      probability ``p_jam(u) = jam_prob_edge * clip((u - safe) / (1 - safe), 0, 1) ** jam_exponent``
      where ``u`` is the combined utilisation (:meth:`utilisation`).
    * Each wiggle of amplitude ``a`` while jammed and pressed frees and seats
      the pins with probability ``min(1, a / wiggle_ref_amplitude_m) * (1 - p_jam(u))``:
      another chance, as good as a fresh press.
    """

    def __init__(self, params: CaptureParams | None = None) -> None:
        self.params = params or CaptureParams()

    def at_seat(self, error: MatingError) -> bool:
        """True when the plates sit at the seated pose within the connector's play."""
        p = self.params
        return (abs(error.gap_m) <= p.seated_gap_m and error.lateral_m <= p.seated_lateral_m
                and error.tilt_rad <= p.seated_rotation_rad
                and abs(error.roll_rad) <= p.seated_rotation_rad)

    def in_tolerance(self, error: MatingError) -> bool:
        """True when the pins fall inside the chamfers (the paper's 3 mm and 8 degrees)."""
        p = self.params
        return (error.lateral_m <= p.max_lateral_m and error.tilt_rad <= p.max_rotation_rad
                and abs(error.roll_rad) <= p.max_rotation_rad)

    def utilisation(self, error: MatingError) -> float:
        """Combined fraction of the tolerance used: sqrt(sum of squared ratios).

        Errors add up inside a chamfer, so a pin near the edge in two ways at
        once jams more easily than one near the edge in one way (assumed).
        """
        p = self.params
        return math.sqrt((error.lateral_m / p.max_lateral_m) ** 2
                         + (error.tilt_rad / p.max_rotation_rad) ** 2
                         + (error.roll_rad / p.max_rotation_rad) ** 2)

    def jam_probability(self, error: MatingError) -> float:
        """Probability that one press with this error jams (0 outside the tolerance too)."""
        if not self.in_tolerance(error):
            return 0.0
        p = self.params
        x = (self.utilisation(error) - p.safe_fraction) / (1.0 - p.safe_fraction)
        return p.jam_prob_edge * min(1.0, max(0.0, x)) ** p.jam_exponent

    def wiggle_seat_probability(self, error: MatingError, amplitude_m: float) -> float:
        """Probability that one wiggle of ``amplitude_m`` seats a jammed, pressed pin set."""
        if not self.in_tolerance(error):
            return 0.0
        efficacy = min(1.0, max(0.0, amplitude_m) / self.params.wiggle_ref_amplitude_m)
        return efficacy * (1.0 - self.jam_probability(error))

    def press(self, error: MatingError, force_n: float, rng: np.random.Generator,
              wiggles: int = 0, wiggle_amplitude_m: float | None = None) -> PressResult:
        """One press from contact with this error, followed by up to ``wiggles`` wiggles.

        Draws one number for the press (only if captured and pressed hard
        enough) and one per wiggle spent, so results are reproducible for a
        given rng. The wiggles are assumed not to change the error itself;
        the stateful :class:`PinSet` sees the real error every tick instead.
        """
        p = self.params
        p_jam = self.jam_probability(error)
        if not self.in_tolerance(error):
            return PressResult(False, False, False, True, 0, p_jam)
        if force_n < p.seat_force_n:
            return PressResult(True, False, False, False, 0, p_jam)
        if rng.random() >= p_jam:
            return PressResult(True, True, False, False, 0, p_jam)
        amp = p.wiggle_ref_amplitude_m if wiggle_amplitude_m is None else wiggle_amplitude_m
        p_free = self.wiggle_seat_probability(error, amp)
        for i in range(wiggles):
            if rng.random() < p_free:
                return PressResult(True, True, False, False, i + 1, p_jam)
        return PressResult(True, False, True, False, wiggles, p_jam)


class PinState(str, enum.Enum):
    """Where the pins of a plate pair are (both pin sets move together)."""

    APART = "apart"         # gap beyond the pin length: no contact between pins and plates
    BLOCKED = "blocked"     # within pin length but outside the tolerance: tips on the face
    ENTERING = "entering"   # in the chamfers, not home (not pressed, or stopped by a closed G2 latch)
    JAMMED = "jammed"       # in the chamfers, wedged
    SLIDING = "sliding"     # pressed past the jam, sliding home: not yet at the seated pose
    SEATED = "seated"       # home: at the seated pose within the connector's play
    STRAINED = "strained"   # latched, but the plates are held off the seated pose


class PinSet:
    """Stateful pins of one plate pair, stepped once per control tick.

    Rules (see :class:`CaptureModel` for the numbers):

    * gap > pin length -> APART (a jam is forgotten; the next entry draws anew);
    * within pin length and outside the tolerance -> BLOCKED;
    * inside it -> ENTERING; pressed (force >= seat force, gap <= seat gap)
      with ``passage`` (no closed G2 latch in the way) -> one draw: SLIDING or
      JAMMED;
    * JAMMED and pressed: each wiggle is one more chance to slide free;
    * SLIDING: the pins are past any jam and slide home; SEATED once the plates,
      pressed, are at the seated pose within the play (:meth:`CaptureModel.at_seat`);
    * SEATED, unlatched: the pins sit in their bores (the physics holds the
      plates there) until pulled out with ``extract_force_n`` (-> SLIDING);
    * SLIDING or SEATED -> ENTERING beyond ``release_gap_m``, BLOCKED outside the
      tolerance;
    * ``held`` (a latch has the pins): SEATED at the seated pose, STRAINED off it.
      Nothing is seated that the geometry forbids.

    Wiggles are either given per tick (``wiggle=True``: one full wiggle) or,
    with ``wiggle=None``, inferred from the lateral offset's motion while
    jammed: every ``wiggle_ref_amplitude_m`` of lateral travel (ignoring
    per-tick motion below ``wiggle_deadband_m``) is one full wiggle.
    """

    def __init__(self, capture: CaptureModel | None = None) -> None:
        self.capture = capture or CaptureModel()
        self.state = PinState.APART
        self.wiggles_seen = 0
        self._travel = 0.0
        self._last_lateral: np.ndarray | None = None

    def step(self, error: MatingError, normal_force_n: float, rng: np.random.Generator, *,
             passage: bool = True, held: bool = False, wiggle: bool | None = None,
             pull_n: float = 0.0) -> PinState:
        """Advance one tick and return the new state (``pull_n``: how hard the plates
        are pulled apart while the pins are in their bores)."""
        p = self.capture.params
        lateral = np.asarray(error.offset_m[1:3], dtype=float)
        moved = 0.0 if self._last_lateral is None else float(np.linalg.norm(lateral - self._last_lateral))
        self._last_lateral = lateral
        home = self.capture.at_seat(error)
        if held:
            self.state = PinState.SEATED if home else PinState.STRAINED
            self._travel = 0.0
            return self.state
        tol = self.capture.in_tolerance(error)
        touching = p.seat_gap_m + p.plate_half_m * math.sin(error.tilt_rad)
        pressed = normal_force_n >= p.seat_force_n and error.gap_m <= touching and passage
        if error.gap_m > p.pin_length_m:
            self.state = PinState.APART
        elif self.state in (PinState.SEATED, PinState.SLIDING, PinState.STRAINED):
            if not tol:
                self.state = PinState.BLOCKED
            elif error.gap_m > p.release_gap_m:
                self.state = PinState.ENTERING
            elif self.state is PinState.SEATED:
                if pull_n >= p.extract_force_n or not home:
                    self.state = PinState.SLIDING
            else:   # pins slide home only while pressed
                self.state = PinState.SEATED if home and pressed else PinState.SLIDING
        elif not tol:
            self.state = PinState.BLOCKED
        elif self.state is PinState.JAMMED:
            chances = self._wiggles(moved, wiggle)
            if pressed and chances:
                p_free = self.capture.wiggle_seat_probability(error, p.wiggle_ref_amplitude_m)
                for _ in range(chances):
                    self.wiggles_seen += 1
                    if rng.random() < p_free:
                        self.state = PinState.SEATED if home else PinState.SLIDING
                        break
        else:
            self.state = PinState.ENTERING
            if pressed:
                jammed = rng.random() < self.capture.jam_probability(error)
                self.state = (PinState.JAMMED if jammed else
                              PinState.SEATED if home else PinState.SLIDING)
                self._travel = 0.0
        if self.state is not PinState.JAMMED:
            self._travel = 0.0
        return self.state

    def _wiggles(self, moved: float, wiggle: bool | None) -> int:
        if wiggle is not None:
            return 1 if wiggle else 0
        if moved > self.capture.params.wiggle_deadband_m:
            self._travel += moved
        n = int(self._travel // self.capture.params.wiggle_ref_amplitude_m)
        self._travel -= n * self.capture.params.wiggle_ref_amplitude_m
        return n

    @property
    def inserted(self) -> bool:
        """Pins in the holes but not home (a closing latch leg rests on them)."""
        return self.state in (PinState.ENTERING, PinState.JAMMED, PinState.SLIDING)

    @property
    def seated(self) -> bool:
        return self.state is PinState.SEATED

    @property
    def free(self) -> bool:
        """Past any jam: sliding home, or home."""
        return self.state in (PinState.SLIDING, PinState.SEATED)
