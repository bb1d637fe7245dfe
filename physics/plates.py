"""Names of the plates and which of them may dock: shared by the model builder and the physics.

A plate is ``(module id, face)`` with face 0 = plate A (towards the base)
and 1 = plate B. The candidates for docking are the free ends of the chains.
"""

from __future__ import annotations

import itertools

from physics.scenario import Scenario

Plate = tuple[int, int]          # (module id, face: 0 = A, 1 = B)


def plate_site(plate: Plate) -> str:
    return f"m{plate[0]}_plate_{'ab'[plate[1]]}"


def plate_body(plate: Plate) -> str:
    return f"m{plate[0]}_{'ab'[plate[1]]}"


def candidate_plates(scenario: Scenario) -> list[Plate]:
    """The free plates: each chain's first plate A and last plate B."""
    out: list[Plate] = []
    for chain in scenario.chains:
        segs = chain.segments
        for plate in ((segs[0].module_id, 0), (segs[-1].module_id, 1)):
            if plate not in out:
                out.append(plate)
    return out


def candidate_pairs(scenario: Scenario) -> list[tuple[Plate, Plate]]:
    """Every two free plates of different modules."""
    return [(a, b) for a, b in itertools.combinations(candidate_plates(scenario), 2)
            if a[0] != b[0]]


def bolted_pairs(scenario: Scenario) -> list[tuple[Plate, Plate, int]]:
    """Plates joined inside a chain: (plate B of a segment, plate A of the next, alpha / 90).

    Across a passive node the plates face the node's ports, which carry no
    IR parts, so those connections are not listed.
    """
    out = []
    for chain in scenario.chains:
        for prev, link in zip(chain.links, chain.links[1:]):
            if prev.kind == "segment" and link.kind == "segment":
                out.append(((prev.module_id, 1), (link.module_id, 0), link.alpha_deg // 90))
    return out
