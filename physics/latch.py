"""Connector and latch mechanics of PolyBot interface plates (pure Python and numpy).

This module knows nothing about the bus or MuJoCo. It answers four questions
for the physics server, every control tick:

1. **Mating geometry** lives in :mod:`physics.parts.mating` (how far two
   plates are from being mated, the seated pose of each orientation).
2. **Capture** (:class:`CaptureModel`, :class:`PinSet`): do the pins go into
   the chamfered holes (lateral <= 3 mm and rotation <= 8 degrees, paper III),
   and do they seat or jam? Jamming is a seeded statistical model (a numpy
   ``Generator`` is passed in); each lateral perturbation ("wiggling", paper
   III-D) gives a jammed pin set another chance.
3. **Latch actuators** (:class:`SmaLatch` for G2, :class:`PassiveLatch` for
   G3): a first-order thermal model of the SMA wire (I^2 R heating,
   convective cooling), a hysteretic phase fraction that sets the latch
   position, a return spring that closes it, and engagement rules: the
   latch only catches seated pins; a G3 latch also snaps shut when seated
   pins are pushed in with about 15 N (paper IV-C, "just over 1.5kg").
4. **The pair** (:class:`Connector`): pins plus the two plates' latches,
   stepped once per control tick; it says when the plates are held (weld
   on), when they are free again and when they have separated (released).

Frames and the mating orientations: :mod:`physics.parts.mating`.

Every figure has its source next to it: the paper's words where it gives
them, "assumed" otherwise. Everything is deterministic given the rng.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from physics import bounds
from physics.parts.datasheet import PASSIVE_SNAP_FORCE_N, datasheet
from physics.parts.mating import MatingError

# --------------------------------------------------------------------------
# 2. Capture: chamfered holes, pointed pins, jamming and wiggling
# --------------------------------------------------------------------------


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


# --------------------------------------------------------------------------
# 3. Latch actuators: SMA wire, return spring, passive latching
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class SmaParams:
    """SMA wire and latch figures. The paper names "150 micron shape memory alloy
    (SMA) wire" contracting about 4 % (III) and an opening time "on the order of
    ten seconds" (IV-C); everything else is assumed."""

    open_time_s: float = 10.0
    """Time from cold to fully open at the nominal current. Paper IV-C: "SMA
    actuators are notoriously slow and this process typically takes on the
    order of ten seconds". The thermal capacitance is derived from it."""
    nominal_current_a: float = 0.25
    """Drive current the firmware should use (assumed; the order of current
    commonly used for 150 micron actuator wire)."""
    resistance_ohm: float = 10.0
    """Both wires in series (assumed: roughly 50 ohm/m for 150 micron NiTi,
    about 0.2 m of wire in all)."""
    ambient_c: float = 25.0
    """Ambient and initial wire temperature (assumed)."""
    steady_temp_c: float = 140.0
    """Wire temperature reached if the nominal current is held (assumed); sets
    the convective conductance G = I^2 R / (T_steady - T_ambient)."""
    austenite_start_c: float = 88.0
    """Heating: contraction starts (assumed: a typical 90 degree actuator alloy)."""
    austenite_finish_c: float = 98.0
    """Heating: contraction complete (assumed, same alloy)."""
    martensite_start_c: float = 72.0
    """Cooling: the spring starts to stretch the wire back (assumed, same alloy)."""
    martensite_finish_c: float = 62.0
    """Cooling: fully relaxed (assumed, same alloy)."""
    open_fraction: float = 0.95
    """Latch position (0 closed .. 1 open) at and above which it counts as open (assumed)."""
    clear_fraction: float = 0.5
    """Position at which the latch legs leave (or enter) the pin grooves and
    the pins' path (assumed)."""
    closed_fraction: float = 0.05
    """Position at and below which an empty latch counts as closed (assumed)."""

    @property
    def open_temp_c(self) -> float:
        """Wire temperature at which the latch reaches ``open_fraction`` while heating."""
        return self.austenite_start_c + self.open_fraction * (
            self.austenite_finish_c - self.austenite_start_c)

    @property
    def conductance_w_per_k(self) -> float:
        """Convective conductance hA of the wire (derived)."""
        return self.nominal_current_a ** 2 * self.resistance_ohm / (self.steady_temp_c - self.ambient_c)

    @property
    def time_constant_s(self) -> float:
        """Thermal time constant C / hA, chosen so that the latch opens in ``open_time_s``."""
        ratio = (self.steady_temp_c - self.ambient_c) / (self.steady_temp_c - self.open_temp_c)
        return self.open_time_s / math.log(ratio)

    @property
    def capacitance_j_per_k(self) -> float:
        """Effective heat capacity (derived; includes heat sunk into the latch plate)."""
        return self.time_constant_s * self.conductance_w_per_k

    def close_time_s(self, from_temp_c: float | None = None) -> float:
        """Time for the cooling wire to let the spring close an empty latch (to
        ``closed_fraction``), from ``from_temp_c`` (default: just opened)."""
        t0 = self.open_temp_c if from_temp_c is None else from_temp_c
        t_closed = self.martensite_finish_c + self.closed_fraction * (
            self.martensite_start_c - self.martensite_finish_c)
        if t0 <= t_closed:
            return 0.0
        return self.time_constant_s * math.log((t0 - self.ambient_c) / (t_closed - self.ambient_c))

    def validate(self) -> None:
        """Raise ValueError on inconsistent figures."""
        if not (self.martensite_finish_c < self.martensite_start_c
                and self.austenite_start_c < self.austenite_finish_c
                and self.martensite_finish_c < self.austenite_start_c
                and self.martensite_start_c < self.austenite_finish_c):
            raise ValueError("SMA transformation temperatures must satisfy Mf < Ms, As < Af, Mf < As, Ms < Af")
        if not self.ambient_c < self.martensite_finish_c:
            raise ValueError("ambient must be below Mf, or the latch never closes")
        if not self.steady_temp_c > self.open_temp_c:
            raise ValueError("steady temperature at nominal current must exceed the opening temperature")
        if not 0.0 < self.closed_fraction < self.clear_fraction < self.open_fraction <= 1.0:
            raise ValueError("need 0 < closed_fraction < clear_fraction < open_fraction <= 1")
        if self.open_time_s <= 0 or self.nominal_current_a <= 0 or self.resistance_ohm <= 0:
            raise ValueError("open_time_s, nominal_current_a and resistance_ohm must be positive")


class SmaWire:
    """First-order thermal model of the SMA wire and its hysteretic phase fraction.

    ``C dT/dt = I^2 R - G (T - T_ambient)``, integrated exactly over each step
    (stable for any dt). The austenite fraction ``xi`` (0 relaxed .. 1 fully
    contracted) follows the heating ramp As..Af when rising and the cooling
    ramp Mf..Ms when falling, and stays put in between (play hysteresis).
    """

    def __init__(self, params: SmaParams | None = None) -> None:
        self.params = params or SmaParams()
        self.params.validate()
        self.temperature_c = self.params.ambient_c
        self.current_a = 0.0
        self.fraction = 0.0

    def step(self, dt: float, current_a: float) -> float:
        """Advance ``dt`` seconds with ``current_a`` flowing; return the new fraction."""
        p = self.params
        if dt < 0:
            raise ValueError("dt must be >= 0")
        i = max(0.0, float(current_a))   # the drive is unipolar; the wire heats either way
        self.current_a = i
        t_inf = p.ambient_c + i * i * p.resistance_ohm / p.conductance_w_per_k
        decay = math.exp(-dt / p.time_constant_s)
        self.temperature_c = t_inf + (self.temperature_c - t_inf) * decay
        t = self.temperature_c
        heat = min(1.0, max(0.0, (t - p.austenite_start_c) / (p.austenite_finish_c - p.austenite_start_c)))
        cool = min(1.0, max(0.0, (t - p.martensite_finish_c) / (p.martensite_start_c - p.martensite_finish_c)))
        self.fraction = min(max(self.fraction, heat), cool)
        return self.fraction


class LatchState(str, enum.Enum):
    """What a plate's latch is doing."""

    CLOSED_EMPTY = "closed_empty"  # spring-closed, nothing in its grooves
    OPENING = "opening"            # wire heating, legs on their way out
    OPEN = "open"                  # legs clear of the holes
    CLOSING = "closing"            # wire cooling, or a leg resting on pins that are not home
    LATCHED = "latched"            # legs in the grooves of seated pins: plates held


@dataclass(frozen=True)
class LatchStatus:
    """A latch's state and what the hardware plane exposes (current, temperature)."""

    state: LatchState
    position: float        # 0 closed .. 1 fully open (mechanical)
    temperature_c: float   # wire temperature
    current_a: float       # wire current
    engaged: bool          # legs in the grooves (== state is LATCHED)


class SmaLatch:
    """G2 latch: SMA opens it, the return spring closes it (paper III).

    Engagement: the legs catch the pin grooves only when they close (cross
    ``clear_fraction`` downwards) over *seated* pins. Closing over pins that
    are in the holes but not home leaves a leg resting on a pin at
    ``clear_fraction`` (state CLOSING) until the pins seat; then it snaps in.
    A closed G2 latch is never pushed aside: the pins cannot get past it
    (the firmware must open it first, paper IV-C). Opening (position >=
    ``clear_fraction``) frees the pins.
    """

    passive: bool = False
    """Whether seated pins can push a closed latch aside (G3)."""

    def __init__(self, params: SmaParams | None = None, *, snap_force_n: float = math.inf) -> None:
        self.params = params or SmaParams()
        self.wire = SmaWire(self.params)
        self.snap_force_n = snap_force_n
        self.position = 0.0
        self.engaged = False
        self._state = LatchState.CLOSED_EMPTY

    def hold_pins(self) -> None:
        """Start latched over seated pins (a chain's first plate on its frame's pins)."""
        self.engaged = True
        self._state = LatchState.LATCHED

    @property
    def legs_clear(self) -> bool:
        """Legs out of the pins' path (pins can pass, and latched pins are free)."""
        return self.position >= self.params.clear_fraction

    def lets_pins_pass(self) -> bool:
        """Can pins reach home past this latch? (engaged already, legs clear, or passive:
        G3 pins reach the legs' ramps and snap past them at ``snap_force_n``)."""
        return self.engaged or self.legs_clear or self.passive

    def step(self, dt: float, current_a: float, pins_seated: bool, *, pins_inserted: bool = False,
             normal_force_n: float = 0.0) -> LatchStatus:
        """Advance ``dt`` seconds with ``current_a`` through the wire.

        ``pins_seated``: the mating plate's pins are home in this plate's holes;
        ``pins_inserted``: they are in the holes but not home (a closing leg
        rests on them); ``normal_force_n``: plate-to-plate compressive force
        (only a passive latch uses it).
        """
        p = self.params
        prev = self.position
        xi = self.wire.step(dt, current_a)
        if self.engaged and xi >= p.clear_fraction:
            self.engaged = False
        if not self.engaged and pins_seated and xi < p.clear_fraction:
            if prev >= p.clear_fraction:
                self.engaged = True             # the spring closes the legs over the grooves
            elif self.passive and normal_force_n >= self.snap_force_n:
                self.engaged = True             # pins pushed the legs aside; they snap back
        if (not self.engaged and pins_inserted and not pins_seated and xi < p.clear_fraction
                and prev >= p.clear_fraction):
            self.position = p.clear_fraction    # a leg rests on a pin that is not home
        else:
            self.position = xi
        if self.engaged:
            self._state = LatchState.LATCHED
        elif self.position >= p.open_fraction:
            self._state = LatchState.OPEN
        elif self.position <= p.closed_fraction:
            self._state = LatchState.CLOSED_EMPTY
        elif self.position > prev or (self.position == prev and self.wire.current_a > 0
                                      and self._state is LatchState.OPENING):
            self._state = LatchState.OPENING
        else:
            self._state = LatchState.CLOSING
        return self.status

    @property
    def status(self) -> LatchStatus:
        return LatchStatus(self._state, self.position, self.wire.temperature_c, self.wire.current_a,
                           self.engaged)

    @property
    def at_rest(self) -> bool:
        """Closed, empty, cold and unpowered: a step without current or pins changes nothing."""
        return (not self.engaged and self.position == 0.0 and self.wire.current_a == 0.0
                and abs(self.wire.temperature_c - self.params.ambient_c) < 1e-3)

    @property
    def state(self) -> LatchState:
        return self._state


class PassiveLatch(SmaLatch):
    """G3 latch: as G2, and seated pins pushed in with at least ``snap_force_n``
    push the legs aside so they snap shut behind the grooves (paper IV-C).
    Release still needs the SMA."""

    passive = True

    def __init__(self, params: SmaParams | None = None, *,
                 snap_force_n: float = PASSIVE_SNAP_FORCE_N) -> None:
        super().__init__(params, snap_force_n=snap_force_n)


def make_latch(generation: str, params: SmaParams | None = None) -> SmaLatch:
    """The latch of a generation's datasheet: :class:`PassiveLatch` or :class:`SmaLatch`."""
    spec = datasheet(generation).latch
    if spec.passive:
        return PassiveLatch(params, snap_force_n=spec.snap_force_n)
    return SmaLatch(params)


# --------------------------------------------------------------------------
# 4. A plate pair: pins plus both plates' latches
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class ConnectorStatus:
    """Result of :meth:`Connector.step`."""

    pins: PinState
    latch_a: LatchStatus
    latch_b: LatchStatus
    held: bool            # some latch engaged: the weld should be active
    connected: bool       # held, or unlatched but not yet separated past release_gap
    orientation: int      # nearest mating orientation (the one to weld in)
    latched_now: bool     # held became True this tick: activate the weld
    unlatched_now: bool   # held became False this tick: deactivate the weld
    released_now: bool    # connected became False this tick (latch open and separated)
    error: MatingError


@dataclass
class Connector:
    """Pins of one plate pair and the latches of its two plates, one step per tick.

    ``latch_a`` and ``latch_b`` belong to the plates, so the server may keep
    them in a per-plate table and pass the same objects in; each latch must
    be stepped exactly once per tick (by its connector when its plate is in a
    pair, directly with ``pins_seated=False`` otherwise).
    """

    generation: str = "G2"
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    capture: CaptureModel = field(default_factory=CaptureModel)
    latch_a: SmaLatch | None = None
    latch_b: SmaLatch | None = None

    def __post_init__(self) -> None:
        self.latch_a = self.latch_a or make_latch(self.generation)
        self.latch_b = self.latch_b or make_latch(self.generation)
        self.pins = PinSet(self.capture)
        self.held = False
        self.connected = False
        self.orientation = 0

    def step(self, dt: float, error: MatingError, normal_force_n: float,
             current_a: float | tuple[float, float] = (0.0, 0.0),
             wiggle: bool | None = None, pull_n: float = 0.0) -> ConnectorStatus:
        """Advance one control tick.

        ``error``: :func:`mating_error` of plate b against plate a now;
        ``normal_force_n``: compressive plate-to-plate contact force (>= 0);
        ``current_a``: SMA currents of plate a's and plate b's latch (one
        number: both); ``wiggle``: a lateral perturbation happened this tick
        (None: infer from the lateral offset's motion); ``pull_n``: how hard the plates
        are pulled apart (seated pins leave their bores above the extraction force).
        """
        ia, ib = (current_a, current_a) if np.isscalar(current_a) else current_a
        la, lb = self.latch_a, self.latch_b
        assert la is not None and lb is not None
        force = max(0.0, float(normal_force_n))
        passage = la.lets_pins_pass() and lb.lets_pins_pass()
        was_held, was_connected = self.held, self.connected
        pins = self.pins.step(error, force, self.rng, passage=passage, held=self.held,
                              wiggle=wiggle, pull_n=pull_n)
        seated, inserted = self.pins.seated, self.pins.inserted
        sa = la.step(dt, ia, seated, pins_inserted=inserted, normal_force_n=force)
        sb = lb.step(dt, ib, seated, pins_inserted=inserted, normal_force_n=force)
        self.held = sa.engaged or sb.engaged
        if self.held and not was_held:
            self.orientation = error.orientation
        if self.held:
            self.connected = True
        elif self.connected and (not self.pins.seated):
            self.connected = False
        return ConnectorStatus(
            pins=pins, latch_a=sa, latch_b=sb, held=self.held, connected=self.connected,
            orientation=self.orientation if self.connected else error.orientation,
            latched_now=self.held and not was_held, unlatched_now=was_held and not self.held,
            released_now=was_connected and not self.connected, error=error)
