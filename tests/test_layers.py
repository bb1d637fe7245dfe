"""Imports point one way and make no cycle (docs/architecture.md, "Layout after issue 14").

physics.parts <- bus <- coordinator <- modules <- deploy, and the world
(physics but physics.parts) builds on bus and physics.parts only. Checked on
every source file's syntax tree, however it imports (the ground-truth audit's
parser: ``import x.y``, ``from x import y``, relative, ``importlib``).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import ROOT
from tests.test_no_ground_truth import _package_of, imported_modules

PACKAGES = ("bus", "physics", "modules", "coordinator", "deploy")

# What each layer may import of the project (besides itself).
ALLOWED: dict[str, set[str]] = {
    "physics.parts": set(),
    "bus": {"physics.parts"},
    "coordinator": {"bus", "physics.parts"},
    "modules": {"bus", "physics.parts", "coordinator"},
    "physics": {"bus", "physics.parts"},
    "deploy": {"bus", "physics.parts", "physics", "coordinator", "modules"},
}


def layer_of(module: str) -> str | None:
    """The layer a dotted module name belongs to (None: not the project's)."""
    if module == "physics.parts" or module.startswith("physics.parts."):
        return "physics.parts"
    root = module.split(".")[0]
    return root if root in PACKAGES else None


def source_files() -> list[Path]:
    return sorted(p for d in PACKAGES for p in (ROOT / d).rglob("*.py"))


def upward_imports(source: str, package: str) -> list[str]:
    """The project imports of ``source`` (in ``package``) that its layer may not make."""
    own = layer_of(package)
    assert own is not None
    bad = []
    for name in imported_modules(source, package):
        layer = layer_of(name)
        if layer is not None and layer != own and layer not in ALLOWED[own]:
            bad.append(name)
    return bad


@pytest.mark.parametrize("path", source_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_point_one_way(path: Path) -> None:
    bad = upward_imports(path.read_text(), _package_of(path))
    assert not bad, f"{path.relative_to(ROOT)} ({layer_of(_package_of(path))}) imports {bad}"


def test_the_allowed_imports_make_no_cycle() -> None:
    seen: dict[str, int] = {}

    def visit(layer: str, path: tuple[str, ...]) -> None:
        assert layer not in path, f"import cycle: {' -> '.join(path + (layer,))}"
        for up in ALLOWED[layer]:
            visit(up, path + (layer,))
        seen[layer] = 1

    for layer in ALLOWED:
        visit(layer, ())
    assert set(seen) == set(ALLOWED)


@pytest.mark.parametrize("package, source", [
    ("coordinator", "from modules.firmware import SegmentFirmware"),
    ("coordinator", "import modules.runtime"),
    ("coordinator", "from physics import optics"),
    ("bus", "from coordinator.debug import DebugChannel"),
    ("bus", "from physics.scenario import Scenario"),
    ("bus", "from deploy import flash"),
    ("bus.can", "from ...modules import firmware"),
    ("physics", "from coordinator.kinematics import DHChain"),
    ("physics", "import modules.hardware"),
    ("physics.parts", "from physics import optics"),
    ("physics.parts", "from bus.catalogue import TRUTH"),
    ("modules", "from deploy.flash import module_configs"),
    ("modules", "import importlib\nimportlib.import_module('deploy.cli')"),
])
def test_the_check_catches_an_upward_import(package: str, source: str) -> None:
    assert upward_imports(source, package), f"let through in {package}: {source!r}"


@pytest.mark.parametrize("package, source", [
    ("coordinator", "from bus.port import RobotBusPort"),
    ("coordinator", "from physics.parts.mating import mated_pose"),
    ("modules", "from coordinator.role import CoordinatorRole"),
    ("physics", "from physics.parts.geometry import rot_x"),
    ("deploy", "from modules.runtime import ModuleRuntime"),
])
def test_the_check_allows_downward_imports(package: str, source: str) -> None:
    assert not upward_imports(source, package)
