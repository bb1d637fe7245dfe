"""Sample sets from the bus, relabelled for the mating orientation, are the readings the
medium-range model predicts for the offset of the moving face in the target's virtual frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bus.proto import polybot_pb2 as pb
from coordinator.ir_readings import ReadingAssembler, relabel
from physics.parts.geometry import transform
from physics.parts.mating import mated_pose, offset_of
from physics.parts.ir_model import facing_readings, intensity_matrix, nominal_plate


def _sets(gen: str, t_pose: np.ndarray, m_pose: np.ndarray, stamp_ns: int) -> list[pb.IrSampleSet]:
    """What the modules publish: target (module 8, face 1) in slot 1, moving (7, 1) in slot 0."""
    plate = nominal_plate(gen)
    to_moving = intensity_matrix(plate, t_pose, plate, m_pose)     # target emits
    to_target = intensity_matrix(plate, m_pose, plate, t_pose)     # moving emits
    header = pb.Header(stamp_ns=stamp_ns)
    out = []
    for src, slot, matrix in ((7, 1, to_moving), (8, 0, to_target)):
        h = pb.Header(); h.CopyFrom(header); h.src = src
        out.append(pb.IrSampleSet(header=h, face=1, slot=slot, n_detectors=matrix.shape[1],
                                  values=[int(round(v)) for v in matrix.reshape(-1)]))
    return out


@pytest.mark.parametrize("gen,k", [("G3", 0), ("G3", 1), ("G3", 2), ("G3", 3), ("G2", 0), ("G2", 2)])
def test_assembled_readings_match_the_model_in_the_virtual_frame(gen: str, k: int) -> None:
    rng = np.random.default_rng(k)
    t_pose = transform(rng.uniform(-0.2, 0.2, 3), rng.uniform(-1, 1, 3))
    small = transform([0.0, 0.003, -0.002], np.radians([2.0, -3.0, 4.0]))
    m_pose = mated_pose(t_pose, k, 0.03) @ small   # 30 mm out, off a little
    asm = ReadingAssembler(gen, (8, 1), (7, 1), target_slot=1, moving_slot=0, orientation=k,
                           cycle_s=0.016)
    for s in _sets(gen, t_pose, m_pose, stamp_ns=1_000_000_000):
        asm.add(s, s.header.stamp_ns / 1e9)
    quarter = transform((0, 0, 0), (math.radians(90 * (k - 2)), 0, 0))
    offset = offset_of(np.linalg.inv(t_pose @ quarter) @ m_pose)
    assert abs(offset[0] - 0.03) < 0.01 and abs(abs(offset[3]) - math.pi) < 0.2
    if gen == "G3":
        expect = facing_readings(gen, offset, emitting_plate=1)
        both = np.concatenate([expect, facing_readings(gen, offset, emitting_plate=2)])
        assert np.allclose(asm.estimate_readings(0.0), expect, atol=0.51)
        assert np.allclose(asm.centering_readings(0.0), both, atol=0.51)
    else:
        expect = facing_readings(gen, offset)
        assert np.allclose(asm.centering_readings(0.0), expect, atol=0.51)


def test_stale_or_overlapping_sets_are_not_used() -> None:
    t_pose = transform()
    m_pose = mated_pose(t_pose, 0, 0.03)
    asm = ReadingAssembler("G3", (8, 1), (7, 1), 1, 0, 0, cycle_s=0.016)
    for s in _sets("G3", t_pose, m_pose, stamp_ns=1_000_000_000):
        asm.add(s, s.header.stamp_ns / 1e9)
    assert asm.centering_readings(0.5) is not None
    assert asm.centering_readings(1.0) is None, "the sets began before 1.0 s"
    bad = _sets("G3", t_pose, m_pose, stamp_ns=2_000_000_000)[0]
    bad.overlap = True
    asm.add(bad, 2.0)
    assert asm.estimate_readings(0.0) is None


def test_g2_cannot_be_guided_in_a_quarter_turn() -> None:
    with pytest.raises(ValueError, match="quarter turns"):
        relabel("G2", 1)
    e, d = relabel("G3", 1)
    assert sorted(e) == [0, 1, 2, 3] and sorted(d) == [0, 1, 2, 3]
