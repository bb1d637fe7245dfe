"""The world's face-to-face IR messages (physics/connectors.py ``ConnectorBank.deliver``)."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from bus.proto import polybot_pb2 as pb
from physics.connectors import ConnectorBank
from physics.model import build_model
from physics.parts.ir_model import PlateOptics
from physics.scenario import parse_scenario
from tests.conftest import PERFECT


def _bank(optics_of: dict) -> ConnectorBank:
    """Two bolted G3 segments (module 1's plate B on module 2's plate A) at rest."""
    sc = parse_scenario({"robot": "pair", "generation": "G3", "planar": True, "seed": 1,
                         "errors": PERFECT, "chain": [{"name": "arm", "links": ["segment"] * 2}]})
    built = build_model(sc)
    data = mujoco.MjData(built.model)
    mujoco.mj_forward(built.model, data)
    nominal = PlateOptics.nominal("G3")
    optics = {(m, f): optics_of.get((m, f), nominal) for m in sc.module_ids for f in (0, 1)}
    return ConnectorBank(sc, built.model, data, built.index, optics)


def _hello(face: int) -> list[pb.IrMessage]:
    return [pb.IrMessage(face=face, payload=b"\x01\x02\x03\x04")]


def test_a_bolted_neighbour_hears_a_message_on_the_detector_its_emitter_lights() -> None:
    heard = _bank({}).deliver(1, _hello(1))
    assert [(m.face, len(m.payload)) for m in heard[2]] == [(0, 4)]


def test_a_message_whose_light_reaches_no_detector_is_not_heard() -> None:
    """An emitter beyond its neighbour's detectors lights none of them: no message, rather
    than one read off the argmax of four zeros (detector 0, a wrong orientation)."""
    nominal = PlateOptics.nominal("G3")
    proud = nominal.emitter_positions.copy()
    proud[0, 0] = 0.001            # 1 mm out of its plate, past the bolted plate's detectors
    bank = _bank({(1, 1): dataclasses.replace(nominal, emitter_positions=proud)})
    assert bank.deliver(1, _hello(1)) == {}
