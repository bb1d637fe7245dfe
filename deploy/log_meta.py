"""What a run's log says about itself: MCAP metadata and attachments.

Metadata (``polybot``): the polybot version, the git commit when the code
is a checkout, the command line, the scenario, seed, trial, transport, mode,
robot, generation and plate size (for the 3-D scene), and the log time's
offset. Attachments: the scenario file as written (``scenario.toml``), the
scenario as resolved after seeds and trial jitter (``scenario.json``) and
every module's flash image (``flash/module-N.json``).
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from importlib import metadata as importlib_metadata
from pathlib import Path

from bus.log.writer import Attachment
from bus.recorder import LogDescription
from bus.flash import ModuleConfig
from physics.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]


def polybot_version() -> str:
    try:
        return importlib_metadata.version("polybot")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def git_commit() -> str:
    """The checkout's commit (with ``-dirty`` for uncommitted changes), or '' outside git."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=40"], cwd=ROOT,
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def describe_run(scenario: Scenario, transport: str, mode: str, configs: list[ModuleConfig],
                 wall_epoch: bool = False, robot_bus: str = "") -> LogDescription:
    """The log's metadata and attachments for this run; ``wall_epoch``: log times from now.

    ``robot_bus`` is what carried the robot bus (``can``, or the transport's name).
    """
    meta = {
        "polybot_version": polybot_version(),
        "git_commit": git_commit(),
        "command_line": shlex.join(["polybot", *sys.argv[1:]]),
        "scenario": scenario.name,
        "scenario_path": scenario.path,
        "seed": str(scenario.seed),
        "trial": "" if scenario.trial is None else str(scenario.trial[1]),
        "trial_base_seed": "" if scenario.trial is None else str(scenario.trial[0]),
        "transport": transport,
        "robot_bus": robot_bus or transport,
        "mode": mode,
        "robot": scenario.robot,
        "generation": scenario.generation.name,
        "plate_m": repr(scenario.generation.plate),
        "modules": ",".join(str(m) for m in scenario.module_ids),
        "control_period_ns": str(int(round(scenario.time.control_period_ms * 1e6))),
        "log_time_offset_ns": str(time.time_ns() if wall_epoch else 0),
    }
    attachments = [Attachment("scenario.json", "application/json",
                              json.dumps(scenario.as_dict(), indent=1).encode())]
    try:
        attachments.insert(0, Attachment("scenario.toml", "application/toml",
                                         Path(scenario.path).read_bytes()))
    except OSError:
        pass                                  # a scenario built in memory has no file
    for c in configs:
        attachments.append(Attachment(flash_name(c.firmware.module_id), "application/json",
                                      c.to_json().encode()))
    return LogDescription(meta, attachments)


def flash_name(module_id: int) -> str:
    """The attachment (and run-folder file) name of a module's flash image."""
    return f"flash/module-{module_id}.json"
