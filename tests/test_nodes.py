"""Long range on 3-D chains with passive nodes, and goals it must refuse before moving.

The nodes defect (issue 14): a 3-D G3 chain of six segments and two passive
nodes, default encoder bias. The target is where the chain's tip was at
some angles, 30 mm out; the biased start moved the target face by a few
tenths of a degree, and Newton's method then stopped 0.02 mm and 0.07° short
of the exact 6-D pose. Long range took that as "no solution" and never moved:
it ended 149 mm from its goal.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bus.proto import polybot_pb2 as pb
from coordinator.kinematics import DHChain, IKOptions
from coordinator.kinematics import feasibility as fz
from deploy.local_run import run_local
from physics.bounds import long_range_bound
from physics.parts.datasheet import datasheet
from physics.parts.geometry import transform
from physics.scenario import parse_scenario

G3 = datasheet("G3")
BODY = fz.body_of(G3.length, G3.width, G3.height, G3.mass, G3.torque_limit, 1.0)
ONLY_FIRST = IKOptions(restarts=0)      # no other branches: the first solution's verdict

# Found by the random-layout hunt (its seed 4): fails on the code before the fix.
NODES_3D: dict[str, Any] = {
    "robot": "nodes", "generation": "G3", "planar": False, "seed": 4,
    "time": {"max_duration_s": 15, "settle_s": 0.3},
    "chain": [{"name": "arm", "base_rpy_deg": [0, -90, 0],
               "links": ["segment"] * 5 + ["node", "node", "segment"],
               "alpha_deg": [180, 270, 270, 270, 0, 90, 180]},
              {"name": "wall",
               "base_position_mm": [183.63132207806626, -132.28328580927035, 376.1438220998019],
               "base_rpy_deg": [124.0614327180705, 33.98007167729137, 134.9242321278254],
               "links": ["segment"]}],
    "task": {"kind": "dock", "moving": 6, "target": 7, "phases": ["long_range"],
             "max_speed_deg_s": 30}}


def _run(raw: dict[str, Any], out: Path) -> dict[str, Any]:
    return run_local(parse_scenario(raw), "lockstep", out, record=False).summary


def test_long_range_of_a_3d_chain_with_two_nodes_ends_in_the_acquisition_region(
        tmp_path: Path) -> None:
    summary = _run(NODES_3D, tmp_path)
    phase = summary["phases"][0]
    assert phase["ok"], summary["failure"]
    assert long_range_bound("G3").beyond(phase["end_error"]) == []


def test_a_target_out_of_reach_fails_before_anything_moves(tmp_path: Path) -> None:
    raw = copy.deepcopy(NODES_3D)
    raw["chain"][1]["base_position_mm"] = [0.0, 0.0, 900.0]
    summary = _run(raw, tmp_path)
    phase = summary["phases"][0]
    assert phase["reason"] == "out_of_reach"
    assert phase["end_s"] == phase["start_s"]
    assert "reach 375 mm" in phase["failure"]     # 6 segments, 2 nodes: 7.5 L past the first hinge


def _planar(n: int, limit: float = math.pi / 2) -> DHChain:
    return DHChain.from_topology([("segment", i + 1, 0) for i in range(n)], G3.length,
                                 joint_limits=limit)


def test_reach_is_checked_first_with_its_figures() -> None:
    chain = _planar(3)
    goal = transform((0.5, 0.0, 0.0))
    verdict = fz.check(chain, goal, np.zeros(3), "planar", BODY, 1e-3, 0.02)
    assert verdict.reason == pb.REASON_OUT_OF_REACH
    assert verdict.value == pytest.approx(475.0)
    assert verdict.limit == pytest.approx(chain.reach * 1e3)


def test_a_goal_only_angles_past_the_limits_reach_names_the_joint_and_the_limit() -> None:
    free = _planar(3, None)
    goal = free.fk([1.2, 0.0, 0.0])          # the first joint 69 degrees round, limit 30
    verdict = fz.check(_planar(3, math.radians(30)), goal, np.zeros(3), "planar", BODY,
                       1e-3, 0.02)
    assert verdict.reason == pb.REASON_BEYOND_JOINT_LIMITS
    assert verdict.value == pytest.approx(math.degrees(1.2), abs=0.5)
    assert verdict.limit == pytest.approx(30.0)


def test_a_chain_folded_through_itself_has_negative_clearance() -> None:
    chain = _planar(8)
    assert fz.clearance(chain, np.zeros(8), BODY)[0] > 0.0
    # Four quarter turns the same way: the fifth segment comes back over the first.
    folded = np.radians([0, 90, 90, 90, 90, 0, 0, 0])
    depth, i, j = fz.clearance(chain, folded, BODY)
    assert depth < 0.0 and j - i >= 3


def test_a_way_through_the_robot_is_refused_and_a_branch_clear_of_it_taken() -> None:
    chain = _planar(8)
    folded = np.radians([0, 90, 90, 90, 90, 0, 0, 0])
    goal = chain.fk(folded)
    start = np.radians([0, 45, 45, 45, 45, 0, 0, 0])      # half folded, clear of itself
    assert fz.clearance(chain, start, BODY)[0] > 0.0
    first = fz.check(chain, goal, start, "planar", BODY, 1e-3, 0.02, ONLY_FIRST)
    assert first.reason == pb.REASON_SELF_COLLISION
    assert first.value == pytest.approx(2 * BODY.radius_m * 1e3)   # centre lines cross
    other = fz.check(chain, goal, start, "planar", BODY, 1e-3, 0.02)
    assert other.ok and other.alternative is not None
    assert fz.path_clearance(chain, start, other.alternative, BODY) >= 0.0


def test_a_pose_the_drives_cannot_hold_fails_with_the_load() -> None:
    # Eight segments straight out sideways, every hinge horizontal: the first one holds
    # all of them.
    chain = DHChain.from_topology([("segment", i + 1, 90 if i % 2 else 0) for i in range(8)],
                                  G3.length, transform((0, 0, 0), (math.pi / 2, 0, 0)))
    goal = chain.fk(np.full(8, 0.05))
    verdict = fz.check(chain, goal, np.zeros(8), "pose", BODY, 1e-3, 0.02, ONLY_FIRST)
    assert verdict.reason == pb.REASON_DRIVE_OVERLOAD
    half = G3.mass / 2 * 9.81
    # The middles of the 15 halves past the first hinge: L/4, 3L/4, ...
    lever = sum(G3.length * (k + 0.5) / 2 for k in range(15))
    assert verdict.value == pytest.approx(half * lever, rel=0.05)
    assert verdict.limit == pytest.approx(G3.torque_limit)


def test_a_goal_reached_within_the_tolerance_counts_as_reached() -> None:
    # Five joints for a 6-D pose: a goal turned 0.2 degrees off the reachable set.
    chain = DHChain.from_topology([("segment", 1, 0), ("segment", 2, 90), ("segment", 3, 270),
                                   ("node", None, 90), ("node", None, 180),
                                   ("segment", 4, 90), ("segment", 5, 90)],
                                  G3.length, transform((0, 0, 0), (0, -math.pi / 2, 0)))
    goal = chain.fk(np.radians([13, 17, -17, 18, -38])) @ transform((0, 0, 0),
                                                                    (math.radians(0.2), 0, 0))
    verdict = fz.check(chain, goal, np.zeros(5), "pose", BODY, 1e-3, math.radians(1.0))
    assert verdict.ok
    assert verdict.result is not None and not verdict.result.converged
    assert verdict.result.residual_translation < 1e-3
