"""The occlusion query against float64 NumPy on adversarial scenes; the chunking helper."""

import jax
import numpy as np
import pytest
from occlusion_scenes import adversarial_scene, hard_scene

import planner
from jaxgrasp import chunking
from planner.occlusion import frustum_keep


def _numpy_d(positions, targets, obstacles, obstacle_mask, radius):
    """d [V, T] in float64: every triple, the docs/spec.md#7.4 conditions written out."""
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


_brute = jax.jit(planner.occlusion.brute_min_perp_distance,
                 static_argnames=("view_chunk", "obstacle_chunk"))
#: The brute-force query's chunks for the pruned query's references.
CHUNKS = dict(view_chunk=4, obstacle_chunk=16)


@pytest.mark.parametrize("seed,view_chunk,obstacle_chunk", [(0, 5, 32), (1, 12, 7)])
def test_occlusion_query_matches_float64_on_adversarial_scenes(seed, view_chunk, obstacle_chunk):
    radius = 0.03
    pos, x, tmask, o, omask = adversarial_scene(seed, radius=radius)
    got = np.asarray(_brute(pos, x, o, omask, radius, view_chunk=view_chunk,
                            obstacle_chunk=obstacle_chunk))
    want = _numpy_d(pos.astype(np.float64), x.astype(np.float64), o.astype(np.float64), omask,
                    radius)
    # float32 vs float64 differ only at the planted tie t = ||x - p|| (obstacle 23 on target 3).
    close = np.isclose(got, want, rtol=0, atol=2e-5) | (np.isinf(got) & np.isinf(want))
    assert set(np.nonzero(~close)[1]) <= {3}
    assert np.isfinite(got).mean() > 0.1  # the scene exercises the cylinders
    # The planted obstacles, one at a time in their own scene: exactly at r_cyl is a float32
    # tie (inf, or r rounded down), just inside counts, at the camera (t = 0) never does.
    one = [float(_brute(pos[:1], x[2:3], o[20:23], np.eye(3, dtype=bool)[k], radius,
                        view_chunk=1, obstacle_chunk=1)[0, 0]) for k in range(3)]
    assert np.isinf(one[0]) or one[0] == pytest.approx(radius, rel=1e-6)
    assert one[1] == pytest.approx(0.999 * radius, rel=1e-4) and np.isinf(one[2])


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


_fast = jax.jit(planner.occlusion.min_perp_distance, static_argnames=(
    "view_group", "target_group", "slab", "chunk", "first_level_views"))
#: Groups small enough that the scenes of `hard_scene` hold several of each.
GROUPS = dict(view_group=4, target_group=7, slab=8, chunk=16)


# first_level_views=0 forces the first level, 10**9 skips it.
@pytest.mark.parametrize("seed,groups", [
    (0, dict(GROUPS, first_level_views=0)),
    (1, dict(view_group=16, target_group=16, slab=64, chunk=128, first_level_views=10**9)),
    (2, dict(view_group=3, target_group=5, slab=1, chunk=1, first_level_views=0)),
    (3, dict(GROUPS, first_level_views=10**9)),
])
def test_pruned_query_is_bitwise_the_brute_force(seed, groups):
    radius = 0.03
    pos, x, o, omask = hard_scene(seed, radius=radius)
    want = np.asarray(_brute(pos, x, o, omask, radius, **CHUNKS))
    got = np.asarray(_fast(pos, x, o, omask, radius, **groups))
    np.testing.assert_array_equal(got, want)
    assert 0.1 < np.isfinite(want).mean() < 1.0
    f64 = lambda a: a.astype(np.float64)
    close = np.isclose(got, _numpy_d(f64(pos), f64(x), f64(o), omask, radius), rtol=0, atol=2e-5)
    # float32 vs float64 differ only at the planted ties t = ||x - p|| (obstacles on targets 3
    # and 5, and on target 33, which sits at camera 0 where obstacle 30 is).
    assert set(np.nonzero(~close)[1]) <= {3, 5, 33}


@pytest.mark.parametrize("first_level_views", [0, 10**9])
def test_pruned_query_edge_cases(first_level_views):
    pos, x, o, omask = hard_scene(3)
    groups = dict(GROUPS, first_level_views=first_level_views)
    for mask in (np.zeros_like(omask), omask):
        np.testing.assert_array_equal(_fast(pos, x, o, mask, 0.03, **groups),
                                      _brute(pos, x, o, mask, 0.03, **CHUNKS))
    empty = planner.occlusion.min_perp_distance(pos, x, np.zeros((0, 3), np.float32),
                                                np.zeros(0, bool), 0.03)
    assert empty.shape == (len(pos), len(x)) and np.isinf(empty).all()
    # Every obstacle survives (a huge radius): the loop over slabs of 8 must test all 120.
    np.testing.assert_array_equal(_fast(pos, x, o, omask, 10.0, **groups),
                                  _brute(pos, x, o, omask, 10.0, **CHUNKS))
    # Masked obstacles may hold NaN; identical targets; one obstacle only.
    bad = o.copy()
    bad[~omask] = np.nan
    np.testing.assert_array_equal(_fast(pos, x, bad, omask, 0.03, **groups),
                                  _brute(pos, x, bad, omask, 0.03, **CHUNKS))
    for shift, r in ((0.0, 1e-4), (50.0, 0.03)):          # a tiny radius; far from the origin
        a = (pos + shift, x + shift, o + shift)
        np.testing.assert_array_equal(_fast(*a, omask, r, **groups), _brute(*a, omask, r, **CHUNKS))
    same = np.repeat(x[:1], len(x), 0)
    np.testing.assert_array_equal(_fast(pos, same, o, omask, 0.03, **groups),
                                  _brute(pos, same, o, omask, 0.03, **CHUNKS))


def test_pruned_query_traced_radius_and_vmap_over_scenes():
    scenes = [hard_scene(s) for s in (4, 5, 6)]
    pos, x, o, omask = (np.stack(a) for a in zip(*scenes))
    traces = []

    def query(p, x, o, m, r):
        traces.append(1)
        return planner.occlusion.min_perp_distance(p, x, o, m, r, **GROUPS, first_level_views=0)

    jitted = jax.jit(jax.vmap(query))
    for radius in (0.03, 0.05):
        got = np.asarray(jitted(pos, x, o, omask, np.full(3, radius, np.float32)))
        for b in range(3):
            np.testing.assert_array_equal(got[b], _brute(pos[b], x[b], o[b], omask[b], radius,
                                                         **CHUNKS))
    assert len(traces) == 1  # a new radius reuses the compiled query
    radii = np.array([0.01, 0.03, 0.2], np.float32)     # batched radius, as in a sweep
    got = np.asarray(jax.jit(jax.vmap(query, in_axes=(None,) * 4 + (0,)))(
        pos[0], x[0], o[0], omask[0], radii))
    for k, radius in enumerate(radii):
        np.testing.assert_array_equal(got[k], _brute(pos[0], x[0], o[0], omask[0], radius,
                                                     **CHUNKS))


def test_view_losses_unchanged_by_the_pruned_query():
    pos, x, o, omask = hard_scene(7)
    z = np.random.default_rng(0).random(len(x)).astype(np.float32)
    args = (planner.Scene(x, z, np.ones(len(x), bool), o, omask), np.zeros(3, np.float32), pos)
    base = planner.PlannerConfig(view_chunk=4, obstacle_chunk=16)
    pruned = planner.view_losses(*args, base)
    brute = planner.view_losses(*args, base.replace(occlusion_query="brute"))
    for a, b in zip(pruned, brute):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="occlusion_query"):
        planner.PlannerConfig(occlusion_query="fast")
    # More view devices than the host has (CI: one): named, with the way to get more.
    with pytest.raises(ValueError, match="PlannerConfig.view_devices.*jax_num_cpu_devices"):
        planner.view_losses(*args, base.replace(view_devices=len(jax.local_devices()) + 1))


@pytest.mark.parametrize("seed", range(4))
def test_first_level_bound_holds_every_obstacle_in_a_cylinder(seed):
    """`frustum_keep` (the pruned query's first level) keeps every obstacle that some cylinder of
    the view group keeps, float64 NumPy deciding; obstacles are planted just inside cylinders,
    also next to the cameras and the targets, with views and targets from one point to wide."""
    rng = np.random.default_rng(seed)
    radius, m = 0.03, 200
    for spread_v, spread_t in ((0.0, 0.0), (0.1, 0.01), (0.01, 0.2), (0.3, 0.3)):
        pos = rng.normal(size=3) * 0.5 + rng.normal(size=(6, 3)) * spread_v
        x = rng.normal(size=3) * 0.05 + rng.normal(size=(2, 5, 3)) * spread_t   # 2 groups of 5
        xs = x.reshape(-1, 3)
        a, b, s = rng.integers(0, 6, m), rng.integers(0, 10, m), rng.random(m)
        s[:20] = rng.random(20) * 1e-3                           # next to the camera
        s[20:40] = 1.0 - rng.random(20) * 1e-3                   # next to the target
        side = np.cross(xs[b] - pos[a], rng.normal(size=(m, 3)))
        side /= np.linalg.norm(side, axis=1, keepdims=True)
        o = pos[a] + s[:, None] * (xs[b] - pos[a]) + 0.999 * radius * side
        o[-10:] = pos.mean(0) + 5.0 * (pos.mean(0) - xs.mean(0))          # far behind the views
        o = o.astype(np.float32)
        keep = np.asarray(frustum_keep(pos.astype(np.float32), x.astype(np.float32), o,
                                        np.ones(m, bool), radius))
        d = np.stack([_numpy_d(pos, xs, o[k:k + 1].astype(np.float64), np.ones(1, bool), radius)
                      for k in range(m)])                                   # [M, V, T]
        inside = np.isfinite(d).any(axis=(1, 2))
        assert inside.sum() > 150
        assert keep[inside].all(), np.nonzero(inside & ~keep)
        if spread_v < 0.3:
            assert not keep[-10:].any()


def test_compiler_options_leave_d_bitwise_unchanged():
    """`planner.config.COMPILER_OPTIONS` (512-bit vectors on XLA:CPU) is a valid option set, and the
    query compiled with it gives bitwise the d_i of XLA's defaults."""
    pos, x, o, omask = hard_scene(9)
    query = lambda *a: planner.occlusion.min_perp_distance(*a, **GROUPS, first_level_views=0)
    default = jax.jit(query)(pos, x, o, omask, 0.03)
    wide = jax.jit(query, compiler_options=planner.config.COMPILER_OPTIONS)(pos, x, o, omask, 0.03)
    np.testing.assert_array_equal(np.asarray(wide), np.asarray(default))
    np.testing.assert_array_equal(np.asarray(wide), _brute(pos, x, o, omask, 0.03, **CHUNKS))
