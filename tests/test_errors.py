"""The exception tree's errors cross process boundaries intact (an eval worker's error
reaches the parent by pickle; one that cannot be rebuilt there breaks the pool)."""

from __future__ import annotations

import pickle

import pytest

from bus.errors import (DiskError, LogError, MalformedMessage, PolybotError, RunError,
                        ScenarioError, TransportError)

SAMPLES: list[PolybotError] = [
    ScenarioError("scenarios/x.toml", "robot.segments", "must be at least 2",
                  "set it to 2 or more"),
    MalformedMessage("polybot/v1/robot/joint/3", "angle_rad is NaN"),
    DiskError("runs/x", OSError(28, "No space left on device"), "the log is kept"),
    TransportError("unknown transport 'x'; use local or zenoh"),
    RunError("a child died"),
    LogError("runs/x/log.mcap: not an MCAP file"),
]


@pytest.mark.parametrize("error", SAMPLES, ids=lambda e: type(e).__name__)
def test_error_survives_pickle_with_its_message_and_fields(error: PolybotError) -> None:
    back = pickle.loads(pickle.dumps(error))
    assert type(back) is type(error)
    assert str(back) == str(error)
    fields = {k: v for k, v in vars(error).items() if not isinstance(v, OSError)}
    assert {k: v for k, v in vars(back).items() if not isinstance(v, OSError)} == fields
    if isinstance(error, DiskError):
        assert (back.err.errno, back.err.strerror) == (error.err.errno, error.err.strerror)
