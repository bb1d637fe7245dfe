"""A scenario's [task] table: what the robot is flashed to do, checked against its chains."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from bus.flash import DOCK_PHASES, DOCKING_KINDS, MEDIUM_METHODS, MODULE_LOSS, TASK_KINDS, Task
from physics.toml_table import TableReader

if TYPE_CHECKING:
    from physics.scenario import Chain

TASK_KEYS = {f for f in Task.__dataclass_fields__}
DEFAULT_TASK = Task()   # every default of [task], written once (bus/flash.py)


def _chain_tip(chains: list[Chain], module: int) -> bool:
    return any(c.links[-1].kind == "segment" and c.links[-1].module_id == module for c in chains)


def parse_task(path: str, table: dict[str, Any], ids: list[int], joint_limit: float,
                chains: list[Chain] | None = None) -> Task:
    r = TableReader(path, table, "task.", TASK_KEYS)
    kind = r.get("kind", str, DEFAULT_TASK.kind)
    if kind not in TASK_KINDS:
        raise r.error("kind", f"unknown task {kind!r}", f"use one of: {', '.join(TASK_KINDS)}")
    raw_targets = r.get("targets_deg", dict, {})
    targets: dict[int, float] = {}
    for key, value in raw_targets.items():
        if not key.isdigit() or int(key) not in ids:
            raise r.error(f"targets_deg.{key}", f"no segment has module id {key}",
                          f"use module ids of this robot: {', '.join(map(str, ids))}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise r.error(f"targets_deg.{key}", f"{value!r} is not a number",
                          "write the angle in degrees")
        if abs(value) > joint_limit:
            raise r.error(f"targets_deg.{key}", f"{value:g} exceeds the joint limit {joint_limit:g}",
                          "keep targets within joint_limit_deg")
        targets[int(key)] = float(value)
    moving, target = DEFAULT_TASK.moving, DEFAULT_TASK.target
    target_face = DEFAULT_TASK.target_face
    phases = DEFAULT_TASK.phases
    if kind in DOCKING_KINDS:
        target_face = r.get("target_face", int, DEFAULT_TASK.target_face)
        if target_face not in (0, 1):
            raise r.error("target_face", f"{target_face} is not a face",
                          "use 1 (plate B of a chain tip) or 0 (plate A of a cradled chain)")
        for name in ("moving", "target"):
            value = r.get(name, int, fix=f"name the module whose chain tip {name} docks")
            if name == "target" and target_face == 0:
                first = next((c for c in chains or [] if c.segments[0].module_id == value), None)
                if first is None or first.mount != "cradle":
                    raise r.error("target", f"plate A of module {value} is not free to dock on",
                                  "name the first segment of a chain with mount = \"cradle\" "
                                  "(a cradle leaves its plate A free)")
            elif value not in ids or not _chain_tip(chains or [], value):
                raise r.error(name, f"module {value} is not the last segment of a chain",
                              "name a module at a chain's free end (its plate B docks)")
        moving, target = int(table["moving"]), int(table["target"])
        if moving == target:
            raise r.error("target", "a chain tip cannot dock with itself", "name another module")
        phases = tuple(r.get("phases", list, list(DEFAULT_TASK.phases)))
        for ph in phases:
            if ph not in DOCK_PHASES:
                raise r.error("phases", f"unknown phase {ph!r}", f"use: {', '.join(DOCK_PHASES)}")
        want = list(DOCK_PHASES[:len(phases)])
        if list(phases) != want:
            raise r.error("phases", f"{list(phases)} is not a run of the docking phases in order",
                          f"list them in order from the first, e.g. {want}")
    method = r.get("medium_method", str, DEFAULT_TASK.medium_method)
    if method not in MEDIUM_METHODS:
        raise r.error("medium_method", f"unknown method {method!r}",
                      f"use one of: {', '.join(MEDIUM_METHODS)}")
    release = DEFAULT_TASK.release
    if "release" in table:
        raw = r.get("release", list)
        if (len(raw) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) for v in raw)
                or raw[0] not in ids or raw[1] not in (0, 1)):
            raise r.error("release", f"{raw!r} is not a plate of this robot",
                          "write [module id, face] with face 0 (plate A) or 1 (plate B)")
        release = (int(raw[0]), int(raw[1]))
        mounts = {(c.segments[0].module_id, 0) for c in chains or [] if c.mount == "latched"}
        if release not in {(moving, 1), (target, target_face)} | mounts:
            raise r.error("release", f"plate {list(release)} is neither a docking face nor the "
                          "first plate of a latched chain",
                          f"release [{moving}, 1] or [{target}, {target_face}] (undock), or set "
                          'mount = "latched" on the chain whose first plate should let go')
        if "release" not in phases:
            raise r.error("release", "a release is named but the phases stop before it",
                          'add "release" to phases')
    elif "release" in phases:
        raise r.error("phases", "the release phase needs a plate to release",
                      "add release = [module id, face]")
    cycles = DEFAULT_TASK.cycles
    if kind == "cycle":
        if list(phases) != list(DOCK_PHASES) or release != (moving, 1):
            raise r.error("kind", "a cycle docks, latches and undocks, round after round",
                          f"list every phase ({', '.join(DOCK_PHASES)}) and release = "
                          f"[{moving}, 1] (the moving face)")
        cycles = r.get("cycles", int, DEFAULT_TASK.cycles)
        if cycles < 0:
            raise r.error("cycles", f"{cycles} rounds", "write 0 (until the run ends) or more")
    elif "cycles" in table:
        raise r.error("cycles", f"a {kind} task has no rounds", 'use kind = "cycle" or leave it out')
    on_loss = r.get("on_module_loss", str, DEFAULT_TASK.on_module_loss)
    if on_loss not in MODULE_LOSS:
        raise r.error("on_module_loss", f"unknown policy {on_loss!r}",
                      f"use one of: {', '.join(MODULE_LOSS)}")
    return Task(kind=kind, targets_deg=targets, on_module_loss=on_loss, cycles=cycles, moving=moving,
                target=target, target_face=target_face, phases=phases, medium_method=method, release=release,
                allow_split=r.get("allow_split", bool, DEFAULT_TASK.allow_split),
                approach_gap_mm=r.number("approach_gap_mm", DEFAULT_TASK.approach_gap_mm)
                if "approach_gap_mm" in table else DEFAULT_TASK.approach_gap_mm,
                tolerance_deg=r.number("tolerance_deg", DEFAULT_TASK.tolerance_deg, positive=True),
                max_speed_deg_s=r.number("max_speed_deg_s", DEFAULT_TASK.max_speed_deg_s,
                                         positive=True))
