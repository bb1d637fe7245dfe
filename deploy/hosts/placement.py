"""What runs where: a scenario's processes as specs, placed on the manifest's hosts.

Without a manifest every process is placed on the launcher's own host (the
single-host run). The launcher starts the processes of its own host; every
other host's agent starts its share (``deploy/hosts/remote.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from bus.recorder import LOG_DESCRIPTION
from deploy.flash import module_configs
from deploy.log_meta import describe_run
from deploy.hosts.manifest import Manifest
from deploy.processes import ProcessSpec
from physics.scenario import Scenario

LOCAL = "local"
"""The launcher's host in a run without a manifest."""


def process_specs(scenario: Scenario, mode: str, record: bool,
                  scenario_path: str | None = None, wall_epoch: bool = False,
                  robot_bus: str = "zenoh") -> list[ProcessSpec]:
    """The recorder (if ``record``), one process per segment and the physics server.

    The recorder carries the log's description (metadata, the scenario, every flash
    image), so that the log describes its run wherever the recorder runs.
    """
    specs: list[ProcessSpec] = []
    configs = module_configs(scenario, lockstep=mode == "lockstep")
    if record:
        description = describe_run(scenario, "zenoh", mode, configs, wall_epoch, robot_bus)
        specs.append(ProcessSpec("recorder", scenario.robot,
                                 files={LOG_DESCRIPTION: description.to_json()}))
    for config in configs:
        m = config.firmware.module_id
        specs.append(ProcessSpec("module", scenario.robot, m,
                                 files={f"flash/module-{m}.json": config.to_json()}))
    source = Path(scenario_path or scenario.path)
    scenario_file = f"scenario/{source.name}"
    seed, trial, stream = ((scenario.seed, None, None) if scenario.trial is None
                           else scenario.trial)
    specs.append(ProcessSpec("physics", scenario.robot, files={scenario_file: source.read_text()},
                             scenario_file=scenario_file, seed=seed, trial=trial, stream=stream,
                             mode=mode, expect_recorder=record))
    return specs


@dataclass(frozen=True)
class Placement:
    """Each process with the host it runs on; ``here`` is the launcher's host."""

    here: str
    processes: tuple[tuple[str, ProcessSpec], ...]

    def on(self, host: str) -> list[ProcessSpec]:
        return [spec for h, spec in self.processes if h == host]

    @property
    def hosts(self) -> list[str]:
        seen: list[str] = []
        for h, _ in self.processes:
            if h not in seen:
                seen.append(h)
        return seen

    def host_of(self, spec: ProcessSpec) -> str:
        return next(h for h, s in self.processes if s is spec)


def place(specs: list[ProcessSpec], manifest: Manifest | None) -> Placement:
    """Put every spec on its host: the manifest's choice, or all here without one."""
    if manifest is None:
        return Placement(LOCAL, tuple((LOCAL, s) for s in specs))
    manifest.check_modules([s.module_id for s in specs if s.module_id is not None])
    return Placement(manifest.supervisor,
                     tuple((manifest.host_of(s.role, s.module_id), s) for s in specs))
