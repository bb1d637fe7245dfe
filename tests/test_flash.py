"""The flash image is typed, parsed once, and its task's defaults live in one place."""

from __future__ import annotations

import dataclasses
import json

import pytest

from bus.flash import DeclaredChain, DeclaredLink, ModuleConfig, Task
from deploy.flash import module_configs
from physics.scenario import load_scenario, parse_scenario
from tests.conftest import SCENARIOS


@pytest.mark.parametrize("name", ["g2_grow_arm", "g3_dock_3d", "loop_close"])
def test_a_flash_image_round_trips_through_json(name: str) -> None:
    for config in module_configs(load_scenario(SCENARIOS / f"{name}.toml")):
        back = ModuleConfig.from_json(config.to_json())
        assert back == config
        assert isinstance(back.firmware.task, Task)
        assert all(isinstance(c, DeclaredChain) for c in back.firmware.chains)


def test_the_scenarios_task_is_the_flashed_task_with_the_same_defaults() -> None:
    raw = {"robot": "r", "generation": "G2", "planar": True,
           "chain": [{"name": "a", "links": ["segment", "segment"]}],
           "task": {"targets_deg": {"2": 10}}}
    scenario = parse_scenario(raw)
    assert scenario.task == Task(targets_deg={2: 10.0})
    firmware = module_configs(scenario)[0].firmware
    assert firmware.task is scenario.task
    assert firmware.default_speed_rad_s == Task().max_speed_rad_s
    assert firmware.planar


def test_a_flash_image_written_before_issue_14_still_reads() -> None:
    """Logs recorded before the typed image keep their attachments readable (polybot rerun)."""
    config = module_configs(load_scenario(SCENARIOS / "g2_grow_arm.toml"))[0]
    raw = json.loads(config.to_json())
    fw = raw["firmware"]
    fw["task"]["planar"] = fw.pop("planar")
    fw["default_speed_rad_s"] = 0.7853981633974483
    fw["task"]["targets_deg"] = {}
    for chain in fw["chains"]:
        chain["links"] = [[link["kind"], link["module_id"], link["alpha_deg"]]
                          for link in chain["links"]]
    old = ModuleConfig.from_json(json.dumps(raw))
    assert old.firmware == dataclasses.replace(config.firmware)
    assert old.firmware.chains[0].links[0] == DeclaredLink("segment", 1, 0)
