"""Scenario files (TOML): the robot, its chains, time settings and task.

Loading is strict: an unknown key, a wrong type or an inconsistent layout
raises :class:`~bus.errors.ScenarioError` naming the file, the key and the
fix. The format is documented in docs/scenarios.md.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from bus.catalogue import ROBOT_NAME
from bus.errors import ScenarioError
from bus.flash import Task
from physics.parts.datasheet import DATASHEETS, Datasheet
from physics.scenario_task import parse_task
from physics.toml_table import TableReader


LINK_KINDS = ("segment", "node")
ALPHAS = (0, 90, 180, 270)


@dataclass(frozen=True)
class Link:
    """One element of a chain: a segment (a module with a joint) or a passive node."""

    kind: str
    module_id: int        # 0 for a passive node
    alpha_deg: int        # DH twist of the connection to the previous link (0 for the first)
    joint_deg: float      # initial joint angle (segments only)


@dataclass(frozen=True)
class Chain:
    name: str
    base_position: tuple[float, float, float]   # metres: where the first plate sits
    base_rpy_deg: tuple[float, float, float]    # orientation of the chain's x axis
    links: tuple[Link, ...]
    # "bolted": the first plate is fixed to the frame. "latched": held by the
    # first segment's own latch, which can open and let the chain go (the
    # paper's Fig. 7, where a segment releases from its frame).
    mount: str = "bolted"
    # Where the frame really is, against the declared base (metres, degrees,
    # in the declared base's axes): the modules are flashed the declared
    # pose, so the robot must find the difference with its sensors.
    frame_error_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame_error_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def segments(self) -> list[Link]:
        return [link for link in self.links if link.kind == "segment"]


@dataclass(frozen=True)
class TimeSettings:
    control_period_ms: float = 20.0   # one module firmware tick, one lockstep barrier
    physics_timestep_ms: float = 2.0  # MuJoCo step; control_period is a multiple of it
    max_duration_s: float = 60.0      # hard cap on simulated time
    settle_s: float = 0.5             # simulated time kept after the mission ends
    truth_period_ms: float = 100.0    # ground-truth snapshots (always at start and end)


@dataclass(frozen=True)
class ErrorSettings:
    """How far the emulated hardware departs from nominal; per-part values are seeded draws.

    The paper names the sources ("inaccuracies in angle measurement ... and
    mechanical slop at the interface plates", section III) but gives no
    figures: the defaults are assumed, chosen so that a 24-segment planar
    chain's end error stays inside the medium phase's 30 mm acquisition
    region, as the paper reports.
    """

    encoder_bias_deg: float = 0.2     # std of each joint's calibration bias
    backlash_deg: float = 0.3         # total gearbox play of each joint
    slop_deg: float = 0.15            # std of each connection's misalignment (roll, pitch, yaw)
    slop_mm: float = 0.1              # std of each connection's offset
    clock_drift_ppm: float = 50.0     # local oscillators drift uniformly within +- this
    clock_offset_s: float = 1.0       # power-up skew, uniform in [0, this)
    ir_variation: float = 1.0         # scale of IR part-to-part variation (1 = default)


@dataclass(frozen=True)
class EvalSettings:
    """How ``polybot eval`` varies a scenario from trial to trial (uniform, +- these).

    Every trial also draws its own hardware (encoder bias, backlash, slop,
    clocks, IR parts) from ``[errors]`` with its own seed. The defaults are
    assumed: a few degrees of starting pose and a few millimetres and degrees
    of where the other chains' frames really are (the robot is always told
    the declared pose).
    """

    joint_jitter_deg: float = 3.0     # each segment's initial angle
    frame_jitter_mm: float = 3.0      # the other chains' frames: x, y (and z unless planar)
    frame_jitter_deg: float = 2.0     # ... yaw (and roll, pitch unless planar)


@dataclass(frozen=True)
class Scenario:
    path: str
    robot: str
    generation: Datasheet
    planar: bool
    seed: int
    description: str
    joint_limit_deg: float
    chains: tuple[Chain, ...]
    time: TimeSettings
    task: Task
    errors: ErrorSettings = ErrorSettings()
    evaluation: EvalSettings = EvalSettings()
    # (base seed, index, seed stream) when this is a trial of ``polybot eval`` (physics/trial.py).
    trial: tuple[int, int, str] | None = None

    @property
    def module_ids(self) -> list[int]:
        return [s.module_id for c in self.chains for s in c.segments]

    @property
    def name(self) -> str:
        return Path(self.path).stem

    @property
    def ticks_per_control(self) -> int:
        return round(self.time.control_period_ms / self.time.physics_timestep_ms)

    def as_dict(self) -> dict[str, Any]:
        """The resolved scenario as plain data (the generation by its datasheet's figures)."""
        out = asdict(self)
        out["generation"] = self.generation.figures()
        return out

    def with_seed(self, seed: int | None) -> Scenario:
        if seed is None:
            return self
        return replace(self, seed=seed)


# ------------------------------------------------------------------ loading
_TOP_KEYS = {"robot", "generation", "planar", "seed", "description", "joint_limit_deg",
             "time", "chain", "task", "errors", "eval"}
_CHAIN_KEYS = {"name", "base_position_mm", "base_rpy_deg", "links", "alpha_deg", "joint_deg",
               "module_ids", "mount", "frame_error_mm", "frame_error_deg"}
_TIME_KEYS = {f for f in TimeSettings.__dataclass_fields__}
MOUNTS = ("bolted", "latched", "cradle")


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file; raise ScenarioError with the fix on bad input."""
    path = str(path)
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except FileNotFoundError:
        raise ScenarioError(path, "(file)", "no such file",
                            "check the path; shipped scenarios are in scenarios/") from None
    except OSError as err:
        raise ScenarioError(path, "(file)", f"cannot be read ({err.strerror})",
                            "pass a readable scenario file (TOML)") from None
    except UnicodeDecodeError:
        raise ScenarioError(path, "(syntax)", "not UTF-8 text",
                            "pass a TOML scenario file") from None
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(path, "(syntax)", f"not valid TOML ({err})",
                            "fix the TOML syntax at that line") from None
    return parse_scenario(raw, path)


def parse_scenario(raw: dict[str, Any], path: str = "<scenario>") -> Scenario:
    top = TableReader(path, raw, "", _TOP_KEYS)
    robot = top.get("robot", str)
    if not ROBOT_NAME.match(robot):
        raise top.error("robot", f"{robot!r} is not a valid robot name",
                        "use lower-case letters, digits, '-' or '_', starting with a letter")
    gen_name = top.get("generation", str)
    if gen_name not in DATASHEETS:
        raise top.error("generation", f"unknown generation {gen_name!r}",
                        f"use one of: {', '.join(DATASHEETS)}")
    generation = DATASHEETS[gen_name]
    planar = top.get("planar", bool, False)
    seed = top.get("seed", int, 0)
    if seed < 0:
        raise top.error("seed", f"must not be negative, got {seed}", "use a seed >= 0")
    joint_limit = top.number("joint_limit_deg", 90.0, positive=True)
    if joint_limit > 180:
        raise top.error("joint_limit_deg", f"{joint_limit:g} exceeds 180", "use at most 180")

    time = _parse_time(path, top.get("time", dict, {}))
    chain_tables = top.get("chain", list, fix="add at least one [[chain]] table")
    if not chain_tables:
        raise top.error("chain", "no chains", "add at least one [[chain]] table")
    chains: list[Chain] = []
    next_id = 1
    for i, table in enumerate(chain_tables):
        if not isinstance(table, dict):
            raise top.error(f"chain[{i}]", "expected a table", "write it as [[chain]]")
        chain = _parse_chain(path, table, i, next_id, planar, joint_limit)
        chains.append(chain)
        if chain.segments:
            next_id = max(s.module_id for s in chain.segments) + 1

    ids = [s.module_id for c in chains for s in c.segments]
    seen: dict[int, int] = {}
    for index, chain in enumerate(chains):
        for seg in chain.segments:
            if seg.module_id in seen:
                first = seen[seg.module_id]
                where = "" if first == index else f" (chain[{first}] has it too)"
                raise top.error(f"chain[{index}].module_ids",
                                f"module id {seg.module_id} is used twice{where}",
                                "give every segment its own module id")
            seen[seg.module_id] = index
    if not ids:
        raise top.error("chain", "the robot has no segment", "add at least one \"segment\" link")
    names = [c.name for c in chains]
    if len(set(names)) != len(names):
        raise top.error("chain[].name", "two chains share a name", "give every chain its own name")
    _check_bases(path, chains, generation)

    task = parse_task(path, top.get("task", dict, {}), ids, joint_limit, chains)
    errors = _parse_errors(path, top.get("errors", dict, {}))
    evaluation = _parse_spreads(path, top.get("eval", dict, {}), "eval.", EvalSettings)
    return Scenario(path=path, robot=robot, generation=generation, planar=planar, seed=seed,
                    errors=errors, evaluation=evaluation,
                    description=top.get("description", str, ""), joint_limit_deg=joint_limit,
                    chains=tuple(chains), time=time, task=task)


def _parse_time(path: str, table: dict[str, Any]) -> TimeSettings:
    r = TableReader(path, table, "time.", _TIME_KEYS)
    values = {k: r.number(k, getattr(TimeSettings, k), positive=True) for k in _TIME_KEYS}
    settings = TimeSettings(**values)
    ratio = settings.control_period_ms / settings.physics_timestep_ms
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise r.error("control_period_ms",
                      f"{settings.control_period_ms:g} ms is not a whole multiple of "
                      f"physics_timestep_ms {settings.physics_timestep_ms:g}",
                      "choose a control period that is a multiple of the physics timestep")
    if settings.settle_s * 1000 < settings.truth_period_ms:
        raise r.error("settle_s", f"{settings.settle_s:g} s is shorter than truth_period_ms "
                      f"{settings.truth_period_ms:g}: the end of a lockstep run would depend on "
                      "timing", "make settle_s at least one truth period")
    if settings.physics_timestep_ms > 5:
        raise r.error("physics_timestep_ms", f"{settings.physics_timestep_ms:g} ms is too coarse "
                      "for stable joints", "use at most 5 ms")
    return settings


def _parse_chain(path: str, table: dict[str, Any], index: int, first_id: int, planar: bool,
                 joint_limit: float) -> Chain:
    r = TableReader(path, table, f"chain[{index}].", _CHAIN_KEYS)
    name = r.get("name", str, f"chain{index}")
    kinds = r.get("links", list, fix='list the links, e.g. links = ["segment", "node", "segment"]')
    if not kinds:
        raise r.error("links", "the chain is empty", 'add at least one "segment"')
    for k in kinds:
        if k not in LINK_KINDS:
            raise r.error("links", f"unknown module type {k!r}",
                          f"use one of: {', '.join(LINK_KINDS)}")
    if kinds[0] != "segment":
        raise r.error("links", "a chain must start with a segment (its first plate holds the base)",
                      "put a \"segment\" first")
    n_conn = len(kinds) - 1
    alphas = r.get("alpha_deg", list, [0] * n_conn)
    if len(alphas) != n_conn:
        raise r.error("alpha_deg", f"expected {n_conn} angles (one per connection between "
                      f"consecutive links), got {len(alphas)}",
                      f"list exactly {n_conn} values from {ALPHAS}")
    for a in alphas:
        if a not in ALPHAS or isinstance(a, bool):
            raise r.error("alpha_deg", f"{a!r} is not a mating orientation",
                          f"use one of {ALPHAS} (plates mate at 90 degree steps)")
        if planar and a not in (0, 180):
            raise r.error("alpha_deg", f"{a} turns a hinge axis out of the plane of a planar robot",
                          "use 0 or 180, or set planar = false")
    n_seg = kinds.count("segment")
    joints = r.get("joint_deg", list, [0.0] * n_seg)
    if len(joints) != n_seg:
        raise r.error("joint_deg", f"expected {n_seg} angles (one per segment), got {len(joints)}",
                      f"list exactly {n_seg} initial joint angles")
    for j in joints:
        if isinstance(j, bool) or not isinstance(j, (int, float)) or not math.isfinite(j):
            raise r.error("joint_deg", f"{j!r} is not a number", "write angles in degrees")
        if abs(j) > joint_limit:
            raise r.error("joint_deg", f"{j:g} exceeds the joint limit {joint_limit:g}",
                          "keep initial angles within joint_limit_deg")
    ids = r.get("module_ids", list, list(range(first_id, first_id + n_seg)))
    if len(ids) != n_seg or not all(isinstance(i, int) and not isinstance(i, bool) and 1 <= i <= 250
                                    for i in ids):
        raise r.error("module_ids", f"expected {n_seg} ids from 1 to 250, got {ids!r}",
                      "give one id per segment (CAN ids leave 8 bits for the module)")
    position_mm = r.vector("base_position_mm", [0, 0, 0])
    rpy = r.vector("base_rpy_deg", [0, 0, 0])
    if planar and (rpy[0] % 180 != 0 or rpy[1] != 0):
        raise r.error("base_rpy_deg", f"roll {rpy[0]:g} / pitch {rpy[1]:g} tilt a planar robot",
                      "use roll 0 or 180 and pitch 0, or set planar = false")
    links: list[Link] = []
    seg = 0
    for i, kind in enumerate(kinds):
        alpha = int(alphas[i - 1]) if i else 0
        if kind == "segment":
            links.append(Link("segment", int(ids[seg]), alpha, float(joints[seg])))
            seg += 1
        else:
            links.append(Link("node", 0, alpha, 0.0))
    mount = r.get("mount", str, "bolted")
    if mount not in MOUNTS:
        raise r.error("mount", f"unknown mount {mount!r}", f"use one of: {', '.join(MOUNTS)}")
    error_mm = r.vector("frame_error_mm", [0, 0, 0])
    error_deg = r.vector("frame_error_deg", [0, 0, 0])
    if planar and (error_mm[2] or error_deg[0] or error_deg[1]):
        raise r.error("frame_error_deg" if error_deg[0] or error_deg[1] else "frame_error_mm",
                      "a planar robot's frame can only be off in x, y and yaw",
                      "keep z, roll and pitch at 0, or set planar = false")
    return Chain(name, tuple(v / 1000.0 for v in position_mm), rpy, tuple(links),  # type: ignore[arg-type]
                 mount, tuple(v / 1000.0 for v in error_mm), error_deg)  # type: ignore[arg-type]


def _check_bases(path: str, chains: list[Chain], gen: Datasheet) -> None:
    for i, a in enumerate(chains):
        for j in range(i + 1, len(chains)):
            b = chains[j]
            d = math.dist(a.base_position, b.base_position)
            if d < gen.length:
                raise ScenarioError(
                    path, f"chain[{j}].base_position_mm",
                    f"base of {b.name!r} is {d * 1000:.0f} mm from the base of {a.name!r}, "
                    f"closer than one module ({gen.length * 1000:.0f} mm): the bases overlap",
                    "move the bases apart")


def _parse_errors(path: str, table: dict[str, Any]) -> ErrorSettings:
    return _parse_spreads(path, table, "errors.", ErrorSettings)


def _parse_spreads(path: str, table: dict[str, Any], prefix: str, cls: Any) -> Any:
    """A table of non-negative spreads into the dataclass ``cls`` (defaults for absent keys)."""
    keys = {f for f in cls.__dataclass_fields__}
    r = TableReader(path, table, prefix, keys)
    values = {}
    for key in keys:
        value = r.number(key, getattr(cls, key))
        if value < 0:
            raise r.error(key, f"must not be negative, got {value:g}",
                          "use 0 for none (a perfect part), or a positive spread")
        values[key] = value
    return cls(**values)
