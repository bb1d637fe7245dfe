"""What the paper says, verbatim, with the section each quote is in.

Every "the paper" cell of the README and of ``polybot paper`` comes from here;
``tests/test_paper.py`` checks each quote against the paper's text. Where the
emulator goes beyond the paper, :data:`BEYOND` says so in our own words.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Quote:
    text: str       # verbatim from the paper
    section: str    # e.g. "IV-A"

    def cell(self) -> str:
        return f'"{self.text}" ({self.section})'


QUOTES: dict[str, Quote] = {
    "error_growth": Quote(
        "the error in the position of the chain's other end will be linearly dependent on "
        "the number of modules", "IV-A"),
    "spiral": Quote(
        "a spiral search process is used, using the IR sensors to detect when the docking "
        "modules come into range to start the medium range process", "IV-A"),
    "g2_computed_offset": Quote(
        "The computed offset method suffered from inaccuracy and variability of "
        "sensor/emitter model, causing the constraint solver to fail.", "III-D"),
    "g2_centering": Quote(
        "The centering method proved much more robust to sensor errors", "III-D"),
    "g2_blind": Quote("at a distance of about 20mm the sensors became useless", "III-D"),
    "g2_angles": Quote("highly sensitive to the angle parameters", "III-D"),
    "g3_distance": Quote(
        "Now the dominating parameter is the distance between the emitter and detector and "
        "not the angles between them.", "IV-B"),
    "g3_band": Quote(
        "The IR emitter and receivers were tuned so that the intensity model would be well "
        "conditioned in the 10–50mm range.", "IV-B"),
    "g3_offset_10mm": Quote(
        "The medium range strategy (using the computed offset method) has been shown to work "
        "experimentally until about 10mm.", "IV-D"),
    "g3_centering": Quote(
        "the medium range strategy steers the faces to within about 1mm of perfectly docked",
        "IV-D"),
    "g3_long_range": Quote(
        "the long range (inverse kinematic) approach correctly maneuvers the two docking faces "
        "to a point approximately 30mm apart", "IV-D"),
    "g3_not_latched": Quote(
        "The final step of docking has not been entirely successful due to very demanding "
        "tolerances in the latch mechanisms.", "IV-D"),
    "wiggle": Quote(
        "It was found that after the latches are allowed to close, it is beneficial to add "
        "orthogonal perturbations (\"wiggling\") to ensure a proper fit. This greatly "
        "increased the probability of a successful secure docking.", "III-D"),
    "capture": Quote(
        "removing up to 3mm of translational error or 8° of rotational error", "III"),
    "sma": Quote(
        "SMA actuators are notoriously slow and this process typically takes on the order of "
        "ten seconds.", "IV-C"),
    "g2_torque": Quote(
        "The torque limits in the G2 modules would not support a chain that long in the "
        "non-planar case.", "III-D"),
    "sync": Quote(
        "The two sides are synchronized periodically through the independent wired "
        "communications bus.", "III-B"),
    "g2_grow": Quote(
        "So a complete reconfiguration has now taken place: the arm has grown by adding the "
        "extra module to its end.", "III-D"),
    "g2_24": Quote(
        "the 24 module arm is able to consistently bring the plates of its two end modules to "
        "within the medium phase region of acquisition", "III-D"),
    "g3_seven": Quote(
        "Within a single horizontal plane, a chain of seven modules attempts to dock with an "
        "eighth", "IV-D"),
    "acquisition": Quote(
        "the medium phase is designed to be effective with independent starting errors of up "
        "to: 30mm of translational error", "III"),
}

BEYOND = {
    "g3_latching": "beyond the paper: it did not achieve G3's final latching; this is the "
                   "emulator's own result",
    "scenario": "beyond the paper: no such experiment in it",
}
