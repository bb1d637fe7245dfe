"""The world's float path for the light between two plates equals the numpy formula, bit for bit.

The physics server computes its IR with :func:`physics.parts.ir_model.placed_intensity`
(plain floats, one numpy call for the part curves); a trajectory depends on every
reading's last bit, so it must round exactly as :func:`intensity_matrix` does.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from physics.optics import VariationSpec, sample_plate
from physics.parts.datasheet import datasheet
from physics.parts.geometry import transform, within
from physics.parts.ir_model import _dot3, _dot3_strided, intensity_matrix, place, placed_intensity
from physics.parts.mating import mated_transform

coords = st.floats(-0.08, 0.08, allow_nan=False)
angles = st.floats(-3.2, 3.2, allow_nan=False)


def _pose(base: np.ndarray, offset: tuple[float, ...]) -> np.ndarray:
    return base @ transform(offset[:3], offset[3:])


@settings(max_examples=300, deadline=None)
@given(gen=st.sampled_from(["G2", "G3"]), seed=st.integers(0, 2 ** 32 - 1),
       world=st.tuples(coords, coords, coords, angles, angles, angles),
       near=st.tuples(coords, coords, coords, angles, angles, angles),
       scale=st.sampled_from([0.0, 0.05, 0.3, 1.0]), k=st.integers(0, 3),
       blocked=st.integers(0, 2 ** 16 - 1))
def test_placed_intensity_is_intensity_matrix(gen, seed, world, near, scale, k, blocked):
    rng = np.random.default_rng(seed)
    spec = VariationSpec(position_sigma=0.0002 * 5, tilt_sigma=0.07 * 5, gain_sigma=0.15)
    pa, pb = sample_plate(gen, rng, spec), sample_plate(gen, rng, spec)
    ta = transform(world[:3], world[3:])
    # Mostly near the mated pose (where the light is), sometimes anywhere.
    tb = _pose(ta @ mated_transform(k, 0.03), tuple(scale * x for x in near))
    asked_old, asked_new = [], []

    def occluder(asked):
        def occluded(p, q):
            asked.append((p.tolist(), q.tolist()))
            return bool(blocked >> (len(asked) % 16) & 1)
        return occluded

    old = intensity_matrix(pa, (ta[:3, 3], ta[:3, :3]), pb, (tb[:3, 3], tb[:3, :3]),
                           occluder(asked_old))
    new = placed_intensity(place(pa, ta[:3, 3].tolist(), ta[:3, :3].ravel().tolist()),
                           place(pb, tb[:3, 3].tolist(), tb[:3, :3].ravel().tolist()),
                           occluder(asked_new))
    assert new.shape == old.shape
    assert np.array_equal(new, old)           # -0.0 and 0.0 alike: they add the same
    assert asked_new == asked_old             # the same rays, from the same points


@settings(max_examples=200, deadline=None)
@given(a=st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3),
       b=st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3))
def test_dot3_sums_as_einsum(a, b):
    assert _dot3(a, b) == float(np.einsum("k,k->", np.array(a), np.array(b)))


@settings(max_examples=200, deadline=None)
@given(a=st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3),
       b=st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3))
def test_dot3_strided_sums_as_einsum_on_a_column(a, b):
    column = np.zeros((4, 4))
    column[:3, 0] = a
    assert _dot3_strided(a, b) == float(np.einsum("k,k->", column[:3, 0], np.array(b)))


@settings(max_examples=500, deadline=None)
@given(gen=st.sampled_from(["G2", "G3"]), cos_axis=st.floats(-1.0, 1.0),
       cos_normal=st.floats(-1.0, 1.0))
def test_dark_parts_respond_with_zero(gen, cos_axis, cos_normal):
    model = datasheet(gen).ir.optics.model
    a, n = np.array([cos_axis]), np.array([cos_normal])
    for response in (model.emitter_response, model.detector_response):
        if model.dark(cos_axis, cos_normal):
            assert response(a, n)[0] == 0.0


def test_a_part_behind_its_plate_is_dark():
    for gen in ("G2", "G3"):
        assert datasheet(gen).ir.optics.model.dark(0.5, -0.1)
        assert not datasheet(gen).ir.optics.model.dark(1.0, 1.0)


points = st.tuples(*[st.floats(-1.0, 1.0)] * 3)


@settings(max_examples=500, deadline=None)
@given(a=points, b=points, limit=st.floats(0.0, 2.0), on_edge=st.booleans())
def test_within_decides_as_numpy_norm(a, b, limit, on_edge):
    if on_edge:   # the boundary itself, where rounding decides
        limit = float(np.linalg.norm(np.array(a) - np.array(b)))
        limit = float(np.nextafter(limit, limit + (1 if a[0] > 0 else -1)))
    assert within(a, b, limit) == bool(np.linalg.norm(np.array(a) - np.array(b)) <= limit)


@settings(max_examples=300, deadline=None)
@given(gen=st.sampled_from(["G2", "G3"]),
       cosines=st.lists(st.tuples(*[st.floats(-1.0, 1.0)] * 4), min_size=1, max_size=16))
def test_pair_response_is_the_product_of_the_parts(gen, cosines):
    model = datasheet(gen).ir.optics.model
    ea, en, da, dn = (np.array(c) for c in zip(*cosines))
    product = model.emitter_response(ea, en) * model.detector_response(da, dn)
    assert np.array_equal(model.pair_response(ea, en, da, dn), product)
