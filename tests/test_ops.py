"""Point ops against NumPy brute-force versions of docs/spec.md#2."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from np_reference import np_ball_query, np_fps, np_knn, np_three_nn

from jaxgrasp import ops


def cloud(seed, n, scale=1.0):
    return (np.random.default_rng(seed).normal(size=(n, 3)) * scale).astype(np.float32)


# --------------------------------------------------------------------------- FPS


@pytest.mark.parametrize("masked", [False, True])
def test_fps_matches_numpy(masked):
    pts = cloud(0, 200)
    mask = np.ones(200, bool)
    if masked:
        mask[:7] = False  # start must skip to the first valid point
        mask[50:120] = False
    got = np.asarray(ops.farthest_point_sampling(pts, 32, mask if masked else None))
    np.testing.assert_array_equal(got, np_fps(pts, 32, mask))
    assert mask[got].all()


def test_fps_ties_pick_lowest_index_and_duplicates_are_not_resampled():
    # A 3x3x3 integer grid has many exact distance ties; duplicates have distance 0 to a chosen
    # point.
    grid = np.stack(np.meshgrid(*[np.arange(3.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pts = np.concatenate([grid, grid[:5]]).astype(np.float32)
    got = np.asarray(ops.farthest_point_sampling(pts, 27))
    np.testing.assert_array_equal(got, np_fps(pts, 27, np.ones(len(pts), bool)))
    assert len(set(map(tuple, pts[got]))) == 27  # every distinct point once


def test_fps_under_jit_and_vmap():
    pts = np.stack([cloud(1, 64), cloud(2, 64)])
    got = jax.jit(jax.vmap(lambda p: ops.farthest_point_sampling(p, 8)))(pts)
    for b in range(2):
        np.testing.assert_array_equal(got[b], np_fps(pts[b], 8, np.ones(64, bool)))


# --------------------------------------------------------------------------- ball query


@pytest.mark.parametrize("k", [1, 5, 40])
def test_ball_query_matches_numpy_with_masks_and_empty_balls(k):
    pts = cloud(3, 150, 0.2)
    mask = np.random.default_rng(4).random(150) > 0.3
    centers = np.concatenate([pts[:10], np.array([[5.0, 5.0, 5.0]], np.float32)])  # last: empty
    got = np.asarray(ops.ball_query(pts, centers, 0.15, k, mask))
    np.testing.assert_array_equal(got, np_ball_query(pts, centers, 0.15, k, mask))
    assert mask[got].all()


def test_ball_query_k_larger_than_cloud_and_duplicates():
    pts = np.array([[0, 0, 0], [0, 0, 0], [1, 0, 0], [0.05, 0, 0]], np.float32)
    got = np.asarray(ops.ball_query(pts, pts[:1], 0.1, 6))
    np.testing.assert_array_equal(got, [[0, 1, 3, 0, 0, 0]])


def test_ball_query_strict_radius():
    pts = np.array([[0.5, 0, 0], [0.25, 0, 0]], np.float32)  # exactly on the sphere is a miss
    np.testing.assert_array_equal(ops.ball_query(pts, np.zeros((1, 3)), 0.5, 2), [[1, 1]])


# --------------------------------------------------------------------------- kNN


def test_knn_matches_numpy_with_ties_and_masks():
    grid = np.stack(np.meshgrid(*[np.arange(4.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pts = np.concatenate([grid, grid[:3]]).astype(np.float32)  # exact ties and duplicates
    mask = np.ones(len(pts), bool)
    mask[[5, 21, 40]] = False
    query = grid[[0, 13, 30, 63]].astype(np.float32) + 0.5
    sq, idx = ops.knn(query, pts, 9, mask)
    ref_sq, ref_idx = np_knn(query, pts, 9, mask)
    np.testing.assert_array_equal(np.asarray(idx), ref_idx)
    np.testing.assert_allclose(np.asarray(sq), ref_sq, rtol=1e-6)


def test_knn_under_jit_fewer_valid_than_k_never_returns_padding():
    pts = cloud(5, 10)
    mask = np.zeros(10, bool)
    mask[[2, 7]] = True
    sq, idx = jax.jit(lambda q, p, m: ops.knn(q, p, 4, m))(pts[:3], pts, mask)
    assert mask[np.asarray(idx)].all()
    assert np.isinf(np.asarray(sq)[:, 2:]).all() and np.isfinite(np.asarray(sq)[:, :2]).all()


def test_knn_far_from_origin_keeps_small_distances():
    # 1 km from the origin, 1 mm apart: a |a|^2+|b|^2-2ab formula would lose these entirely.
    base = np.array([1000.0, -1000.0, 500.0], np.float32)
    pts = base + np.array([[0, 0, 0], [0.001, 0, 0], [0, 0.002, 0]], np.float32)
    sq, idx = ops.knn(pts[:1], pts, 3)
    np.testing.assert_array_equal(np.asarray(idx), [[0, 1, 2]])
    ref = ((pts[:1].astype(np.float64) - pts) ** 2).sum(-1)
    np.testing.assert_allclose(np.asarray(sq)[0], ref, rtol=0.1, atol=1e-9)


# --------------------------------------------------------------------------- three-NN


def test_three_nn_matches_numpy_and_masks():
    pts, query = cloud(6, 80), cloud(7, 20)
    values = np.random.default_rng(8).normal(size=(80, 5)).astype(np.float32)
    mask = np.random.default_rng(9).random(80) > 0.5
    got = ops.three_nn_interpolate(query, pts, values, mask)
    np.testing.assert_allclose(np.asarray(got), np_three_nn(query, pts, values, mask), rtol=1e-4,
                               atol=1e-5)
    # Garbage in padded rows must not leak into the result.
    values2 = np.where(mask[:, None], values, 1e6).astype(np.float32)
    np.testing.assert_allclose(np.asarray(ops.three_nn_interpolate(query, pts, values2, mask)),
                               np.asarray(got))


def test_three_nn_exact_hit_and_fewer_than_three_sources_and_grad():
    pts = np.array([[0, 0, 0], [1, 0, 0], [9, 9, 9]], np.float32)
    vals = np.array([2.0, 4.0, 100.0], np.float32)
    mask = np.array([True, True, False])
    out = ops.three_nn_interpolate(np.array([[0, 0, 0], [0.5, 0, 0]], np.float32), pts, vals, mask)
    np.testing.assert_allclose(np.asarray(out), [2.0, 3.0], atol=1e-5)
    g = jax.grad(lambda q: ops.three_nn_interpolate_unchecked(
        q, jnp.asarray(pts), jnp.asarray(vals)[:, None], jnp.asarray(mask)).sum())(
        jnp.zeros((1, 3)))
    assert np.isfinite(np.asarray(g)).all()


# --------------------------------------------------------------------------- distances, gathers


def test_sq_distances_and_gathers_match_numpy():
    a, b = cloud(7, 5, 10.0) + 100.0, cloud(8, 4, 10.0) + 100.0    # far from the origin
    want = ((a[:, None].astype(np.float64) - b[None]) ** 2).sum(-1)
    np.testing.assert_allclose(np.asarray(ops.sq_distances(a, b)), want, rtol=1e-5)
    values = np.arange(12, dtype=np.float32).reshape(6, 2)
    idx = np.array([[5, 0], [2, 2]])
    np.testing.assert_array_equal(ops.gather_points(values, idx), values[idx])
    rows = np.stack([values, -values])
    np.testing.assert_array_equal(ops.batched_gather(rows, idx), [values[idx[0]], -values[idx[1]]])
    mask = np.array([True, False, True, True, False, True])
    np.testing.assert_array_equal(ops.gather_points(mask, idx), mask[idx])
    with pytest.raises(ValueError, match=r"idx: expected indices in \[0, 6\), got 0 to 6"):
        ops.gather_points(values, np.array([0, 6]))
    with pytest.raises(ValueError, match=r"idx: expected shape \[2, \*\]"):
        ops.batched_gather(rows, idx[:1])
    with pytest.raises(ValueError, match="idx: expected an integer dtype"):
        ops.gather_points(values, np.array([0.0]))


# --------------------------------------------------------------------------- property tests


@settings(deadline=None, max_examples=15)
@given(seed=st.integers(0, 10_000), n=st.integers(4, 40), k=st.integers(1, 4), dup=st.booleans())
def test_knn_property_against_numpy(seed, n, k, dup):
    pts = np.round(cloud(seed, n), 1)  # rounding creates ties
    if dup:
        pts[n // 2 :] = pts[: n - n // 2]
    mask = np.random.default_rng(seed + 1).random(n) > 0.2
    mask[:k] = True
    query = np.round(cloud(seed + 2, 5), 1)
    sq, idx = jax.jit(ops.knn_unchecked, static_argnums=2)(query, pts, k, mask)
    sq, idx = np.asarray(sq), np.asarray(idx)
    ref_sq, _ = np_knn(query.astype(np.float64), pts.astype(np.float64), k, mask)
    # Exact ties (rounded coordinates, duplicates) may round apart by one float32 ulp, so the
    # neighbours are checked by their distances: k distinct valid points, the k smallest
    # distances, in order. Tie order is pinned on exact inputs by
    # test_knn_matches_numpy_with_ties_and_masks.
    assert mask[idx].all() and all(len(set(row)) == k for row in idx)
    got = ((query[:, None].astype(np.float64) - pts[idx].astype(np.float64)) ** 2).sum(-1)
    np.testing.assert_allclose(got, ref_sq, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(sq, ref_sq, rtol=1e-5, atol=1e-6)


@settings(deadline=None, max_examples=15)
@given(seed=st.integers(0, 10_000), radius=st.floats(0.05, 2.0))
def test_ball_query_property_against_numpy(seed, radius):
    pts = cloud(seed, 30)
    mask = np.random.default_rng(seed).random(30) > 0.3
    mask[0] = True
    centers = cloud(seed + 1, 4)
    got = jax.jit(ops.ball_query_unchecked, static_argnums=3)(pts, centers, radius, 8, mask)
    sq = ((centers[:, None].astype(np.float64) - pts[None]) ** 2).sum(-1)
    if np.any(np.abs(sq - radius**2) < 1e-5):
        return  # a point on the sphere within float32 error: either answer is right
    np.testing.assert_array_equal(np.asarray(got), np_ball_query(pts, centers, radius, 8, mask))


# --------------------------------------------------------------------------- bad input


_EMPTY = np.zeros((0, 3), np.float32)
_TWO = np.zeros((2, 3), np.float32)


@pytest.mark.parametrize("call, message", [
    (lambda: ops.knn(np.zeros((2, 3)), np.zeros((5, 2)), 1),
     r"points: expected shape \[\*, 3\], got \[5, 2\]"),
    (lambda: ops.knn(np.zeros((2, 3)), np.zeros((5, 3)), 6), "k: 6 is larger than the 5"),
    (lambda: ops.knn(np.zeros((2, 3)), np.zeros((5, 3)), 3, np.array([1, 1, 0, 0, 0], bool)),
     "only 2 valid"),
    (lambda: ops.knn(np.zeros((2, 3)), np.full((5, 3), np.nan), 1), "points: contains NaN"),
    (lambda: ops.farthest_point_sampling(np.zeros((4, 3)), 2, np.zeros(4, bool)),
     "all entries are masked"),
    (lambda: ops.farthest_point_sampling(np.zeros((4, 3), np.int32), 2), "floating dtype"),
    (lambda: ops.farthest_point_sampling(np.zeros((4, 3)), 2, np.ones(4)),
     "mask: expected dtype bool"),
    (lambda: ops.ball_query(np.zeros((4, 3)), np.zeros((1, 3)), -1.0, 2),
     "radius: expected a positive"),
    (lambda: ops.three_nn_interpolate(np.zeros((1, 3)), np.zeros((4, 3)), np.zeros((3, 2))),
     r"values: expected shape \[4, \*\]"),
    # FPS without a mask checks the count.
    (lambda: ops.farthest_point_sampling(
        np.random.default_rng(0).normal(size=(64, 3)).astype(np.float32), 100),
     r"points: holds 64 point\(s\); need at least 100"),
    # An empty cloud.
    (lambda: ops.farthest_point_sampling(_EMPTY, 1), r"^points: holds 0 point\(s\)"),
    (lambda: ops.ball_query(_EMPTY, _TWO, 0.1, 4), r"^points: holds 0 point\(s\)"),
    (lambda: ops.knn(_TWO, _EMPTY, 1), r"^k: 1 is larger than the 0 available"),
    (lambda: ops.three_nn_interpolate(_TWO, _EMPTY, np.zeros((0, 2))),
     r"^points: holds 0 point\(s\)"),
])
def test_bad_input_names_the_argument(call, message):
    with pytest.raises(ValueError, match=message):
        call()
