"""Views, losses, plan (one `Scene`, a batch of them, vmapped), sweeps and refinement against
the NumPy float64 reference (docs/spec.md#7)."""

import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

import planner
from jaxgrasp.geometry import TOP_DOWN_TOLERANCE, look_at_rotation
from planner import Scene, reference

V, T, M, N = 10, 40, 60, 160
CFG = planner.PlannerConfig(view_chunk=4, obstacle_chunk=16)  # exercises chunk padding
_kernel = jax.jit(planner.losses.view_losses_unchecked)


def _losses(pos, x, z, tmask, o, omask, c, config):
    """`view_losses_unchecked` of `_scene`'s arrays (reference.view_losses' argument order)."""
    return _kernel(Scene(x, z, tmask, o, omask), c, pos, config)


def _scene(seed, top_down=False, obstacles=True):
    """Random views around a target blob, obstacles scattered near the lines of sight."""
    rng = np.random.default_rng(seed)
    c = rng.normal(scale=0.05, size=3)
    dirs = rng.normal(size=(V, 3))
    dirs[:, 2] = np.abs(dirs[:, 2])
    if top_down:
        dirs[0] = [0, 0, 1]
        dirs[1] = [1e-5, 0, 1]
    pos = c + 0.5 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    x = c + rng.normal(scale=0.04, size=(T, 3))
    z = rng.random(T)
    tmask = rng.random(T) > 0.2
    # Obstacles on random view-target segments plus jitter: many fall inside the cylinders.
    a, b = rng.integers(0, V, M), rng.integers(0, T, M)
    s = rng.uniform(0.05, 0.95, M)[:, None]
    o = pos[a] + s * (x[b] - pos[a]) + rng.normal(scale=0.01, size=(M, 3))
    omask = (rng.random(M) > 0.2) & obstacles
    return [np.asarray(v, np.float32) if v.dtype.kind == "f" else v
            for v in (pos, x, z, tmask, o, omask, c)]


@pytest.mark.parametrize("seed,top_down,obstacles", [(0, False, True), (1, True, True),
                                                     (2, False, False)])
def test_view_losses_match_float64(seed, top_down, obstacles):
    args = _scene(seed, top_down, obstacles)
    got = _losses(*args, CFG)
    want = reference.view_losses(*[a.astype(np.float64) if a.dtype.kind == "f" else a
                                   for a in args])
    for name, g, w, tol in zip(got._fields, got, want, (1e-5, 2e-3, 1e-5, 2e-3)):
        np.testing.assert_allclose(np.asarray(g), w, atol=tol, rtol=1e-5, err_msg=name)
    if obstacles:
        assert np.asarray(got.occ).max() > 0.05  # the test exercises the cylinder query
    else:
        np.testing.assert_array_equal(got.occ, 0.0)
    if top_down:
        assert np.isinf(got.elev[0]) and np.isinf(got.total[0])


def test_view_losses_public_entry_and_no_obstacles():
    pos, x, z, tmask, o, omask, c = _scene(3)
    got = planner.view_losses(Scene(x, z, tmask), c, pos, CFG)
    np.testing.assert_array_equal(got.occ, 0.0)
    with pytest.raises(ValueError, match="0 candidate views"):
        planner.view_losses(Scene(x, z, tmask, o, omask), c, pos[:0], CFG)
    with pytest.raises(ValueError, match=r"^targets.affordance: expected shape \[40\]"):
        planner.view_losses(Scene(x, z[:-1], tmask, o, omask), c, pos, CFG)


@settings(deadline=None, max_examples=20)
@given(seed=st.integers(0, 10**6), radius=st.floats(0.005, 0.05))
def test_occlusion_property_matches_float64(seed, radius):
    args = _scene(seed)
    got = _losses(*args, CFG.replace(cylinder_radius=radius))
    want = reference.view_losses(*[a.astype(np.float64) if a.dtype.kind == "f" else a
                                   for a in args], radius=radius)
    np.testing.assert_allclose(got.occ, want[1], atol=2e-3)


def test_occluder_raises_occlusion_for_that_view_only():
    pos, x, z, tmask, _, _, c = _scene(4)
    tmask[:] = True
    base = np.full((M, 3), 5.0, np.float32)     # far away: never in a cylinder
    blocked = base.copy()
    blocked[:T] = pos[2] + 0.5 * (x - pos[2])   # midway on view 2's lines of sight
    omask = np.ones(M, bool)
    before = _losses(pos, x, z, tmask, base, omask, c, CFG).occ
    after = _losses(pos, x, z, tmask, blocked, omask, c, CFG).occ
    np.testing.assert_array_equal(before, 0.0)
    assert after[2] > 0.99
    others = np.delete(np.asarray(after), 2)
    np.testing.assert_allclose(others, reference.view_losses(
        np.delete(pos, 2, 0).astype(np.float64), x.astype(np.float64), z, tmask,
        blocked.astype(np.float64), omask, c.astype(np.float64))[1], atol=2e-3)
    assert others.max() < after[2] / 2


def test_look_at_top_down_and_level():
    r = np.asarray(look_at_rotation(jnp.array([0.0, 0, 1]), jnp.zeros(3)))
    np.testing.assert_allclose(r, [[1, 0, 0], [0, -1, 0], [0, 0, -1]], atol=1e-6)
    r = np.asarray(look_at_rotation(jnp.array([-1.0, 0, 0]), jnp.zeros(3)))
    np.testing.assert_allclose(r[:, 2], [1, 0, 0], atol=1e-6)      # optical axis
    np.testing.assert_allclose(r[:, 1], [0, 0, -1], atol=1e-6)     # image down = world down


@settings(deadline=None, max_examples=30)
@given(st.lists(st.floats(-1, 1), min_size=6, max_size=6))
@example([0.0, 0.0, 0.0, 0.0002, 0.0, 1.0])                     # nearly top-down: the fallback
def test_look_at_is_rotation_towards_target(xs):
    p, target = np.array(xs[:3], np.float32), np.array(xs[3:], np.float32)
    assume(np.linalg.norm(p - target) >= 1e-2)
    r = np.asarray(look_at_rotation(jnp.asarray(p), jnp.asarray(target)))
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-5)
    assert abs(np.linalg.det(r) - 1) < 1e-5
    v = (target - p) / np.linalg.norm(target - p)
    np.testing.assert_allclose(r[:, 2], v, atol=1e-5)
    tilt = np.linalg.norm(np.cross(v, [0.0, 0.0, 1.0]))
    if tilt > 2 * TOP_DOWN_TOLERANCE:
        assert r[2, 0] == pytest.approx(0, abs=1e-5)               # camera x is horizontal
    elif tilt < TOP_DOWN_TOLERANCE / 2:                            # (documented) top-down fallback
        ex = np.array([1.0, 0.0, 0.0]) - v[0] * v
        np.testing.assert_allclose(r[:, 0], ex / np.linalg.norm(ex), atol=1e-4)


def test_candidate_views_band_and_spread():
    lo, hi = 20.0, 70.0
    views = np.asarray(planner.candidate_views(32, 0.4, lo, hi))
    np.testing.assert_allclose(np.linalg.norm(views, axis=1), 0.4, rtol=1e-5)
    elevation = np.arcsin(views[:, 2] / 0.4)
    assert (elevation >= np.radians(lo) - 1e-5).all() and (elevation <= np.radians(hi) + 1e-5).all()
    np.testing.assert_array_equal(views, planner.candidate_views(32, 0.4, lo, hi))
    gaps = np.linalg.norm(views[:, None] - views[None], axis=-1) + np.eye(32)
    assert gaps.min() > 0.5 * 0.4 * math.sqrt(4 * math.pi * 0.42 / 32)  # about even spread
    with pytest.raises(ValueError, match="^n: expected a positive int, got 0"):
        planner.candidate_views(0, 0.4, lo, hi)


def test_in_field_of_view():
    r = look_at_rotation(jnp.array([0.5, 0, 0.2]), jnp.zeros(3))
    pts = jnp.array([[0.0, 0, 0], [0.5, 0, -2.0], [1.0, 0, 0.2]])
    got = planner.candidates.in_field_of_view(r, jnp.array([0.5, 0, 0.2]), pts)
    np.testing.assert_array_equal(got, [True, False, False])


def _object(seed):
    rng = np.random.default_rng(seed)
    pts = rng.normal(scale=0.04, size=(N, 3)) * [1, 1, 2]
    hot = pts[int(rng.integers(N))]
    aff = np.exp(-np.sum((pts - hot) ** 2, 1) / 0.002) + 0.01 * rng.random(N)
    mask = rng.random(N) > 0.1
    obs = rng.normal(scale=0.1, size=(24, 3)) + [0.1, 0, 0]
    omask = rng.random(24) > 0.2
    c = pts[mask].mean(0)
    cand = np.asarray(planner.candidate_views(V, 0.5, CFG.min_elevation_deg,
                                              CFG.max_elevation_deg)) + c
    f32 = lambda a: np.asarray(a, np.float32)
    return Scene(f32(pts), f32(aff), mask, f32(obs), omask), f32(cand)


def _stack(scenes):
    """A batch of `_object`s: (`Scene` with [B] leading axes, candidates [B, V, 3])."""
    return jax.tree.map(lambda *xs: np.stack(xs), *scenes)


def test_plan_matches_reference_pipeline():
    scene, cand = _object(0)
    pts, aff, mask, obs, omask = scene
    res = planner.plan(scene, cand, CFG)
    _, target = reference.target_region(pts, aff, mask)
    np.testing.assert_array_equal(res.target_mask, target)
    c = pts[mask].astype(np.float64).mean(0)
    want = reference.view_losses(cand.astype(np.float64), pts.astype(np.float64), aff, target,
                                 np.concatenate([pts, obs]).astype(np.float64),
                                 np.concatenate([mask & ~target, omask]), c)
    np.testing.assert_allclose(res.losses.total, want[3], atol=2e-3)
    assert int(res.best_index) == int(np.argmin(want[3]))
    np.testing.assert_allclose(res.position, cand[res.best_index])
    np.testing.assert_allclose(res.rotation, look_at_rotation(res.position, res.centroid),
                               atol=1e-6)
    # A capacity that holds C* gives the same answer, faster.
    small = planner.plan(scene, cand, CFG.replace(target_capacity=48))
    assert not small.target_overflow and int(small.best_index) == int(res.best_index)
    np.testing.assert_allclose(small.losses.total, res.losses.total, atol=1e-5)


def test_plan_batch_equals_loop_and_sweep_equals_configs():
    objects = [_object(s) for s in (1, 2, 3)]
    scenes, cands = _stack(objects)
    batch = planner.plan_batch(scenes, cands[0], CFG)
    for b, (scene, _) in enumerate(objects):
        one = planner.plan(scene, cands[0], CFG)  # shared candidates
        assert int(batch.best_index[b]) == int(one.best_index)
        np.testing.assert_allclose(batch.losses.total[b], one.losses.total, atol=1e-6)
        np.testing.assert_array_equal(batch.target_mask[b], one.target_mask)
    w1, w2 = np.array([0.0, 0.6, 3.0], np.float32), np.array([0.0, 0.2, 1.0], np.float32)
    swept = planner.plan_batch(scenes, cands, CFG.replace(w1=w1, w2=w2), sweep=("w1", "w2"))
    assert swept.best_index.shape == (3, 3)
    for k in range(3):
        one = planner.plan(*objects[1], CFG.replace(w1=float(w1[k]), w2=float(w2[k])))
        assert int(swept.best_index[1, k]) == int(one.best_index)
        np.testing.assert_allclose(swept.losses.total[1, k], one.losses.total, atol=1e-6)


def test_vmap_of_plan_over_scenes_equals_a_loop_of_plans():
    # Scenes batched, candidates and config shared (mctx's `jax.vmap(simulate, in_axes=...)`).
    objects = [_object(s) for s in (1, 2)]
    scenes, cands = _stack(objects)
    got = jax.vmap(planner.plan, in_axes=(0, None, None))(scenes, cands[0], CFG)
    for b, (scene, _) in enumerate(objects):
        want = planner.plan(scene, cands[0], CFG)
        # Choices and masks exactly; losses as far as XLA's rounding of two programs allows.
        for (path, g), w in zip(jax.tree_util.tree_leaves_with_path(got), jax.tree.leaves(want)):
            name = jax.tree_util.keystr(path)
            if np.asarray(w).dtype.kind == "f":
                np.testing.assert_allclose(g[b], w, rtol=1e-6, atol=1e-6, err_msg=name)
            else:
                np.testing.assert_array_equal(g[b], w, err_msg=name)


def test_new_settings_do_not_retrace():
    traces = []

    @jax.jit
    def run(config, scene, cand):
        traces.append(1)
        return planner.pipeline.plan_unchecked(scene, cand, config).best_index

    scene, cand = _object(4)
    for w1, w2, q, r in [(0.6, 0.2, 90.0, 0.03), (1.0, 0.0, 80.0, 0.05), (0.1, 2.0, 95.0, 0.01)]:
        run(CFG.replace(w1=w1, w2=w2, percentile=q, cylinder_radius=r), scene, cand)
    assert len(traces) == 1


def test_bad_inputs():
    scene, cand = _object(5)
    pts, aff, mask = scene.points, scene.affordance, scene.mask
    with pytest.raises(ValueError, match=r"^scene.points: the cloud is empty \(N = 0\)"):
        planner.plan(scene._replace(points=pts[:0], affordance=aff[:0], mask=mask[:0]), cand, CFG)
    with pytest.raises(ValueError, match="^scene.mask: all entries are masked"):
        planner.plan(scene._replace(mask=np.zeros(N, bool)), cand, CFG)
    with pytest.raises(ValueError, match=r"^scene.affordance: contains NaN or inf \(first at"):
        planner.plan(scene._replace(affordance=np.where(mask, np.nan, aff).astype(np.float32)),
                     cand, CFG)
    with pytest.raises(ValueError, match="^scene.affordance: every valid entry is 0"):
        planner.plan(scene._replace(affordance=np.zeros(N, np.float32)), cand, CFG)
    with pytest.raises(ValueError, match="^candidates: a view lies inside the object"):
        planner.plan(scene, cand * 0.01, CFG)
    with pytest.raises(ValueError, match=r"^candidates: got 0 candidate views \(V = 0\)"):
        planner.plan(scene, cand[:0], CFG)
    # Under jit (the kernel, as in a caller's jit) the checks cannot raise: finite losses, and
    # the scene is flagged invalid with index -1 rather than a plausible-looking view.
    jitted = jax.jit(lambda scene, cand: planner.pipeline.plan_unchecked(scene, cand, CFG))
    for bad in (np.zeros(N, np.float32), np.full(N, np.nan, np.float32)):
        res = jitted(scene._replace(affordance=bad), cand)
        assert np.isfinite(res.losses.total).all()
        assert not bool(res.valid) and int(res.best_index) == -1
    good = jitted(scene, cand)
    assert bool(good.valid) and 0 <= int(good.best_index) < V


def test_a_bad_scene_field_is_named():
    scene, cand = _object(5)
    for field, value, message in [
            ("points", np.zeros((N, 2), np.float32),
             r"scene.points: expected shape \[\*, 3\], got \[160, 2\]"),
            ("affordance", np.ones(N - 1, np.float32),
             r"scene.affordance: expected shape \[160\], got \[159\]"),
            ("mask", np.ones(N, np.float32), "scene.mask: expected dtype bool"),
            ("obstacles", np.zeros((24, 2), np.float32),
             r"scene.obstacles: expected shape \[\*, 3\]"),
            ("obstacle_mask", np.ones(23, bool), r"scene.obstacle_mask: expected shape \[24\]")]:
        with pytest.raises(ValueError, match="^" + message):
            planner.plan(scene._replace(**{field: value}), cand, CFG)
    scenes, cands = _stack([_object(5)] * 2)
    with pytest.raises(ValueError, match=r"^scenes.affordance: expected shape \[2, 160\], got "
                                         r"\[2, 159\]"):
        planner.plan_batch(scenes._replace(affordance=scenes.affordance[:, 1:]), cands, CFG)
    with pytest.raises(ValueError, match="^scene: expected a planner.Scene"):
        planner.plan(tuple(scene), cand, CFG)


def test_each_input_condition_is_both_the_eager_error_and_the_traced_flag():
    scene, cand = _object(12)
    pts, aff, mask, obs, omask = scene
    i, j = int(np.argmax(mask)), int(np.argmax(omask))
    nan_at = lambda a, k: np.where(np.arange(len(a)).reshape((-1,) + (1,) * (a.ndim - 1)) == k,
                                   np.nan, a).astype(a.dtype)
    negative = aff.copy()
    negative[i] = -1.0
    # One scene per condition, in `INPUT_CONDITIONS` order, failing that condition first.
    cases = [(scene._replace(mask=np.zeros(N, bool)), cand),
             (scene._replace(points=nan_at(pts, i)), cand),
             (scene._replace(affordance=nan_at(aff, i)), cand),
             (scene._replace(obstacles=nan_at(obs, j)), cand), (scene, nan_at(cand, 3)),
             (scene._replace(affordance=negative), cand),
             (scene._replace(affordance=np.zeros(N, np.float32)), cand), (scene, cand * 0.01)]
    kernel = jax.jit(lambda scene, cand: planner.pipeline.plan_unchecked(scene, cand, CFG))
    assert len(cases) == len(planner.pipeline.INPUT_CONDITIONS)
    for args, (name, problem) in zip(cases, planner.pipeline.INPUT_CONDITIONS):
        with pytest.raises(ValueError, match=re.escape(f"{name}: {problem}")):
            planner.plan(*args, CFG)
        assert not bool(kernel(*args).valid), (name, problem)
    assert bool(kernel(scene, cand).valid)


def test_refine_descends_its_smoothed_loss_and_reports_the_numpy_exact_loss():
    scene, cand = _object(6)
    pts, aff, mask, obs, omask = scene
    res = planner.plan(scene, cand, CFG)
    ref = planner.refine(res, scene, cand, CFG, k=2, steps=4)
    # The exact loss of the returned pose, recomputed independently in float64 NumPy.
    target = np.asarray(res.target_mask)
    c = np.asarray(res.centroid, np.float64)
    want = reference.view_losses(np.asarray(ref.position, np.float64)[None],
                                 pts.astype(np.float64), aff, target,
                                 np.concatenate([pts, obs]).astype(np.float64),
                                 np.concatenate([mask & ~target, omask]), c)[3][0]
    assert float(ref.total) == pytest.approx(want, abs=2e-3)
    # The descent does not raise the smoothed loss it follows, on any start.
    smooth = np.asarray(ref.smooth_totals)
    assert (smooth[:, -1] <= smooth[:, 0] + 1e-4).all()
    # `improved` compares against the candidate's exact loss, recomputed here in NumPy.
    start = reference.view_losses(cand[int(res.best_index)][None].astype(np.float64),
                                  pts.astype(np.float64), aff, target,
                                  np.concatenate([pts, obs]).astype(np.float64),
                                  np.concatenate([mask & ~target, omask]), c)[3][0]
    if abs(want - start) > 2e-3:
        assert bool(ref.improved) == (want < start)
    offset = np.asarray(ref.refined) - c
    np.testing.assert_allclose(np.linalg.norm(offset, axis=1), 0.5, rtol=1e-4)
    elevation = np.arcsin(offset[:, 2] / np.linalg.norm(offset, axis=1))
    assert (elevation >= np.radians(CFG.min_elevation_deg) - 1e-4).all()
    assert (elevation <= np.radians(CFG.max_elevation_deg) + 1e-4).all()


def test_plan_config_range_checks_name_the_field():
    for kwargs, field in [
        (dict(percentile=150.0), "percentile"),
        (dict(percentile=np.nan), "percentile"),
        (dict(dbscan_eps=-1.0), "dbscan_eps"),
        (dict(w1=np.nan), "w1"),
        (dict(w2=-0.1), "w2"),
        (dict(view_chunk=0), "view_chunk"),
        (dict(view_devices=0), "view_devices"),
        (dict(target_capacity=-3), "target_capacity"),
        (dict(cylinder_radius=0.0), "cylinder_radius"),
        (dict(w1=np.array([0.1, -1.0])), "w1"),
        (dict(min_elevation_deg=60.0, max_elevation_deg=30.0), "min_elevation_deg"),
        (dict(max_elevation_deg=91.0), "max_elevation_deg"),
    ]:
        with pytest.raises(ValueError, match=f"PlannerConfig.{field}"):
            planner.PlannerConfig(**kwargs)
    with pytest.raises(ValueError, match="PlannerConfig.percentile"):
        CFG.replace(percentile=-1.0)
    # Traced values are not checked (and vmap/jit rebuild configs from tracers).
    got = jax.vmap(lambda q: planner.PlannerConfig(percentile=q).percentile)(jnp.array([50.0]))
    assert float(got[0]) == 50.0


def test_plan_batch_checks_each_scene_and_flags_bad_scenes_under_jit():
    scenes, cands = _stack([_object(s) for s in (7, 8)])
    points, mask = scenes.points.copy(), scenes.mask.copy()
    points[1, 3] = np.nan
    mask[1, 3] = True
    bad = scenes._replace(points=points, mask=mask)
    with pytest.raises(ValueError, match="scene 1: scene.points.*NaN"):
        planner.plan_batch(bad, cands, CFG)
    negative = scenes.affordance.copy()
    negative[0] = -1.0
    with pytest.raises(ValueError, match="scene 0: scene.affordance"):
        planner.plan_batch(scenes._replace(affordance=negative), cands, CFG)
    res = jax.jit(lambda s, c: planner.pipeline.plan_batch_unchecked(s, c, CFG))(bad, cands)
    assert bool(res.valid[0]) and not bool(res.valid[1]) and int(res.best_index[1]) == -1


def test_plan_batch_chunked_over_scenes_equals_unchunked_and_bounds_memory():
    scenes, cands = _stack([_object(s) for s in (9, 10, 11)])
    full = planner.plan_batch(scenes, cands, CFG.replace(scene_chunk=3))
    two = planner.plan_batch(scenes, cands, CFG.replace(scene_chunk=2))  # padded last chunk
    np.testing.assert_array_equal(two.best_index, full.best_index)
    np.testing.assert_allclose(two.losses.total, full.losses.total, rtol=1e-6)
    np.testing.assert_array_equal(two.target_mask, full.target_mask)

    def temp_bytes(chunk):
        twelve = jax.tree.map(lambda a: np.concatenate([a] * 4), (scenes, cands))
        lowered = jax.jit(planner.pipeline.plan_batch_unchecked).lower(
            *twelve, CFG.replace(scene_chunk=chunk))
        return lowered.compile().memory_analysis().temp_size_in_bytes

    # 12 scenes one at a time need a fraction of the working memory of 12 together.
    assert temp_bytes(1) < temp_bytes(12) / 4
