"""Scenario loading: the shipped scenario works, bad ones fail in one line with the fix."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from bus.errors import ScenarioError
from physics.parts.datasheet import DATASHEETS
from physics.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "scenarios" / "g2_grow_arm.toml"

BASE = """\
robot = "testbot"
generation = "G2"
planar = true
seed = 3

[time]
control_period_ms = 20
physics_timestep_ms = 2

[[chain]]
name = "arm"
base_position_mm = [0, 0, 0]
links = ["segment", "node", "segment"]
alpha_deg = [0, 180]
joint_deg = [0, 10]

[[chain]]
name = "single"
base_position_mm = [300, 0, 0]
links = ["segment"]

[task]
targets_deg = { 1 = 10, 3 = -5 }
tolerance_deg = 1.0
"""


def _write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _variant(old: str, new: str) -> str:
    assert BASE.count(old) == 1, old
    return BASE.replace(old, new)


def _assert_one_line_error(err: ScenarioError, path: Path, key: str) -> None:
    message = str(err)
    assert "\n" not in message
    assert message.startswith(f"{path}: ")
    assert key in message
    assert err.key == key
    assert "fix:" in message
    assert err.fix and err.problem


# -------------------------------------------------------------------- good
def test_the_shipped_scenario_loads():
    s = load_scenario(SHIPPED)
    assert s.robot == "grow"
    assert s.generation is DATASHEETS["G2"]
    assert s.planar is True
    assert s.seed == 7
    assert [c.name for c in s.chains] == ["arm", "single"]
    assert s.module_ids == [1, 2, 3, 4, 5, 6, 7]
    assert s.time.control_period_ms == 20 and s.time.physics_timestep_ms == 2
    assert s.ticks_per_control == 10
    assert s.task.kind == "dock" and (s.task.moving, s.task.target) == (6, 7)
    assert s.task.phases[:2] == ("long_range", "medium_range")
    assert s.task.medium_method == "centering"
    assert s.chains[1].mount == "latched" and s.chains[0].mount == "bolted"
    assert s.chains[1].base_position == pytest.approx((0.25, 0.25, 0.0))
    assert s.chains[1].base_rpy_deg == (0.0, 0.0, -90.0)
    assert s.name == "g2_grow_arm"


def test_the_base_scenario_loads(tmp_path):
    s = load_scenario(_write(tmp_path, BASE, "good.toml"))
    assert s.module_ids == [1, 2, 3]
    arm = s.chains[0]
    assert [link.kind for link in arm.links] == ["segment", "node", "segment"]
    assert [link.module_id for link in arm.links] == [1, 0, 2]
    assert [link.alpha_deg for link in arm.links] == [0, 0, 180]
    assert [link.joint_deg for link in arm.segments] == [0.0, 10.0]
    assert s.chains[1].base_position == (0.3, 0.0, 0.0)
    assert s.task.targets_deg == {1: 10.0, 3: -5.0}
    assert s.joint_limit_deg == 90.0  # the default
    assert s.with_seed(11).seed == 11 and s.with_seed(None) is s


def test_explicit_module_ids(tmp_path):
    text = _variant('links = ["segment"]\n', 'links = ["segment"]\nmodule_ids = [42]\n')
    text = text.replace("3 = -5", "42 = -5")
    assert load_scenario(_write(tmp_path, text)).module_ids == [1, 2, 42]


# --------------------------------------------------------------------- bad
BAD = [
    ("unknown-link-type", 'links = ["segment", "node", "segment"]',
     'links = ["segment", "elbow", "segment"]', "chain[0].links", "'elbow'"),
    ("unknown-generation", 'generation = "G2"', 'generation = "G9"', "generation", "'G9'"),
    ("too-many-joint-angles", "joint_deg = [0, 10]", "joint_deg = [0, 10, 5]",
     "chain[0].joint_deg", "expected 2"),
    ("too-few-joint-angles", "joint_deg = [0, 10]", "joint_deg = [0]",
     "chain[0].joint_deg", "expected 2"),
    ("too-few-alphas", "alpha_deg = [0, 180]", "alpha_deg = [0]", "chain[0].alpha_deg",
     "expected 2"),
    ("too-many-alphas", "alpha_deg = [0, 180]", "alpha_deg = [0, 180, 0]",
     "chain[0].alpha_deg", "expected 2"),
    ("negative-control-period", "control_period_ms = 20", "control_period_ms = -5",
     "time.control_period_ms", "positive"),
    ("zero-physics-step", "physics_timestep_ms = 2", "physics_timestep_ms = 0",
     "time.physics_timestep_ms", "positive"),
    ("zero-duration", "physics_timestep_ms = 2", "physics_timestep_ms = 2\nmax_duration_s = 0",
     "time.max_duration_s", "positive"),
    ("negative-settle", "physics_timestep_ms = 2", "physics_timestep_ms = 2\nsettle_s = -1",
     "time.settle_s", "positive"),
    ("negative-joint-limit", "seed = 3", "seed = 3\njoint_limit_deg = -10",
     "joint_limit_deg", "positive"),
    ("zero-tolerance", "tolerance_deg = 1.0", "tolerance_deg = 0", "task.tolerance_deg",
     "positive"),
    ("negative-speed", "tolerance_deg = 1.0", "tolerance_deg = 1.0\nmax_speed_deg_s = -30",
     "task.max_speed_deg_s", "positive"),
    ("period-not-a-multiple", "control_period_ms = 20", "control_period_ms = 5",
     "time.control_period_ms", "multiple"),
    ("unknown-top-level-key", "seed = 3", 'seed = 3\ncolour = "red"', "colour", "unknown key"),
    ("unknown-chain-key", 'name = "arm"', 'name = "arm"\ncolour = "red"', "chain[0].colour",
     "unknown key"),
    ("unknown-time-key", "physics_timestep_ms = 2", "physics_timestep_ms = 2\ntick_ms = 1",
     "time.tick_ms", "unknown key"),
    ("unknown-task-key", "tolerance_deg = 1.0", "tolerance_deg = 1.0\nspeed = 1",
     "task.speed", "unknown key"),
    ("overlapping-bases", "base_position_mm = [300, 0, 0]", "base_position_mm = [30, 20, 0]",
     "chain[1].base_position_mm", "overlap"),
    ("same-base", "base_position_mm = [300, 0, 0]", "base_position_mm = [0, 0, 0]",
     "chain[1].base_position_mm", "overlap"),
    ("duplicate-module-ids", 'links = ["segment"]\n', 'links = ["segment"]\nmodule_ids = [2]\n',
     "chain[1].module_ids", "module id 2"),
    ("alpha-90-on-planar", "alpha_deg = [0, 180]", "alpha_deg = [0, 90]", "chain[0].alpha_deg",
     "planar"),
    ("alpha-not-a-mating-angle", "alpha_deg = [0, 180]", "alpha_deg = [0, 45]",
     "chain[0].alpha_deg", "45"),
    ("target-for-missing-module", "3 = -5", "9 = -5", "task.targets_deg.9", "module id 9"),
    ("target-beyond-limit", "3 = -5", "3 = -95", "task.targets_deg.3", "joint limit"),
    ("initial-angle-beyond-limit", "joint_deg = [0, 10]", "joint_deg = [0, 100]",
     "chain[0].joint_deg", "joint limit"),
    ("wrong-type", "planar = true", 'planar = "yes"', "planar", "expected bool"),
    ("bad-robot-name", 'robot = "testbot"', 'robot = "Test Bot"', "robot", "robot name"),
    ("negative-seed", "seed = 3", "seed = -1", "seed", "negative"),
    ("chain-starts-with-node", 'links = ["segment"]\n', 'links = ["node", "segment"]\n',
     "chain[1].links", "start with a segment"),
    ("module-id-out-of-range", 'links = ["segment"]\n',
     'links = ["segment"]\nmodule_ids = [251]\n', "chain[1].module_ids", "1 to 250"),
    ("tilted-planar-base", "base_position_mm = [300, 0, 0]",
     "base_position_mm = [300, 0, 0]\nbase_rpy_deg = [0, 30, 0]", "chain[1].base_rpy_deg",
     "planar"),
    ("unknown-task-kind", "tolerance_deg = 1.0", 'tolerance_deg = 1.0\nkind = "dance"',
     "task.kind", "'dance'"),
]


@pytest.mark.parametrize(("old", "new", "key", "problem"), [b[1:] for b in BAD],
                         ids=[b[0] for b in BAD])
def test_bad_scenario_names_file_key_and_fix(tmp_path, old, new, key, problem):
    path = _write(tmp_path, _variant(old, new))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    _assert_one_line_error(info.value, path, key)
    assert problem in info.value.problem


def test_no_chain_at_all(tmp_path):
    path = _write(tmp_path, 'robot = "testbot"\ngeneration = "G2"\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    _assert_one_line_error(info.value, path, "chain")
    assert "[[chain]]" in info.value.fix


def test_invalid_toml_syntax(tmp_path):
    path = _write(tmp_path, _variant('robot = "testbot"', 'robot = "testbot'))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    _assert_one_line_error(info.value, path, "(syntax)")
    assert "line 1" in str(info.value)


def test_missing_file(tmp_path):
    path = tmp_path / "nowhere.toml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    _assert_one_line_error(info.value, path, "(file)")
    assert "no such file" in info.value.problem
def test_a_directory_is_not_a_scenario(tmp_path):
    with pytest.raises(ScenarioError) as info:
        load_scenario(tmp_path)
    _assert_one_line_error(info.value, tmp_path, "(file)")
def test_a_binary_file_is_not_a_scenario(tmp_path):
    path = tmp_path / "binary.toml"
    path.write_bytes(b'robot = "\xff\xfe"\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(path) in str(info.value) and "fix:" in str(info.value)
@pytest.mark.parametrize("value", ["nan", "inf"])
def test_a_non_finite_base_position_is_refused(tmp_path, value):
    path = _write(tmp_path, _variant("base_position_mm = [300, 0, 0]",
                                     f"base_position_mm = [{value}, 0, 0]"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    _assert_one_line_error(info.value, path, "chain[1].base_position_mm")


def test_parse_scenario_without_a_file_names_the_placeholder():
    with pytest.raises(ScenarioError, match=r"^<scenario>: generation: .*fix:"):
        parse_scenario({"robot": "x", "generation": "G7", "chain": []})


def test_an_unknown_top_level_key_is_reported_before_problems_inside_tables(tmp_path):
    text = _variant("seed = 3", 'seed = 3\ncolour = "red"').replace(
        "control_period_ms = 20", "control_period_ms = -5")
    with pytest.raises(ScenarioError) as info:
        load_scenario(_write(tmp_path, text))
    assert info.value.key == "colour"


# ---------------------------------------------------------------------- CLI
def test_cli_reports_a_bad_scenario_in_one_line_with_status_2(tmp_path):
    path = _write(tmp_path, _variant("control_period_ms = 20", "control_period_ms = -5"))
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "run", str(path), "--transport", "local",
         "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    assert str(path) in lines[0]
    assert "time.control_period_ms" in lines[0] and "fix:" in lines[0]
    assert not out.exists()  # nothing was started


def _dock_task(**task):
    return {"robot": "r", "generation": "G3", "planar": True,
            "chain": [{"name": "a", "links": ["segment", "segment"]},
                      {"name": "b", "links": ["segment"], "base_position_mm": [200, 100, 0],
                       "mount": "latched"}],
            "task": {"kind": "dock", "moving": 2, "target": 3, **task}}


@pytest.mark.parametrize("task,words", [
    ({"phases": ["long_range", "short_range"]}, "in order"),
    ({"phases": ["long_range", "medium_range", "short_range", "latch", "release"]},
     "needs a plate"),
    ({"phases": ["long_range"], "release": [3, 0]}, "stop before it"),
    ({"phases": ["long_range", "medium_range", "short_range", "latch", "release"],
      "release": [1, 0]}, "neither a docking face"),
    ({"medium_method": "guess"}, "unknown method"),
    ({"target": 1, "target_face": 0}, "not free to dock on"),
    ({"target_face": 2}, "is not a face"),
])
def test_dock_task_errors_name_the_fix(task, words):
    with pytest.raises(ScenarioError, match=words):
        parse_scenario(_dock_task(**task))


def test_a_release_from_a_latched_mount_parses():
    s = parse_scenario(_dock_task(phases=["long_range", "medium_range", "short_range", "latch",
                                          "release"], release=[3, 0]))
    assert s.task.release == (3, 0) and s.chains[1].mount == "latched"
    bad = _dock_task()
    bad["chain"][1]["mount"] = "glued"
    with pytest.raises(ScenarioError, match="unknown mount"):
        parse_scenario(bad)


def test_a_loop_docks_on_the_plate_a_of_a_cradled_chain():
    loop = {"robot": "r", "generation": "G3", "planar": True,
            "chain": [{"name": "snake", "links": ["segment"] * 6, "mount": "cradle"}],
            "task": {"kind": "dock", "moving": 6, "target": 1, "target_face": 0}}
    s = parse_scenario(loop)
    assert s.task.docking_faces == ((6, 1), (1, 0)) and s.chains[0].mount == "cradle"


def test_a_frame_error_moves_the_frame_but_not_what_the_robot_is_told():
    from deploy.flash import module_configs
    from physics.model import frame_pose

    raw = _dock_task()
    raw["chain"][1].update(frame_error_mm=[3, -4, 0], frame_error_deg=[0, 0, 90])
    s = parse_scenario(raw)
    position, quat = frame_pose(s.chains[1])
    assert position == pytest.approx([0.203, 0.096, 0.0])
    assert quat == pytest.approx([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)])
    flashed = module_configs(s)[0].firmware.chains[1]
    assert flashed.base_position_m == pytest.approx((0.2, 0.1, 0.0))
    assert flashed.base_rpy_deg == (0, 0, 0)
    raw["chain"][1]["frame_error_deg"] = [4, 0, 0]
    with pytest.raises(ScenarioError, match="only be off in x, y and yaw"):
        parse_scenario(raw)
