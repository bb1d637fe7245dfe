"""``summary.json``: the contract with evaluation (brief, section 8)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus.errors import DiskError
from deploy.face_track import FaceTrack
from deploy.supervisor import Evaluation, Supervisor
from physics.scenario import Scenario

SUMMARY_VERSION = 1


@dataclass
class ProcessInfo:
    role: str
    module_id: int | None
    pid: int
    exit_status: int | None = None
    host: str | None = None          # the manifest's host; None in a single-host run


@dataclass
class RunResult:
    out_dir: Path
    summary: dict[str, Any]
    evaluation: Evaluation
    processes: list[ProcessInfo] = field(default_factory=list)
    face_track: FaceTrack | None = None      # the supervisor's, for distance.png

    @property
    def exit_status(self) -> int:
        return 0 if self.evaluation.success else 1


def build_summary(scenario: Scenario, transport: str, mode: str, wall_time_s: float,
                  supervisor: Supervisor, evaluation: Evaluation,
                  processes: list[ProcessInfo]) -> dict[str, Any]:
    fields = supervisor.summary_fields()
    sim = fields.pop("sim_time_s")
    return {
        "summary_version": SUMMARY_VERSION,
        "scenario": scenario.name,
        "scenario_path": os.path.relpath(scenario.path),
        "robot": scenario.robot,
        "generation": scenario.generation.name,
        "transport": transport,
        "mode": mode,
        "seed": scenario.seed,
        **({"trial": scenario.trial[1], "stream": scenario.trial[2],
            "base_seed": scenario.trial[0]} if scenario.trial else {}),
        "sim_time_s": sim,
        "wall_time_s": wall_time_s,
        "real_time_factor": sim / wall_time_s if wall_time_s > 0 else 0.0,
        "success": evaluation.success,
        "failure": evaluation.failure,
        "checks": [c.as_dict() for c in evaluation.checks],
        "processes": [{"role": p.role, "module_id": p.module_id, "pid": p.pid,
                       "exit_status": p.exit_status,
                       **({"host": p.host} if p.host is not None else {})} for p in processes],
        "joints": [{"module_id": j.module_id, "commanded_deg": round(j.commanded_deg, 4),
                    "final_deg": round(j.final_deg, 4), "error_deg": round(j.error_deg, 4)}
                   for j in evaluation.joints],
        **fields,
    }


def write_summary(out_dir: Path, summary: dict[str, Any]) -> Path:
    """``summary.json``, whole or not at all: where it cannot be written (a full disk), no
    summary is left, not even an earlier run's, and :class:`DiskError` says why."""
    path = out_dir / "summary.json"
    tmp = path.with_suffix(".json.tmp")
    try:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
        tmp.replace(path)
    except OSError as err:
        for stale in (tmp, path):
            stale.unlink(missing_ok=True)
        outcome = "succeeded" if summary.get("success") else \
            f"failed: {summary.get('failure') or 'see above'}"
        raise DiskError(path, err, f"the run {outcome}") from err
    return path
