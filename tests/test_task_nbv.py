"""Task-NBV (`planner.task_nbv`) against loops over rays in NumPy, and its behaviour on a real
depth view: the rear side of the seen task part wins, weights are traced, bad settings named."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fakes import count_traces

import planner
from jaxgrasp.world import camera
from planner import Scene, Views, task_nbv, voxels
from planner.bench.outcomes import load_benchmark
from planner.config import sweep_axes


def _logit(p):
    return float(np.log(p / (1 - p)))


def _terms_numpy(index, valid, log_odds, weight, target=None):
    """The module docstring by loops: rear = sum of weights over the distinct unknown voxels just
    before a ray's first occupied one; unknown = sum of P_v(x) [unknown] w(x)."""
    marks, seen = {}, 0.0
    for row, ok in zip(index, valid):
        free = 1.0
        for k, (i, v) in enumerate(zip(row, ok)):
            if not v:
                continue
            p = 1 / (1 + np.exp(-log_odds[i]))
            if log_odds[i] == 0:
                seen += free * weight[i]
            free *= 1 - p
        occupied = [k for k, (i, v) in enumerate(zip(row, ok)) if v and log_odds[i] > 0]
        if occupied and occupied[0] > 0 and (target is None or target[row[occupied[0]]]):
            k = occupied[0] - 1
            if ok[k] and log_odds[row[k]] == 0:
                marks[int(row[k])] = weight[row[k]]
    return sum(marks.values()), seen


@pytest.mark.parametrize("seed", range(4))
def test_terms_match_loops_over_rays(seed):
    rng = np.random.default_rng(seed)
    cells = 27
    steps = rng.choice([-2, -1, 0, 0, 0, 1, 2], cells)
    log_odds = np.where(steps > 0, steps * _logit(0.7), -steps * _logit(0.4)).astype(np.float32)
    weight = rng.random(cells).astype(np.float32)
    index = rng.integers(0, cells, (6, 9))
    index[0, 3:6] = index[0, 2]                     # a voxel met again is counted once
    valid = rng.random((6, 9)) < 0.8
    rays = voxels.Rays(jnp.asarray(np.where(valid, index, 0), jnp.int32), jnp.asarray(valid))
    for target in (None, rng.random(cells) < 0.5):
        want_rear, want_unknown = _terms_numpy(np.where(valid, index, 0), valid, log_odds,
                                               weight, target)
        rear, unknown = task_nbv.view_terms(rays, jnp.asarray(log_odds), jnp.asarray(weight),
                                            None if target is None else jnp.asarray(target))
        assert float(rear) == pytest.approx(want_rear, rel=1e-5, abs=1e-7)
        assert float(unknown) == pytest.approx(want_unknown, rel=1e-4, abs=1e-7)


def test_target_voxels_mark_the_cells_of_valid_points_only():
    grid = voxels.empty_grid(np.zeros(3), size=4, extent=0.4)      # 0.1 m voxels from -0.2
    points = np.array([[-0.15, -0.15, -0.15], [0.05, 0.15, -0.05], [0.9, 0, 0], [0.0, 0, 0]],
                      np.float32)
    mask = np.array([True, True, True, False])
    got = np.asarray(task_nbv.target_voxels(grid, points, mask)).reshape(4, 4, 4)
    want = np.zeros((4, 4, 4), bool)
    want[0, 0, 0] = want[2, 3, 1] = True          # the far point is outside, the last masked
    np.testing.assert_array_equal(got, want)


def test_empty_grid_has_no_rear_and_scores_of_zero_terms_are_zero():
    grid = voxels.empty_grid(np.zeros(3), size=8, extent=0.3)
    from jaxgrasp.world import camera

    cam = voxels.depth_camera(camera.Intrinsics().scaled(0.1))
    positions = np.array([[0.5, 0, 0.2], [0, 0.5, 0.2], [0, 0, 0.6]], np.float32)
    points = np.zeros((4, 3), np.float32)
    gains = planner.task_gains(Scene(points, np.ones(4, np.float32), np.ones(4, bool)), grid,
                               Views(positions, np.zeros(3), -0.1 * np.ones(3), 0.1 * np.ones(3),
                                     cam), unknown_term=True)
    assert np.all(np.asarray(gains.rear) == 0) and np.all(np.asarray(gains.unknown) > 0)
    scores = np.asarray(planner.task_nbv_scores(gains, planner.TaskNBVConfig(w_unknown=0.0)))
    np.testing.assert_array_equal(scores, 0.0)


def test_after_one_depth_view_the_far_side_of_the_task_part_wins():
    from jaxgrasp.world import camera, scene, shapes
    from jaxgrasp.world import episode as world_episode

    intr = camera.Intrinsics().scaled(0.2)
    sc = scene.Scene((shapes.make_object("cup", 3),))
    poses = world_episode.recorded_poses(sc.centre, 9)
    first = 1
    view = scene.observe(sc, poses[first], intr)
    pts = view.points[view.object_index == 0].astype(np.float32)
    lo, hi = pts.min(0) - 0.03, pts.max(0) + 0.03
    grid = voxels.empty_grid((lo + hi) / 2, 24, 0.3)
    cam = voxels.depth_camera(intr)
    grid = voxels.integrate_depth(grid, view.image.depth, poses[first].astype(np.float32), cam)
    positions = poses[:, :3, 3].astype(np.float32)
    # Affordance 1 everywhere: the rear term is the rear-side IG weighted by a field that is ~1
    # near the cloud; it is 0 from the first view and largest from the far side.
    as_plain = planner.TaskNBVConfig(rays=(32, 24), target_surface_only=False)
    views = Views(positions, sc.centre.astype(np.float32), lo, hi, cam)
    everywhere = Scene(pts, np.ones(len(pts), np.float32), np.ones(len(pts), bool))
    gains = planner.task_gains(everywhere, grid, views, as_plain)
    rear = np.asarray(gains.rear)
    assert rear[first] == 0 and (rear > 0).sum() >= 3
    plain = np.asarray(voxels.view_gains(grid, positions, sc.centre.astype(np.float32), lo, hi,
                                         cam, jnp.ones(grid.log_odds.size)).rear_side)
    assert np.argmax(rear) == np.argmax(plain)
    assert np.all(rear <= plain + 1e-4)             # weights <= 1 on the same marked voxels
    # Weighting by a field on one half of the cloud moves the gain to that half's rear.
    half = (pts[:, 0] > np.median(pts[:, 0])).astype(np.float32)
    weighted = planner.task_gains(everywhere._replace(affordance=half), grid, views, as_plain)
    assert np.asarray(weighted.rear).sum() < rear.sum()
    # Only rays that stop on the target's own surface: never more, and the first view still 0.
    own = np.asarray(planner.task_gains(everywhere, grid, views,
                                        planner.TaskNBVConfig(rays=(32, 24))).rear)
    assert np.all(own <= rear + 1e-4) and own[first] == 0 and np.argmax(own) == np.argmax(rear)
    # The rear term is the same whether A is evaluated at every voxel (with the unknown term) or
    # only at the voxels it marks (without).
    config = planner.TaskNBVConfig(rays=(32, 24))
    args = (everywhere._replace(affordance=half), grid, views, config)
    full, lean = planner.task_gains(*args, unknown_term=True), planner.task_gains(*args)
    np.testing.assert_allclose(np.asarray(lean.rear), np.asarray(full.rear), rtol=1e-5, atol=1e-6)
    assert np.all(np.asarray(lean.unknown) == 0) and np.asarray(full.unknown).max() > 0


def test_weights_are_traced_and_scores_scale_each_term_to_one():
    gains = planner.TaskGains(jnp.array([[0.0, 2.0, 4.0]]), jnp.array([[3.0, 0.0, 1.5]]))
    ws = (0.0, 0.3, 1.0)
    configs = [planner.TaskNBVConfig(w_unknown=w) for w in ws]
    planner.task_nbv_scores(gains, configs[0])
    with count_traces() as traces:
        for w, config in zip(ws, configs):
            got = np.asarray(planner.task_nbv_scores(gains, config))
            np.testing.assert_allclose(got, [[w * 1.0, 0.5, 1.0 + 0.5 * w]], rtol=1e-6)
    assert not traces
    with count_traces() as traces:          # the control: new shapes are traced
        planner.task_nbv_scores(planner.TaskGains(gains.rear[:, :2], gains.unknown[:, :2]),
                                configs[0])
    assert traces
    # A pytree like PlannerConfig: settings of a weight vmap as PlannerConfig's do.
    configs = planner.TaskNBVConfig(w_unknown=np.array(ws, np.float32))
    swept = jax.vmap(planner.task_nbv_scores, in_axes=(None, sweep_axes(configs, "w_unknown")))(
        gains, configs)
    np.testing.assert_allclose(swept[:, 0], [[w * 1.0, 0.5, 1.0 + 0.5 * w] for w in ws],
                               rtol=1e-6)


@pytest.mark.parametrize("field, value, message", [
    ("w_unknown", -0.1, "TaskNBVConfig.w_unknown: expected a number >= 0"),
    ("w_rear", -1, "TaskNBVConfig.w_rear: expected a number >= 0"),
    ("sigma", 0.0, "TaskNBVConfig.sigma: expected a number > 0"),
    ("support", 0, "TaskNBVConfig.support: expected an integer >= 1"),
    ("view_devices", 0, "TaskNBVConfig.view_devices: expected an integer >= 1"),
])
def test_bad_settings_are_named(field, value, message):
    with pytest.raises(ValueError, match=message):
        planner.TaskNBVConfig(**{field: value})


def test_sweeps_of_task_nbv_weights_are_lookups_of_the_stored_terms(tmp_path):
    from outcome_tables import make_outcome_folder

    from planner.bench import sweep

    outcomes = load_benchmark(make_outcome_folder(tmp_path / "o", episodes=6, views=8))
    fields = ["task_w_rear", "task_w_unknown"]
    settings = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.5], [0.3, 2.0]])
    best = sweep.best_indices(outcomes, fields, settings)
    gains, initial = outcomes.tables["task_gains"], outcomes.tables["initial_index"]
    for k, (wr, wu) in enumerate(settings):
        for e in range(6):
            scaled = [g / g.max() if g.max() > 0 else 0 * g for g in gains[e].astype(np.float64)]
            score = wr * scaled[0] + wu * scaled[1]
            score[initial[e]] = -np.inf
            assert best[k, e] in np.flatnonzero(np.isclose(score, score.max(), rtol=1e-6))
    only = sweep.best_indices(outcomes, ["task_w_unknown"], np.array([[0.0]]))
    np.testing.assert_array_equal(only[0], best[0])       # w_rear at its default 1
    with pytest.raises(ValueError, match="not both"):
        sweep.best_indices(outcomes, ["w1", "task_w_rear"], np.array([[0.5, 1.0]]))
    with pytest.raises(ValueError, match="TaskNBVConfig.w_unknown: expected a number >= 0"):
        sweep.parse_grid("task_w_unknown=-1:1:3")


def test_bad_inputs_are_named():
    grid = voxels.empty_grid(np.zeros(3), size=4, extent=0.3)
    from jaxgrasp.world import camera

    cam = voxels.depth_camera(camera.Intrinsics().scaled(0.1))
    pos = np.array([[0.5, 0, 0.2]], np.float32)
    pts = np.zeros((4, 3), np.float32)
    ok = (np.ones(4, np.float32), np.ones(4, bool))
    scene = Scene(pts, *ok)
    views = Views(pos, np.zeros(3), -np.ones(3) * 0.1, np.ones(3) * 0.1, cam)
    with pytest.raises(ValueError, match=r"^scene.affordance: expected shape \[4\]"):
        planner.task_gains(scene._replace(affordance=np.ones(3, np.float32)), grid, views)
    with pytest.raises(ValueError, match="^scene.points: contains NaN"):
        planner.task_gains(scene._replace(points=np.full((4, 3), np.nan, np.float32)), grid,
                           views)
    with pytest.raises(ValueError, match="^scene.mask: all entries are masked"):
        planner.task_gains(scene._replace(mask=np.zeros(4, bool)), grid, views)
    with pytest.raises(ValueError, match="^views.positions: expected shape"):
        planner.task_gains(scene, grid, views._replace(positions=np.zeros((2, 2), np.float32)))


def test_more_view_devices_than_the_host_has_are_named():
    """Task-NBV's and the voxel gains' device counts, as `PlannerConfig.view_devices`: named,
    with the way to get more (the split itself: tests/test_planner_sharding.py)."""
    grid = voxels.empty_grid(np.zeros(3), size=4, extent=0.2)
    cam = voxels.depth_camera(camera.Intrinsics(8, 6, 5.0, 5.0, 3.5, 2.5))
    lo, hi = np.full(3, -0.05, np.float32), np.full(3, 0.05, np.float32)
    positions = np.array([[0.0, 0.0, 0.5], [0.5, 0.0, 0.1]], np.float32)
    points, z = np.zeros((3, 3), np.float32), np.ones(3, np.float32)
    too_many = len(jax.local_devices()) + 1
    with pytest.raises(ValueError, match="TaskNBVConfig.view_devices.*jax_num_cpu_devices"):
        planner.task_gains(Scene(points, z, np.ones(3, bool)), grid,
                           Views(positions, np.zeros(3), lo, hi, cam),
                           planner.TaskNBVConfig(view_devices=too_many))
    with pytest.raises(ValueError, match="view_gains.devices.*jax_num_cpu_devices"):
        planner.view_gains(
            grid, positions, np.zeros(3), lo, hi, cam, np.zeros(64), devices=too_many
        )
    with pytest.raises(ValueError, match="view_gains.devices: expected an integer >= 1"):
        planner.view_gains(grid, positions, np.zeros(3), lo, hi, cam, np.zeros(64), devices=0)
