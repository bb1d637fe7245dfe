"""One datasheet per PolyBot generation: what its modules are, as a real board's firmware knows it.

The generation is a :class:`Datasheet`, not a name to compare: code asks it
(``sheet.latch.passive``, ``sheet.ir.face_talk``, ``sheet.ir.guides(k)``).
Every figure has its source beside it: the paper's words where it gives
them, "assumed" otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from physics.parts.ir_parts import (G2_BLIND_GAP, IrOptics, LambertianModel, LensedRecessedModel,
                                    NoiseSpec, g2_layout, g3_layout)

PASSIVE_SNAP_FORCE_N = 15.0
"""Paper IV-C: "The force required to insert one set of four pins into a frame is measured at
just over 1.5kg" (1.5 kg * 9.81 = 14.7 N -> 15 N)."""


@dataclass(frozen=True)
class LatchSpec:
    """How a plate's latch works."""

    passive: bool
    """G3: seated pins pushed in hard enough push the legs aside and they snap shut behind the
    grooves (paper IV-C); the SMA still opens it. G2: only the SMA opens it, and pins cannot
    get past a closed latch (the firmware opens it first)."""
    snap_force_n: float
    """Push that snaps a passive latch shut (inf: never)."""


@dataclass(frozen=True)
class IrSpec:
    """What the plates' IR parts can and cannot see."""

    optics: IrOptics
    """The nominal parts (layout, part curves, detector noise)."""
    band_mm: tuple[float, float]
    """Gaps (mm) where the IR sees the other plate well: G2 20-50 (blind below 20 mm, III-D),
    G3 10-50 (IV-B: "well conditioned in the 10-50mm range")."""
    blind_gap_m: float | None
    """Closer than this the recessed parts see nothing, even aligned (G2, III-D); None: the
    plates see each other in every phase, even docked (G3, IV)."""
    paired_slots: bool
    """The paper's 16 readings need both plates' emission slots (G2: 2 plates x 2 receivers x
    4 emitters, III-B); otherwise one plate's slot gives 16 (G3: 4 emitters x 4 detectors)."""
    gap_from_readings: bool
    """The aligned intensity falls monotonically with the gap, so the readings tell the gap
    (G3, IV-B); G2's lensed parts' curve rises and falls again."""
    offset_estimable: bool
    """The nominal model predicts real plates well enough for the computed offset method
    (G3, IV-B); G2's mounting and part variation defeat it (III-D)."""
    face_talk: bool
    """Plates in contact exchange IR messages (which plate, which orientation): G3 (IV);
    G2's recessed parts see nothing at contact."""

    def guides(self, orientation: int) -> bool:
        """Can the IR guide a docking in mating ``orientation`` (0..3)?

        The medium-range methods see every orientation as the optics' aligned
        pose (k = 2) through a frame turned (k - 2) quarter turns, which needs
        the layout to be symmetric under that turn (G3: every quarter turn;
        G2: half turns only).
        """
        return self.optics.layout.turned(orientation - 2) is not None


@dataclass(frozen=True)
class Datasheet:
    """Module geometry, drive, latch and IR figures of one PolyBot generation (metres, kg, N m)."""

    name: str
    length: float      # L: plate to plate when the joint is straight
    width: float       # across the plate, perpendicular to the hinge axis
    height: float      # along the hinge axis
    plate: float       # square interface plate side
    mass: float        # one segment
    torque_limit: float
    encoder_counts_per_rev: int
    latch: LatchSpec
    ir: IrSpec
    source: str

    def figures(self) -> dict[str, object]:
        """The scalar figures (name, size, mass, drive, encoder, source), e.g. for a JSON record."""
        return {f: getattr(self, f) for f in ("name", "length", "width", "height", "plate", "mass",
                                              "torque_limit", "encoder_counts_per_rev", "source")}


DATASHEETS: dict[str, Datasheet] = {
    # Paper, section III: "roughly L x W x H = 60 x 70 x 110 mm", plates about
    # 50 x 50 mm. Mass, torque and encoder resolution are not in the paper:
    # assumed (a brushless motor with gearbox, hall sensors times gear ratio).
    "G2": Datasheet(
        "G2", 0.060, 0.070, 0.110, 0.050, 0.40, 2.0, 4096,
        LatchSpec(passive=False, snap_force_n=math.inf),
        IrSpec(IrOptics(g2_layout(), LensedRecessedModel(), NoiseSpec()), (20.0, 50.0),
               blind_gap_m=G2_BLIND_GAP, paired_slots=True, gap_from_readings=False,
               offset_estimable=False, face_talk=False),
        "paper III (size, plate); mass, torque, encoder assumed"),
    # Paper, section IV: "roughly 50 x 50 x 50 mm", plates slightly smaller.
    "G3": Datasheet(
        "G3", 0.050, 0.050, 0.050, 0.045, 0.25, 1.2, 8192,
        LatchSpec(passive=True, snap_force_n=PASSIVE_SNAP_FORCE_N),
        IrSpec(IrOptics(g3_layout(), LambertianModel(), NoiseSpec()), (10.0, 50.0),
               blind_gap_m=None, paired_slots=False, gap_from_readings=True,
               offset_estimable=True, face_talk=True),
        "paper IV (size); mass, torque, encoder assumed"),
}


def datasheet(name: str) -> Datasheet:
    """The datasheet of a generation by name; ValueError naming the choices otherwise."""
    try:
        return DATASHEETS[name]
    except KeyError:
        raise ValueError(f"unknown generation {name!r}; use one of: "
                         f"{', '.join(DATASHEETS)}") from None
