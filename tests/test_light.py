"""The physics server's light field: plate poses, clocks, occlusion, ambient and ADC."""

from __future__ import annotations

import uuid

import numpy as np
import pytest

from bus.node import Node
from bus.transport import open_transport
from physics.scenario import parse_scenario
from physics.server import PhysicsServer


def facing(gap_mm: float, blocker: bool = False):
    chains = [
        {"name": "a", "links": ["segment"], "base_position_mm": [0, 0, 0]},
        {"name": "b", "links": ["segment"], "base_position_mm": [100 + gap_mm, 0, 0],
         "base_rpy_deg": [0, 0, 180]},
    ]
    if blocker:  # a segment standing across the gap, its body between the plates
        chains.append({"name": "wall", "links": ["segment"],
                       "base_position_mm": [50 + gap_mm / 2, -25, 0], "base_rpy_deg": [0, 0, 90]})
    return parse_scenario({"robot": "light", "generation": "G3", "planar": True, "seed": 2,
                           "chain": chains})


@pytest.fixture
def server_for():
    nodes = []

    def make(sc) -> PhysicsServer:
        node = Node(open_transport("local", channel=uuid.uuid4().hex), sc.robot, 0)
        nodes.append(node)
        return PhysicsServer(node, sc, "lockstep")

    yield make
    for n in nodes:
        n.close()


def test_facing_plates_see_each_other_and_a_body_between_them_blocks_the_light(server_for) -> None:
    clear = server_for(facing(60)).light.matrix((1, 1), (2, 1))
    blocked = server_for(facing(60, blocker=True)).light.matrix((1, 1), (2, 1))
    assert clear.max() > 20
    assert blocked.max() == 0.0


def test_plates_facing_away_or_out_of_range_see_nothing(server_for) -> None:
    light = server_for(facing(30)).light
    assert light.matrix((1, 0), (2, 1)).max() == 0.0      # plate A faces the frame, not b
    far = server_for(facing(400)).light
    assert far.matrix((1, 1), (2, 1)).max() == 0.0


def test_a_sample_reads_the_pulse_lit_at_its_instant_on_either_clock(server_for) -> None:
    server = server_for(facing(30))
    light = server.light
    hw1, hw2 = server.hardware[1], server.hardware[2]

    def local_ns(hw, sim_s: float) -> int:
        return int(round((hw.clock_offset_s + (1 + hw.clock_drift_ppm * 1e-6) * sim_s) * 1e9))

    light.begin_tick(0.0)
    # module 1 lights emitter 0 from 5 to 6 ms sim time, on its own clock
    # (face, emitter, on, off)
    light.add_pulses(1, [(1, 0, local_ns(hw1, 0.005), local_ns(hw1, 0.006))])
    best = int(np.argmax(light.matrix((1, 1), (2, 1))[0]))
    ids, counts = light.sample(2, [          # (id, face, detector, at)
        (1, 1, best, local_ns(hw2, 0.0055)),
        (2, 1, best, local_ns(hw2, 0.0065)),
    ])
    reads = list(zip(ids, counts))
    assert ids == [1, 2]
    lit, dark = dict(reads)[1], dict(reads)[2]
    assert lit - dark > 100, "the lit sample sees the pulse, the later one only ambient"
    assert 20 < dark < 200, "ambient light is there, in ADC counts"
    assert all(0 <= counts <= 1023 for _, counts in reads)
