"""`plan_batch` over scenes sharded across devices equals the unsharded call (docs/spec.md#9); the
occlusion query with one scene's views split over devices (`PlannerConfig.view_devices`) is
bitwise the unsplit one, and so are Task-NBV's terms (`TaskNBVConfig.view_devices`) and the
voxel information gains (`view_gains(..., devices=)`).

CI has one CPU device, so the checks run in a subprocess with 4 host devices forced through
XLA_FLAGS (the flag must be set before JAX initialises).
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
    import planner

    assert len(jax.devices()) == 4, jax.devices()
    rng = np.random.default_rng(0)
    b, n, m = 8, 96, 64
    points = (rng.normal(size=(b, n, 3)) * 0.05).astype(np.float32)
    points -= points.mean(1, keepdims=True)
    affordance = np.exp(-((points - points[:, :1]) ** 2).sum(-1) / 0.002).astype(np.float32)
    mask = rng.random((b, n)) > 0.1
    mask[:, 0] = True
    obstacles = (rng.normal(size=(b, m, 3)) * 0.03 + [0.15, 0.0, 0.05]).astype(np.float32)
    obstacle_mask = np.ones((b, m), bool)
    config = planner.PlannerConfig(dbscan_eps=0.05)
    candidates = planner.candidate_views(32, config.view_radius, config.min_elevation_deg,
                                         config.max_elevation_deg)
    scenes = planner.Scene(points, affordance, mask, obstacles, obstacle_mask)

    expected = planner.plan_batch(scenes, candidates, config)
    mesh = Mesh(np.array(jax.devices()), ("scenes",))
    by_scene = NamedSharding(mesh, P("scenes"))
    sharded = planner.plan_batch(jax.device_put(scenes, by_scene), candidates, config)
    assert len(sharded.best_index.sharding.device_set) == 4, sharded.best_index.sharding
    np.testing.assert_array_equal(np.asarray(sharded.best_index), np.asarray(expected.best_index))
    np.testing.assert_allclose(np.asarray(sharded.losses.total),
                               np.asarray(expected.losses.total), rtol=1e-5, atol=1e-6)
    print("ok")
    """
)


SPLIT_VIEWS = textwrap.dedent(
    """
    import sys
    import jax, numpy as np
    import planner
    from planner.sharding import split_views
    sys.path.insert(0, "tests")
    from occlusion_scenes import hard_scene

    assert len(jax.devices()) == 4, jax.devices()
    pos, x, o, omask = hard_scene(8, v=22)     # over 3 devices: blocks of 8, 8 and 6 + 2 copies
    assert len(pos) % 3
    groups = dict(view_group=4, target_group=7, slab=8)
    brute = lambda *a: planner.occlusion.brute_min_perp_distance(*a, view_chunk=4,
                                                                 obstacle_chunk=16)
    pruned = lambda *a: planner.occlusion.min_perp_distance(*a, **groups)
    two_level = lambda *a: planner.occlusion.min_perp_distance(*a, **groups, chunk=16,
                                                               first_level_views=0)
    for query in (brute, pruned, two_level):
        want = np.asarray(jax.jit(query)(pos, x, o, omask, 0.03))
        for devices in (3, 4):  # the last block filled (devices=1 is `query` itself)
            split = jax.jit(lambda *a: split_views(query, *a, devices=devices))
            np.testing.assert_array_equal(np.asarray(split(pos, x, o, omask, 0.03)), want)
    # Through the planner: plan_batch (vmapped scenes, chunks) with the views split over 2 devices.
    rng = np.random.default_rng(0)
    cloud = (rng.normal(size=(2, 60, 3)) * 0.03).astype(np.float32)
    z = rng.random((2, 60)).astype(np.float32)
    args = (planner.Scene(cloud, z, np.ones((2, 60), bool), np.stack([o, o]),
                          np.stack([omask, omask])), pos)
    config = planner.PlannerConfig(percentile=50.0, dbscan_eps=0.1)
    one = planner.plan_batch(*args, config)
    two = planner.plan_batch(*args, config.replace(view_devices=2))
    np.testing.assert_array_equal(np.asarray(two.best_index), np.asarray(one.best_index))
    for a, b in zip(two.losses, one.losses):   # two programs: XLA may round the sums apart
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=0)
    # A swept (traced, batched) cylinder radius through the split query.
    radii = config.replace(cylinder_radius=np.array([0.01, 0.03, 0.06], np.float32))
    one = planner.plan_batch(*args, radii, sweep=("cylinder_radius",))
    two = planner.plan_batch(*args, radii.replace(view_devices=2), sweep=("cylinder_radius",))
    np.testing.assert_array_equal(np.asarray(two.best_index), np.asarray(one.best_index))
    np.testing.assert_allclose(np.asarray(two.losses.occ), np.asarray(one.losses.occ), rtol=1e-6)
    print("ok")
    """
)


VOXEL_SPLIT = textwrap.dedent(
    """
    import jax, numpy as np
    import planner
    from jaxgrasp.world import camera
    from planner import task_nbv, voxels

    assert len(jax.devices()) == 4, jax.devices()
    rng = np.random.default_rng(0)
    logit = lambda p: np.log(p / (1 - p))
    grid = voxels.empty_grid(np.zeros(3), size=12, extent=0.3)
    steps = rng.choice([-2, -1, 0, 0, 1, 2], 12 ** 3)
    log_odds = np.where(steps > 0, steps * logit(0.7), -steps * logit(0.4)).astype(np.float32)
    grid = grid._replace(log_odds=jax.numpy.asarray(log_odds.reshape((12,) * 3)))
    cam = voxels.depth_camera(camera.Intrinsics(16, 12, 10.0, 10.0, 7.5, 5.5))
    lo, hi = np.full(3, -0.1, np.float32), np.full(3, 0.1, np.float32)
    points = rng.uniform(-0.1, 0.1, (400, 3)).astype(np.float32)
    z = rng.random(400).astype(np.float32)
    scene = planner.Scene(points, z, np.ones(400, bool))
    settings = dict(rays=(6, 5), sigma=0.1)
    gains = jax.jit(voxels.view_gains, static_argnames="devices")
    # 1 view; 5 and 19 (a view copied to fill the last block of 2 and 3 devices; 19 over a chunk
    # of voxels.VIEWS_PER_STEP views); 45 (over task_nbv.VIEWS_PER_STEP).
    for r in (1, 5, 19, 45):
        dirs = rng.normal(size=(r, 3))
        positions = (0.6 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)).astype(np.float32)
        weight = rng.random(12 ** 3).astype(np.float32)
        want = voxels.view_gains(grid, positions, np.zeros(3), lo, hi, cam, weight)
        views = planner.Views(positions, np.zeros(3), lo, hi, cam)
        terms = [planner.task_gains(scene, grid, views, planner.TaskNBVConfig(**settings), unknown)
                 for unknown in (False, True)]
        assert all(np.asarray(t.rear).any() for t in terms) and np.asarray(terms[1].unknown).all()
        assert np.asarray(want.rear_side).all() and np.asarray(want.weighted_entropy).all()
        for devices in (2, 3):
            got = voxels.view_gains(grid, positions, np.zeros(3), lo, hi, cam, weight,
                                    devices=devices)
            for a, b in zip(got, want):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
            config = planner.TaskNBVConfig(**settings, view_devices=devices)
            for unknown, t in zip((False, True), terms):
                got = planner.task_gains(scene, grid, views, config, unknown)
                for a, b in zip(got, t):
                    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # New grids, weights and fields reuse the split programs: nothing is traced per call
    # (jax.monitoring's trace events, JAX's public API).
    traces = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, duration, **kw: traces.append(event)
        if event == "/jax/core/compile/jaxpr_trace_duration" else None)
    grid = grid._replace(log_odds=grid.log_odds[::-1])
    new = (np.ones(3, np.float32) * 0.01, weight[::-1],
           planner.Scene(points[::-1], z[::-1], scene.mask),
           planner.TaskNBVConfig(rays=(6, 5), view_devices=3, sigma=0.05))
    jax.block_until_ready(new[2])
    del traces[:]
    voxels.view_gains(grid, positions, new[0], lo, hi, cam, new[1], devices=3)
    planner.task_gains(new[2], grid, views, new[3], True)
    assert not traces, traces
    voxels.view_gains(grid, positions[:7], new[0], lo, hi, cam, new[1], devices=3)   # R = 7: new
    assert traces                            # the control: new shapes are traced
    print("ok")
    """
)


def _run_on_four_host_devices(script):
    env = dict(
        os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu"
    )
    root = Path(__file__).resolve().parents[1]
    env["PYTHONPATH"] = os.pathsep.join([str(root), env.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                         timeout=600, cwd=root)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]


def test_plan_batch_sharded_over_host_devices_matches_unsharded():
    _run_on_four_host_devices(SCRIPT)


def test_views_split_over_host_devices_are_bitwise_the_unsplit_query():
    _run_on_four_host_devices(SPLIT_VIEWS)


def test_voxel_gains_split_over_host_devices_are_bitwise_the_unsplit_ones():
    _run_on_four_host_devices(VOXEL_SPLIT)
