"""A scenario's Monte Carlo trial: new hardware, a jittered start, frames not where declared.

Trial ``i`` of a scenario seeded ``s`` in seed stream ``k`` is the scenario
with its own seed (:func:`trial_seed`: every per-part hardware draw is new)
and its starting joint angles and the other chains' true frames moved by
uniform draws within the scenario's ``[eval]`` spreads (the robot is still
told the declared frames). The trial remembers ``(s, i, k)`` in
``Scenario.trial``, so a process given the scenario file, ``s``, ``i`` and
``k`` rebuilds the same trial.

Two streams keep tuning apart from what is reported:

``evaluation``  the held-out stream: ``polybot eval`` and ``polybot paper``
                report from it, and no test and no tuning ever runs it;
``tuning``      the development stream: tests, tuning and investigations of
                failed trials use it, and a constant tuned on trials names
                them as "tuning trial N of SCENARIO". (It is the stream every
                trial was drawn from before the two were split.)

With ``POLYBOT_HELD_OUT=forbid`` in the environment (the test suite sets it)
no trial of the evaluation stream can be built, so no test touches it.
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np

from bus.errors import PolybotError

from physics.scenario import Chain, Scenario

STREAMS = ("evaluation", "tuning")
TUNING_TAG = 0xE7A1         # keeps the trials' draws apart from every other seeded draw
EVALUATION_TAG = 0x4E1D0    # the held-out stream's own tag


def _entropy(seed: int, index: int, stream: str) -> list[int]:
    if stream == "tuning":
        return [seed, index, TUNING_TAG]
    if stream == "evaluation":
        return [seed, EVALUATION_TAG, index]
    raise ValueError(f"unknown seed stream {stream!r}: use one of {', '.join(STREAMS)}")


def check_stream(stream: str) -> None:
    """Raise the one-line error if trials of ``stream`` may not be run here."""
    if stream not in STREAMS:
        raise PolybotError(f"--stream {stream}: use one of {', '.join(STREAMS)}")
    if stream == "evaluation" and os.environ.get("POLYBOT_HELD_OUT") == "forbid":
        raise PolybotError("the evaluation seed stream is held out here (POLYBOT_HELD_OUT="
                           "forbid); use --stream tuning for tests and tuning")


def trial_seed(seed: int, index: int, stream: str = "evaluation") -> int:
    """The seed of trial ``index`` of a scenario seeded ``seed`` in ``stream`` (stable across
    versions)."""
    return int(np.random.default_rng(_entropy(seed, index, stream)).integers(0, 2 ** 31 - 1))


def trial_scenario(scenario: Scenario, index: int, stream: str = "evaluation") -> Scenario:
    """Trial ``index`` of ``scenario`` in ``stream`` (module doc); ``scenario`` is the file as
    loaded."""
    if scenario.trial is not None:
        raise ValueError("a trial's scenario is not the base of another trial")
    check_stream(stream)
    spread = scenario.evaluation
    rng = np.random.default_rng([*_entropy(scenario.seed, index, stream), 1])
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
    return replace(scenario, seed=trial_seed(scenario.seed, index, stream), chains=tuple(chains),
                   trial=(scenario.seed, index, stream))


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
