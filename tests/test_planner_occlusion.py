"""The grouped occlusion query against the brute force and float64 NumPy on adversarial scenes."""

import numpy as np
import pytest

import planner
from jaxgrasp import chunking


def _numpy_d(positions, targets, obstacles, obstacle_mask, radius):
    """d [V, T] in float64: every triple, the SPEC 7.4 conditions written out."""
    p = positions[:, None, None, :]
    x = targets[None, :, None, :]
    o = obstacles[obstacle_mask][None, None, :, :]
    rel = x - p
    length = np.linalg.norm(rel, axis=-1, keepdims=True)
    u = np.divide(rel, length, out=np.zeros_like(rel), where=length > 0)
    d = o - p
    t = np.sum(u * d, axis=-1)
    perp = np.linalg.norm(d - t[..., None] * u, axis=-1)
    kept = (t > 0) & (t < length[..., 0]) & (perp < radius)
    return np.where(kept, perp, np.inf).min(axis=-1, initial=np.inf)


def _adversarial(seed, v=12, t=70, m=150, radius=0.03):
    rng = np.random.default_rng(seed)
    dirs = rng.normal(size=(v, 3))
    dirs[:, 2] = np.abs(dirs[:, 2]) + 0.1
    pos = 0.5 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    x = rng.normal(scale=0.03, size=(t, 3))
    x[1] = x[0]                                     # coincident targets
    a, b = rng.integers(0, v, m), rng.integers(0, t, m)
    s = rng.uniform(-0.3, 1.3, m)[:, None]          # also behind the camera and the target
    o = pos[a] + s * (x[b] - pos[a]) + rng.normal(scale=0.02, size=(m, 3))
    o[:10] = o[10:20]                               # coincident obstacles
    # Exactly at r_cyl from view 0's ray to target 2, midway (kept only if perp < r: never).
    u = (x[2] - pos[0]) / np.linalg.norm(x[2] - pos[0])
    side = np.cross(u, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    o[20] = pos[0] + 0.2 * u + radius * side
    o[21] = pos[0] + 0.2 * u + 0.999 * radius * side
    o[22] = pos[0]                                  # at the camera
    o[23] = x[3]                                    # on a target
    o[24] = pos[1] - 0.1 * (x[4] - pos[1])          # behind the camera on a line of sight
    o[25] = pos[1] + 0.01 * (x[4] - pos[1])         # just in front of the camera
    omask = rng.random(m) > 0.1
    tmask = rng.random(t) > 0.15
    f32 = lambda a: a.astype(np.float32)
    return f32(pos), f32(x), tmask, f32(o), omask


@pytest.mark.parametrize("seed,group,capacity", [(0, 8, 16), (1, 5, 150), (2, 70, 4), (3, 3, 40)])
def test_grouped_equals_brute_force_on_adversarial_scenes(seed, group, capacity):
    radius = 0.03
    pos, x, tmask, o, omask = _adversarial(seed, radius=radius)
    brute = np.asarray(planner.brute_min_perp_distance(pos, x, o, omask, radius, 5, 32))
    run = lambda cap: planner.grouped_min_perp_distance(pos, x, tmask, o, omask, radius, 5,
                                                        group, cap)
    cap = capacity
    d, overflow = run(cap)
    while bool(overflow):  # what the eager entry points do
        cap *= 2
        d, overflow = run(cap)
    d = np.asarray(d)
    np.testing.assert_array_equal(np.isinf(d[:, tmask]), np.isinf(brute[:, tmask]))
    np.testing.assert_allclose(d[:, tmask], brute[:, tmask], rtol=1e-6, atol=1e-9)
    assert np.isinf(d[:, ~tmask]).all()
    want = _numpy_d(pos.astype(np.float64), x.astype(np.float64), o.astype(np.float64), omask,
                    radius)
    # float32 vs float64 differ only at the planted tie t = ||x - p|| (obstacle 23 on target 3).
    close = np.isclose(brute, want, rtol=0, atol=2e-5) | (np.isinf(brute) & np.isinf(want))
    assert set(np.nonzero(~close[:, tmask])[1]) <= {int(np.sum(tmask[:3]))}
    assert np.isfinite(brute).mean() > 0.1  # the scene exercises the cylinders


def test_small_capacity_reports_overflow_and_never_underestimates():
    pos, x, tmask, o, omask = _adversarial(4)
    brute = np.asarray(planner.brute_min_perp_distance(pos, x, o, omask, 0.03, 4, 64))
    d, overflow = planner.grouped_min_perp_distance(pos, x, tmask, o, omask, 0.03, 4, 8, 2)
    assert bool(overflow)
    # Missing obstacles can only raise the min.
    assert (np.asarray(d)[:, tmask] >= brute[:, tmask] - 1e-7).all()


def test_losses_with_grouped_query_retry_to_the_brute_force_result():
    pos, x, tmask, o, omask = _adversarial(5)
    z = np.random.default_rng(5).random(len(x)).astype(np.float32)
    c = np.zeros(3, np.float32)
    cfg = planner.PlannerConfig(view_chunk=4, obstacle_chunk=32)
    want = planner.view_losses(pos, x, z, tmask, o, omask, c, cfg)
    got = planner.view_losses(pos, x, z, tmask, o, omask, c,
                              cfg.replace(obstacle_capacity=2, target_group=8))
    assert not bool(got.overflow)
    np.testing.assert_allclose(got.occ, want.occ, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(got.total, want.total, rtol=1e-6, atol=1e-7)


def test_chunked_map_and_chunks_match_direct():
    xs = (np.arange(23.0).reshape(23, 1), np.arange(23))
    for chunk in (1, 4, 23, 50):
        for strided in (False, True):
            out = chunking.chunked_map(lambda a: (a[0] * 2, a[1] + 1), xs, chunk,
                                       strided=strided)
            np.testing.assert_array_equal(out[0], xs[0] * 2)
            np.testing.assert_array_equal(out[1], xs[1] + 1)
    (chunks,), valid = chunking.to_chunks((np.arange(5),), 2, fill=-1)
    np.testing.assert_array_equal(chunks, [[0, 1], [2, 3], [4, -1]])
    np.testing.assert_array_equal(valid, [[True, True], [True, True], [True, False]])
    (strided,), valid = chunking.to_chunks((np.arange(5),), 2, fill=-1, strided=True)
    np.testing.assert_array_equal(strided, [[0, 3], [1, 4], [2, -1]])
    np.testing.assert_array_equal(valid, [[True, True], [True, True], [True, False]])
    with pytest.raises(ValueError, match="chunk"):
        chunking.to_chunks((np.arange(5),), 0)
