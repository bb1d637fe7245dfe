"""One plate pair: its pins and both plates' latches, stepped once per control tick.

It says when the plates are held (a latch engaged: the weld goes on), when
they are free again and when they have separated (released).
:mod:`physics.connectors` keeps one per candidate pair of the robot and
drives them from MuJoCo.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from physics.latch import LatchStatus, SmaLatch, make_latch
from physics.parts.mating import MatingError
from physics.pins import CaptureModel, PinSet, PinState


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
