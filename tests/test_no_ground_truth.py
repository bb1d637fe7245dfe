"""No module or coordinator code reads ground truth (brief, section 2).

On hardware there is no ground truth, so a controller that peeks could not
move there. Three proofs:

* the import audit: code under modules/ and coordinator/ imports nothing of
  ``physics`` but the parts' datasheet (``physics.parts``: geometry, the
  generations' datasheets, the nominal IR model),
  nothing of ``deploy`` and not MuJoCo, however it imports (``import x.y``,
  ``from x import y``, relative imports, ``importlib``), and never names the
  truth topic;
* the flash audit: a module's flash image holds nothing of the trial (no
  frame error, no jitter, no hardware draw, no true clock parameter);
* the runtime audit: in real runs (G2 and G3), no module's node subscribes to
  anything a truth key matches.
"""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from bus.backends.local import LocalTransport
from bus.catalogue import TRUTH
from bus.transport import keyexpr_matches
from deploy.flash import module_configs
from deploy.local_run import run_local
from physics.scenario import load_scenario
from physics.trial import trial_scenario
from tests.conftest import ROOT, SCENARIOS

ROBOT_SIDE = ("modules", "coordinator")
# The parts' datasheet, which real firmware has too: geometry, datasheets, the nominal IR model.
DATASHEET = ("physics.parts",)
FORBIDDEN_ROOTS = ("physics", "deploy", "mujoco")
IMPORT_FUNCTIONS = ("import_module", "__import__")


def robot_side_files() -> list[Path]:
    return sorted(p for d in ROBOT_SIDE for p in (ROOT / d).rglob("*.py"))


def _package_of(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1]) if parts[-1] != "__init__" else ".".join(parts[:-1])


def imported_modules(source: str, package: str) -> list[str]:
    """Every module a source may load, fully qualified: ``from a import b`` gives ``a.b``
    (b may be a submodule or a name inside ``a``: either way it comes from ``a.b``'s
    prefix), relative imports resolved against ``package``, and string literals
    passed to ``importlib.import_module`` / ``__import__``."""
    tree = ast.parse(source)
    out: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parent, base] if base else parent)
            out += [f"{base}.{a.name}" if a.name != "*" else base for a in node.names]
        elif isinstance(node, ast.Call):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            if name in IMPORT_FUNCTIONS and node.args and isinstance(node.args[0], ast.Constant) \
                    and isinstance(node.args[0].value, str):
                out.append(node.args[0].value)
    return out


def world_imports(source: str, package: str) -> list[str]:
    """The imports of ``source`` that reach the simulated world or the operator's side."""
    bad = []
    for name in imported_modules(source, package):
        root = name.split(".")[0]
        if root not in FORBIDDEN_ROOTS:
            continue
        if any(name == d or name.startswith(d + ".") for d in DATASHEET):
            continue
        bad.append(name)
    return bad


@pytest.mark.parametrize("path", robot_side_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_robot_side_code_imports_nothing_of_the_world(path: Path) -> None:
    source = path.read_text()
    bad = world_imports(source, _package_of(path))
    assert not bad, f"{path.relative_to(ROOT)} imports {bad}"
    tree = ast.parse(source)
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    names |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    assert "TRUTH" not in names, f"{path.relative_to(ROOT)} names the truth topic"


@pytest.mark.parametrize("source", [
    "from physics import server",
    "from physics import optics, trial",
    "from physics import optics",
    "import physics.optics",
    "from physics.optics import sample_plate",
    "from physics import parts, trial",
    "import physics.partsx",
    "import physics.trial",
    "import physics.latch as latch",
    "from physics.scenario import load_scenario",
    "from deploy import flash",
    "import deploy.cli",
    "import mujoco",
    "import importlib\nimportlib.import_module('physics.server')",
    "__import__('physics.trial')",
    "from importlib import import_module\nimport_module('deploy.flash')",
    "from ..physics import server",
    "import physics",
])
def test_the_import_audit_catches_every_way_in(source: str) -> None:
    assert world_imports(source, "coordinator"), f"the audit let through: {source!r}"


@pytest.mark.parametrize("source", [
    "from physics.parts import geometry",
    "from physics.parts.mating import aligned_offset",
    "import physics.parts.ir_model",
    "from physics.parts.datasheet import datasheet as sheet",
    "from bus.catalogue import JOINT_STATE",
    "from . import medium_range",
])
def test_the_import_audit_allows_the_datasheet_and_the_robot_bus(source: str) -> None:
    assert not world_imports(source, "coordinator")


def _keys(value: object) -> set[str]:
    if isinstance(value, dict):
        return set(value) | {k for v in value.values() for k in _keys(v)}
    if isinstance(value, list):
        return {k for v in value for k in _keys(v)}
    return set()


@pytest.mark.parametrize("name", ["g2_grow_arm", "g3_dock_3d"])
def test_a_flash_image_holds_nothing_of_the_trial(name: str) -> None:
    """Every trial flashes the images of the declared scenario: no frame error, no
    jitter, no hardware draw, no true clock parameter reaches firmware."""
    base = load_scenario(SCENARIOS / f"{name}.toml")
    declared = [c.to_json() for c in module_configs(base)]
    for index in range(3):
        trial = trial_scenario(base, index, "tuning")
        assert trial.seed != base.seed
        assert [c.to_json() for c in module_configs(trial)] == declared
    keys = {k.lower() for text in declared for k in _keys(json.loads(text))}
    leaks = {k for k in keys if any(w in k for w in ("clock", "drift", "error", "jitter",
                                                     "bias", "backlash", "seed", "hardware"))}
    assert not leaks, f"flash image keys that describe the true hardware: {leaks}"


@pytest.mark.parametrize("name", ["g2_grow_arm", "g3_dock_7_1"])
def test_no_module_subscribes_to_ground_truth_in_a_run(name: str, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    subscriptions: list[tuple[str, str]] = []
    original = LocalTransport.subscribe

    def audited(self, keyexpr, callback):
        import inspect

        caller = next((f.filename for f in inspect.stack()[1:]
                       if "/modules/" in f.filename or "/coordinator/" in f.filename), "")
        subscriptions.append((keyexpr, caller))
        return original(self, keyexpr, callback)

    monkeypatch.setattr(LocalTransport, "subscribe", audited)
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    run_local(scenario, "lockstep", tmp_path / "run")
    robot_side = [(k, c) for k, c in subscriptions if c]
    assert len(robot_side) >= 5 * len(scenario.module_ids), "the audit saw the modules subscribe"
    truth_key = TRUTH.key(scenario.robot)
    peeking = [(k, c) for k, c in robot_side if keyexpr_matches(k, truth_key)]
    assert not peeking, f"robot-side subscriptions that see ground truth: {peeking}"
    # and the evaluation side does read it (the audit can tell the two apart)
    assert any(keyexpr_matches(k, truth_key) for k, c in subscriptions if not c)
    if scenario.generation.name == "G3":    # face contacts and IR ran on the robot side too
        assert any("contact" in k for k, c in robot_side) and any("/ir/" in k for k, c in robot_side)
