"""Latch actuators of PolyBot interface plates: SMA wire, return spring, passive latching.

:class:`SmaLatch` (G2) and :class:`PassiveLatch` (G3): a first-order thermal
model of the SMA wire (I^2 R heating, convective cooling), a hysteretic phase
fraction that sets the latch position, a return spring that closes it, and
engagement rules: the latch only catches seated pins; a passive latch also
snaps shut when seated pins are pushed in with about 15 N (paper IV-C, "just
over 1.5kg"). Which kind a generation has is its datasheet's
(:func:`make_latch`). Pure Python: no bus, no MuJoCo.

Every figure has its source next to it: the paper's words where it gives
them, "assumed" otherwise.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from physics.parts.datasheet import PASSIVE_SNAP_FORCE_N, datasheet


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
