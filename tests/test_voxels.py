"""The occupancy grid (`planner.voxels`): depth integration, visibility, rays and the entropy
and rear-side information gains, against NumPy brute force."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.world import camera, scene, shapes
from jaxgrasp.world import episode as world_episode
from planner import voxels

TINY = camera.Intrinsics(8, 6, 5.0, 5.0, 3.5, 2.5)


def _logit(p):
    return math.log(p / (1 - p))


def _integrate_numpy(log_odds, origin, voxel, depth, pose, intr):
    """One voxel at a time: project its centre, compare with the measured depth."""
    out = log_odds.astype(np.float64).copy()
    s = log_odds.shape[0]
    h, w = depth.shape
    band = 0.5 * math.sqrt(3) * voxel
    for i in range(s):
        for j in range(s):
            for k in range(s):
                c = origin + voxel * (np.array([i, j, k]) + 0.5)
                x, y, z = (c - pose[:3, 3]) @ pose[:3, :3]
                if z <= 0:
                    continue
                u = int(np.round(intr.fx * x / z + intr.cx))
                v = int(np.round(intr.fy * y / z + intr.cy))
                if not (0 <= u < w and 0 <= v < h):
                    continue
                d = depth[v, u]
                if d > 0 and abs(z - d) <= band:
                    out[i, j, k] += _logit(voxels.P_HIT)
                elif d == 0 or z < d - band:
                    out[i, j, k] += _logit(voxels.P_MISS)
                out[i, j, k] = min(max(out[i, j, k], _logit(voxels.P_MIN)), _logit(voxels.P_MAX))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_integrate_matches_numpy_per_voxel(seed):
    rng = np.random.default_rng(seed)
    grid = voxels.empty_grid(np.zeros(3), size=4, extent=0.4)
    grid = grid._replace(log_odds=jnp.asarray(rng.uniform(-2.5, 3.0, (4, 4, 4)), jnp.float32))
    eye = rng.normal(size=3)
    eye = 0.5 * eye / np.linalg.norm(eye) + [0, 0, 0.3]
    pose = camera.look_at_pose(eye, rng.uniform(-0.05, 0.05, 3))
    depth = rng.uniform(0.2, 0.9, (TINY.height, TINY.width)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.3] = 0.0
    got = voxels.integrate_depth(grid, depth, pose.astype(np.float32), voxels.depth_camera(TINY))
    want = _integrate_numpy(np.asarray(grid.log_odds), np.asarray(grid.origin),
                            float(grid.voxel), depth, pose, TINY)
    np.testing.assert_allclose(np.asarray(got.log_odds), want, atol=1e-5)


def test_integrate_a_plane_seen_from_above():
    # Grid voxels of 0.1 m with centres at z = -0.15, -0.05, 0.05, 0.15; the plane z = -0.05.
    grid = voxels.empty_grid(np.zeros(3), size=4, extent=0.4)
    pose = camera.look_at_pose([0, 0, 1.0], [0, 0, 0])
    intr = camera.Intrinsics(64, 64, 20.0, 20.0, 31.5, 31.5)
    depth = np.full((64, 64), 1.05, np.float32)  # camera z of the plane
    got = np.asarray(voxels.integrate_depth(grid, depth, pose.astype(np.float32),
                                            voxels.depth_camera(intr)).log_odds)
    np.testing.assert_allclose(got[:, :, 2:], _logit(voxels.P_MISS), atol=1e-6)
    np.testing.assert_allclose(got[:, :, 1], _logit(voxels.P_HIT), atol=1e-6)
    np.testing.assert_allclose(got[:, :, 0], 0.0, atol=1e-6)  # behind the surface: unknown
    # Repeated views saturate at the clamp.
    g = grid
    for _ in range(20):
        g = voxels.integrate_depth(g, depth, pose.astype(np.float32), voxels.depth_camera(intr))
    np.testing.assert_allclose(np.asarray(g.log_odds)[:, :, 1], _logit(voxels.P_MAX), atol=1e-5)
    np.testing.assert_allclose(np.asarray(g.log_odds)[:, :, 3], _logit(voxels.P_MIN), atol=1e-5)


def test_visibility_is_the_exclusive_product():
    p = np.random.default_rng(0).random((5, 7))
    p[0] = 1.0  # an opaque first sample hides the rest
    want = np.array([[np.prod(1 - row[:k]) for k in range(7)] for row in p])
    np.testing.assert_allclose(np.asarray(voxels.visibility(jnp.asarray(p))), want, atol=1e-6)
    assert np.asarray(voxels.visibility(jnp.asarray(p)))[0, 1:].max() == 0


def _random_rays(rng, cells, q=6, k=9):
    index = rng.integers(0, cells, (q, k))
    index[0, 3:6] = index[0, 2]  # the same voxel met again: counted once by the rear-side gain
    valid = rng.random((q, k)) < 0.8
    return voxels.Rays(jnp.asarray(np.where(valid, index, 0), jnp.int32), jnp.asarray(valid))


def _gains_numpy(index, valid, prob, weight, in_box, updated):
    """docs/spec.md#10 by loops: entropy IG, and rear-side IG with occupied p > 0.5 and unknown
    = never updated (`updated` [S^3] bool False)."""
    entropy, marks = 0.0, set()
    for row, ok in zip(index, valid):
        seen_free = 1.0
        first = None
        for k, (i, v) in enumerate(zip(row, ok)):
            p = prob[i] if v else 0.0
            if v:
                h = 0.0 if p in (0.0, 1.0) else -(p * np.log(p) + (1 - p) * np.log(1 - p))
                entropy += seen_free * h * weight[i]
            seen_free *= 1 - p
            if v and p > 0.5 and first is None:
                first = k
        if first is not None and first > 0 and ok[first - 1]:
            cell = row[first - 1]
            if not updated[cell] and in_box[cell]:
                marks.add(int(cell))
    return entropy, len(marks)


@pytest.mark.parametrize("seed", range(4))
def test_entropy_and_rear_side_gains_match_numpy(seed):
    rng = np.random.default_rng(seed)
    cells = 27
    # Log-odds of voxels updated by hits and misses (one hit: p 0.7 is occupied), and some never
    # updated (exactly 0, p 0.5: unknown).
    steps = rng.choice([-2, -1, 0, 0, 0, 1, 2], cells)
    log_odds = np.where(steps > 0, steps * _logit(0.7), -steps * _logit(0.4)).astype(np.float32)
    updated = steps != 0
    prob = 1 / (1 + np.exp(-log_odds.astype(np.float64)))
    in_box = rng.random(cells) < 0.7
    weight = in_box * rng.random(cells)
    rays = _random_rays(rng, cells)
    want_h, want_rear = _gains_numpy(np.asarray(rays.index), np.asarray(rays.valid), prob,
                                     weight, in_box, updated)
    got_h = voxels.entropy_gain(rays, jnp.asarray(prob, jnp.float32),
                                jnp.asarray(weight, jnp.float32))
    got_rear = voxels.rear_side_gain(rays, jnp.asarray(log_odds), jnp.asarray(in_box))
    assert float(got_h) == pytest.approx(want_h, rel=1e-4, abs=1e-6)
    assert float(got_rear) == want_rear


def test_rays_cross_the_grid_and_known_space_has_no_rear_side_gain():
    grid = voxels.empty_grid(np.zeros(3), size=6, extent=0.3)
    cam = voxels.depth_camera(TINY)
    lo, hi = jnp.full(3, -0.1), jnp.full(3, 0.1)
    # One ray through the centre of the box's image, straight down off the voxel boundaries: it
    # walks one (i, j) column through every z layer, top to bottom.
    rays = voxels.view_rays(jnp.array([0.01, 0.01, 1.0]), jnp.array([0.01, 0.01, 0.0]),
                            lo + 0.01, hi + 0.01, grid, cam, (1, 1))
    index, valid = np.asarray(rays.index), np.asarray(rays.valid)
    for row, ok in zip(index, valid):
        ijk = np.stack(np.unravel_index(row[ok], (6, 6, 6)), 1)
        assert len(set(map(tuple, ijk[:, :2]))) == 1
        assert list(ijk[:, 2]) == sorted(ijk[:, 2], reverse=True)
        assert set(ijk[:, 2]) == set(range(6))
    free = grid._replace(log_odds=jnp.full((6, 6, 6), _logit(0.12), jnp.float32))  # all known
    scores = voxels.view_gains(free, jnp.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.2]]), jnp.zeros(3),
                                lo, hi, cam, jnp.ones(216))
    assert np.all(np.asarray(scores[2]) == 0)  # nothing unknown behind a surface
    prior = voxels.view_gains(grid, jnp.array([[0.0, 0.0, 1.0]]), jnp.zeros(3), lo, hi, cam,
                               jnp.ones(216))
    full = grid._replace(log_odds=jnp.full((6, 6, 6), _logit(0.97), jnp.float32))
    opaque = voxels.view_gains(full, jnp.array([[0.0, 0.0, 1.0]]), jnp.zeros(3), lo, hi, cam,
                                jnp.ones(216))
    # Occupied voxels hide what lies behind them and carry little entropy.
    assert float(prior[0][0]) > float(opaque[0][0]) > 0 and float(opaque[2][0]) == 0


def test_view_gains_is_the_per_view_gain():
    rng = np.random.default_rng(3)
    grid = voxels.empty_grid(np.zeros(3), size=5, extent=0.3)
    grid = grid._replace(log_odds=jnp.asarray(rng.normal(0, 2, (5, 5, 5)), jnp.float32))
    cam = voxels.depth_camera(TINY)
    lo, hi = jnp.full(3, -0.08), jnp.full(3, 0.1)
    positions = jnp.asarray(rng.normal(size=(3, 3)) * 0.2 + [0, 0, 0.6], jnp.float32)
    weights = jnp.asarray(rng.random(125), jnp.float32)
    h, hw, rear = voxels.view_gains(grid, positions, jnp.zeros(3), lo, hi, cam, weights)
    prob = voxels.probability(grid).reshape(-1)
    box = voxels.in_box(grid, lo, hi)
    for r in range(3):
        rays = voxels.view_rays(positions[r], jnp.zeros(3), lo, hi, grid, cam)
        assert float(h[r]) == pytest.approx(float(voxels.entropy_gain(rays, prob, box * 1.0)),
                                            rel=1e-5)
        assert float(hw[r]) == pytest.approx(
            float(voxels.entropy_gain(rays, prob, box * weights)), rel=1e-5)
        assert float(rear[r]) == float(voxels.rear_side_gain(rays, grid.log_odds.reshape(-1), box))


def test_affordance_weights_match_numpy():
    rng = np.random.default_rng(0)
    grid = voxels.empty_grid(np.zeros(3), size=4, extent=0.2)
    points = rng.uniform(-0.1, 0.1, (30, 3)).astype(np.float32)
    z = rng.random(30).astype(np.float32)
    mask = rng.random(30) < 0.8
    got = voxels.affordance_weights(grid, points, z, mask, 0.03, chunk=16, support=30)
    centres = np.asarray(voxels.voxel_centres(grid)).reshape(-1, 3)
    zz = np.where(mask, z, 0) / z[mask].max()
    want = [max(zz[j] * np.exp(-np.sum((c - points[j]) ** 2) / (2 * 0.03 ** 2)) for j in range(30))
            for c in centres]
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-7)


def test_after_one_depth_view_the_ig_gains_differ_and_the_rear_side_favours_the_far_side():
    intr = camera.Intrinsics().scaled(0.2)
    sc = scene.Scene((shapes.make_object("cup", 3),))
    poses = world_episode.recorded_poses(sc.centre, 9)
    first = 1                                            # a low ring view
    view = scene.observe(sc, poses[first], intr)
    lo = view.points[view.object_index == 0].min(0) - 0.03
    hi = view.points[view.object_index == 0].max(0) + 0.03
    grid = voxels.empty_grid((lo + hi) / 2, 24, 0.3)
    cam = voxels.depth_camera(intr)
    grid = voxels.integrate_depth(grid, view.image.depth, poses[first].astype(np.float32), cam)
    positions = poses[:, :3, 3].astype(np.float32)
    gains = voxels.view_gains(grid, positions, sc.centre.astype(np.float32), lo, hi, cam,
                              jnp.ones(grid.log_odds.size))
    rear, entropy = np.asarray(gains.rear_side), np.asarray(gains.entropy)
    assert (rear > 0).sum() >= 3 and len(np.unique(rear)) >= 3
    assert (entropy > 0).all() and len(np.unique(np.round(entropy, 3))) >= 3
    # The view opposite the first one sees the most of its rear side; the first one sees none.
    ring = [i for i in range(1, 9) if abs(poses[i, 2, 3] - poses[first, 2, 3]) < 1e-6]
    azimuth = lambda i: np.arctan2(*(poses[i, 1::-1, 3] - sc.centre[1::-1]))
    opposite = max(ring, key=lambda i: abs(np.angle(np.exp(1j * (azimuth(i) - azimuth(first))))))
    assert rear[opposite] > rear[first] == 0
