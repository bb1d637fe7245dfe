"""No module or coordinator code reads ground truth (brief, section 2).

On hardware there is no ground truth, so a controller that peeks could not
move there. Two proofs: the code under modules/ and coordinator/ imports
nothing of the simulated world and never names the truth topic; and in a
real run, no module's node subscribes to anything a truth key matches.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from bus.backends.local import LocalTransport
from bus.catalogue import TRUTH
from bus.transport import keyexpr_matches
from deploy.local_run import run_local
from physics.scenario import load_scenario
from tests.conftest import ROOT, SCENARIOS

ROBOT_SIDE = ("modules", "coordinator")
# The simulated world and its state. physics.optics is allowed: its nominal
# model is the parts' datasheet, which real firmware has too.
WORLD = ("physics.server", "physics.light", "physics.connectors", "physics.model",
         "physics.variation", "physics.latch", "physics.weld", "physics.scenario",
         "physics.process", "physics.plates", "deploy", "mujoco")


def robot_side_files() -> list[Path]:
    return sorted(p for d in ROBOT_SIDE for p in (ROOT / d).rglob("*.py"))


@pytest.mark.parametrize("path", robot_side_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_robot_side_code_imports_nothing_of_the_world(path: Path) -> None:
    tree = ast.parse(path.read_text(), str(path))
    imported = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.append(node.module)
    bad = [m for m in imported if any(m == w or m.startswith(w + ".") for w in WORLD)]
    # The process entry point may use the launcher's shared child helpers.
    if path.name == "process.py":
        bad = [m for m in bad if m != "deploy.child"]
    assert not bad, f"{path.relative_to(ROOT)} imports {bad}"
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    names |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    assert "TRUTH" not in names, f"{path.relative_to(ROOT)} names the truth topic"


def test_no_module_subscribes_to_ground_truth_in_a_run(tmp_path: Path,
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
    scenario = load_scenario(SCENARIOS / "g2_grow_arm.toml")
    result = run_local(scenario, "lockstep", tmp_path / "run")
    assert result.summary["success"]
    robot_side = [(k, c) for k, c in subscriptions if c]
    assert len(robot_side) >= 5 * len(scenario.module_ids), "the audit saw the modules subscribe"
    truth_key = TRUTH.key(scenario.robot)
    peeking = [(k, c) for k, c in robot_side if keyexpr_matches(k, truth_key)]
    assert not peeking, f"robot-side subscriptions that see ground truth: {peeking}"
    # and the evaluation side does read it (the audit can tell the two apart)
    assert any(keyexpr_matches(k, truth_key) for k, c in subscriptions if not c)
