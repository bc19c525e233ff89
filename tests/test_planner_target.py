"""Target region: DBSCAN against sklearn, percentile against NumPy, largest cluster, fallbacks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from sklearn.cluster import DBSCAN

import planner
from planner import reference

N = 120
_dbscan = jax.jit(planner.target.dbscan_unchecked)
_percentile = jax.jit(planner.target.masked_percentile)


def _sklearn_labels(points, mask, eps, min_samples):
    labels = np.full(len(points), -1)
    idx = np.flatnonzero(mask)
    if len(idx):
        labels[idx] = DBSCAN(eps=eps, min_samples=min_samples).fit(points[idx]).labels_
    return labels


def _blobs(seed, noise=0.3):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-0.2, 0.2, size=(4, 3))
    pts = centres[rng.integers(0, 4, N)] + rng.normal(scale=0.015, size=(N, 3))
    noisy = rng.random(N) < noise
    pts[noisy] = rng.uniform(-0.3, 0.3, size=(noisy.sum(), 3))
    mask = rng.random(N) > 0.1
    return pts.astype(np.float32), mask


@pytest.mark.parametrize("seed,eps,min_samples", [(0, 0.03, 5), (1, 0.02, 3), (2, 0.05, 8),
                                                  (3, 0.03, 1)])
def test_dbscan_matches_sklearn_labels(seed, eps, min_samples):
    pts, mask = _blobs(seed)
    got = np.asarray(_dbscan(pts, mask, eps, min_samples))
    np.testing.assert_array_equal(got, _sklearn_labels(pts, mask, eps, min_samples))


def test_dbscan_long_chain_converges():
    # A 1-D chain is the worst case for label propagation (diameter N - 1 hops).
    pts = np.zeros((N, 3), np.float32)
    pts[:, 0] = np.arange(N)[::-1] * 0.01
    mask = np.ones(N, bool)
    got = np.asarray(_dbscan(pts, mask, 0.015, 2))
    np.testing.assert_array_equal(got, np.zeros(N))


@settings(deadline=None, max_examples=25)
@given(seed=st.integers(0, 10**6), eps=st.floats(0.01, 0.2), min_samples=st.integers(1, 6))
def test_dbscan_property_matches_sklearn(seed, eps, min_samples):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.2, 0.2, size=(N, 3)).astype(np.float32)
    pts[: N // 2] *= 0.2
    mask = rng.random(N) > 0.3
    got = np.asarray(_dbscan(pts, mask, eps, min_samples))
    np.testing.assert_array_equal(got, _sklearn_labels(pts, mask, eps, min_samples))


def test_dbscan_public_checks_and_vmap():
    pts, mask = _blobs(4)
    with pytest.raises(ValueError, match="points"):
        planner.dbscan(pts[:, :2], mask, 0.03, 5)
    batched = jax.vmap(planner.target.dbscan_unchecked, in_axes=(0, 0, None, None))(
        np.stack([pts, pts[::-1]]), np.stack([mask, mask[::-1]]), 0.03, 5)
    np.testing.assert_array_equal(batched[0], planner.dbscan(pts, mask, 0.03, 5))
    np.testing.assert_array_equal(batched[1], _sklearn_labels(pts[::-1], mask[::-1], 0.03, 5))


def test_largest_cluster_ties_lowest_label():
    labels = jnp.array([-1, 1, 1, 0, 0, 2], jnp.int32)
    np.testing.assert_array_equal(planner.target.largest_cluster(labels), [0, 0, 0, 1, 1, 0])
    assert not planner.target.largest_cluster(jnp.full(4, -1, jnp.int32)).any()


@settings(deadline=None, max_examples=30)
@given(seed=st.integers(0, 10**6), q=st.floats(0, 100), ties=st.booleans())
@example(seed=1, q=60.860512433284356, ties=True)  # float32 position error once broke rtol=1e-6
def test_percentile_matches_numpy(seed, q, ties):
    rng = np.random.default_rng(seed)
    values = rng.random(N).astype(np.float32)
    if ties:
        values = np.round(values * 4) / 4
    mask = rng.random(N) > 0.5
    mask[0] = True
    got = float(_percentile(values, mask, q))
    want = np.percentile(values[mask], q)
    # float32 position q/100 (n-1) vs numpy's float64: a few ulps of the interpolated value.
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    # What matters downstream is the thresholded set (values within that error of it aside).
    clear = np.abs(values[mask] - want) > 1e-5
    np.testing.assert_array_equal(
        (values[mask] >= np.float32(got))[clear], (values[mask] >= want)[clear]
    )


def test_target_region_matches_reference_and_falls_back():
    pts, mask = _blobs(5, noise=0.1)
    rng = np.random.default_rng(5)
    aff = np.exp(-np.sum((pts - pts[3]) ** 2, 1) / 0.01).astype(np.float32) + 0.01 * rng.random(N)
    cfg = planner.PlannerConfig()
    high, target = jax.jit(planner.target.target_region)(pts, aff.astype(np.float32), mask, cfg)
    want_high, want_target = reference.target_region(pts, aff, mask)
    np.testing.assert_array_equal(high, want_high)
    np.testing.assert_array_equal(target, want_target)
    # No cluster (min_samples larger than H): C* = H.
    high, target = jax.jit(planner.target.target_region)(
        pts, aff, mask, cfg.replace(dbscan_min_samples=N)
    )
    np.testing.assert_array_equal(target, high)
    assert high.sum() > 0


def test_upsample_affordance_reproduces_source_points():
    rng = np.random.default_rng(6)
    src = rng.normal(size=(16, 3)).astype(np.float32)
    z = rng.random(16).astype(np.float32)
    np.testing.assert_allclose(planner.upsample_affordance(src, src, z), z, atol=1e-5)
