"""distance.png: the supervisor's track of the docking faces draws what the log's truth does."""

from __future__ import annotations

from pathlib import Path

import pytest

from bus.proto import polybot_pb2 as pb
from deploy.face_track import FaceTrack
from deploy.render import plot_run, read_run


def test_the_runs_picture_is_the_one_its_log_draws(grow_run, tmp_path: Path) -> None:
    """`polybot run` plots what its supervisor kept; `polybot render` reads the log: the
    same truth, the same picture, byte for byte."""
    _, out = grow_run
    again = plot_run(read_run(out), tmp_path / "distance.png")
    assert again.read_bytes() == (out / "distance.png").read_bytes()


def test_a_track_skips_truth_without_both_faces_and_measures_the_rest() -> None:
    track = FaceTrack((2, 1), (1, 0))
    truth = pb.Truth()
    truth.plates.add(module_id=2, face=1, px=0.0, py=0.0, pz=0.003, qw=1.0)
    track.add(0.0, truth)
    assert len(track) == 0, "the target face is not in this truth"
    truth.plates.add(module_id=1, face=0, qw=0.0, qz=1.0)      # faces each other, 3 mm off
    track.add(0.02, truth)
    t, dist, ang = track.series()
    assert list(t) == [0.02] and dist[0] == pytest.approx(3.0, abs=1e-6)

