"""A scenario's Monte Carlo trial: new hardware, a jittered start, frames not where declared.

Trial ``i`` of a scenario seeded ``s`` is the scenario with its own seed
(:func:`trial_seed`: every per-part hardware draw is new) and its starting
joint angles and the other chains' true frames moved by uniform draws
within the scenario's ``[eval]`` spreads (the robot is still told the
declared frames). The trial remembers ``(s, i)`` in ``Scenario.trial``, so
a process given the scenario file, ``s`` and ``i`` rebuilds the same trial.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from physics.scenario import Chain, Scenario

EVAL_TAG = 0xE7A1          # keeps the trials' draws apart from every other seeded draw


def trial_seed(seed: int, index: int) -> int:
    """The seed of trial ``index`` of a scenario seeded ``seed`` (stable across versions)."""
    return int(np.random.default_rng([seed, index, EVAL_TAG]).integers(0, 2 ** 31 - 1))


def trial_scenario(scenario: Scenario, index: int) -> Scenario:
    """Trial ``index`` of ``scenario`` (module doc); ``scenario`` is the file as loaded."""
    if scenario.trial is not None:
        raise ValueError("a trial's scenario is not the base of another trial")
    spread = scenario.evaluation
    rng = np.random.default_rng([scenario.seed, index, EVAL_TAG, 1])
    limit = scenario.joint_limit_deg
    moving_chain = next((c.name for c in scenario.chains
                         if any(s.module_id == scenario.task.moving for s in c.segments)), None)
    chains = []
    for chain in scenario.chains:
        links = tuple(
            replace(link, joint_deg=float(np.clip(
                link.joint_deg + rng.uniform(-1, 1) * spread.joint_jitter_deg, -limit, limit)))
            if link.kind == "segment" else link for link in chain.links)
        chain = replace(chain, links=links)
        if chain.name != moving_chain:
            chain = _jitter_frame(chain, rng, spread.frame_jitter_mm, spread.frame_jitter_deg,
                                  scenario.planar)
        chains.append(chain)
    return replace(scenario, seed=trial_seed(scenario.seed, index), chains=tuple(chains),
                   trial=(scenario.seed, index))


def _jitter_frame(chain: Chain, rng: np.random.Generator, mm: float, deg: float,
                  planar: bool) -> Chain:
    d_mm = rng.uniform(-1, 1, 3) * mm
    d_deg = rng.uniform(-1, 1, 3) * deg
    if planar:
        d_mm[2] = 0.0
        d_deg[:2] = 0.0
    position = tuple(float(a + b / 1000.0) for a, b in zip(chain.frame_error_position, d_mm))
    rpy = tuple(float(a + b) for a, b in zip(chain.frame_error_rpy_deg, d_deg))
    return replace(chain, frame_error_position=position, frame_error_rpy_deg=rpy)  # type: ignore[arg-type]
