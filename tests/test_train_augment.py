"""Augmentation properties, the representative point against NumPy, the losses."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train.augment import (
    AugmentConfig,
    apply_similarity,
    augment,
    random_similarity,
    random_warp,
    warp_coordinate,
)
from train.losses import affordance_loss, masked_bce, representative_point


def _random_poses(rng, b):
    q, _ = np.linalg.qr(rng.normal(size=(b, 3, 3)))
    q *= np.sign(np.linalg.det(q))[:, None, None]
    poses = np.tile(np.eye(4, dtype=np.float32), (b, 1, 1))
    poses[:, :3, :3] = q
    poses[:, :3, 3] = rng.normal(size=(b, 3)) * 0.1
    return jnp.asarray(poses, jnp.float32)


def test_similarity_is_a_rotation_scale_translation_and_consistent():
    rng = np.random.default_rng(0)
    pts = jnp.asarray(rng.normal(size=(20, 3)), jnp.float32)
    poses = _random_poses(rng, 4)
    rep = jnp.asarray([0.1, -0.2, 0.05])
    cfg = AugmentConfig()
    for seed in range(3):
        s, rot, t = random_similarity(jax.random.PRNGKey(seed), cfg)
        np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-5)
        assert float(jnp.linalg.det(rot)) == pytest.approx(1.0, abs=1e-5)
        assert cfg.scale_lo <= float(s) <= cfg.scale_hi
        assert float(t[0]) == float(t[1]) == float(t[2]) and abs(float(t[0])) <= cfg.translate
        p2, poses2, rep2 = apply_similarity(s, rot, t, pts, poses, rep)
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
        d2 = np.linalg.norm(p2[:, None] - p2[None], axis=-1)
        np.testing.assert_allclose(d2, float(s) * d, rtol=1e-4, atol=1e-5)
        # Poses stay rigid, and points keep their place relative to each grasp (up to the scale).
        r2 = poses2[:, :3, :3]
        np.testing.assert_allclose(np.einsum("bij,bkj->bik", r2, r2), np.tile(np.eye(3), (4, 1, 1)),
                                   atol=1e-5)
        local = jnp.einsum("bji,bnj->bni", poses[:, :3, :3], pts[None] - poses[:, None, :3, 3])
        local2 = jnp.einsum("bji,bnj->bni", r2, p2[None] - poses2[:, None, :3, 3])
        np.testing.assert_allclose(local2, float(s) * local, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(rep2, float(s) * rot @ rep + t, atol=1e-6)


def _object(rng, n=400, radius=0.12, offset=(0.4, -0.3, 0.05)):
    """A metre-scale object away from the origin, with padding (the unit frame must use the
    mask)."""
    pts = rng.normal(size=(n, 3)) * radius / 2.5 + np.asarray(offset)
    mask = np.ones(n, bool)
    mask[-50:] = False
    pts[-50:] = 10.0  # padding far away: it must not move the frame
    return jnp.asarray(pts, jnp.float32), jnp.asarray(mask)


def _unit_frame_numpy(pts, mask):
    p = np.asarray(pts, np.float64)[np.asarray(mask)]
    c = p.mean(0)
    return c, np.linalg.norm(p - c, axis=1).max()


def test_rotation_only_preserves_distances_and_disabled_is_identity():
    rng = np.random.default_rng(1)
    pts, mask = _object(rng)
    poses = _random_poses(rng, 3)
    rep = jnp.asarray([0.4, -0.3, 0.1])
    rigid = AugmentConfig(scale_lo=1.0, scale_hi=1.0, translate=0.0, jitter_sigma=0.0,
                          max_dropout=0.0, rotate_axes=(0, 1, 2))
    p2, m2, poses2, rep2 = augment(jax.random.PRNGKey(3), pts, mask, poses, rep, rigid)
    np.testing.assert_array_equal(np.asarray(m2), np.asarray(mask))
    v = np.asarray(mask)
    d = np.linalg.norm(pts[v][:, None] - pts[v][None], axis=-1)
    np.testing.assert_allclose(np.linalg.norm(p2[v][:, None] - p2[v][None], axis=-1), d, atol=1e-5)
    # The rotation is about the valid points' centre: the centre stays, in metres.
    c, _ = _unit_frame_numpy(pts, mask)
    np.testing.assert_allclose(np.asarray(p2)[v].mean(0), c, atol=1e-5)
    # Points keep their place relative to each grasp and to the representative point.
    local = jnp.einsum("bji,bnj->bni", poses[:, :3, :3], pts[None] - poses[:, None, :3, 3])
    local2 = jnp.einsum("bji,bnj->bni", poses2[:, :3, :3], p2[None] - poses2[:, None, :3, 3])
    np.testing.assert_allclose(local2[:, v], local[:, v], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(p2[v] - rep2, axis=1),
                               np.linalg.norm(pts[v] - rep, axis=1), atol=1e-5)
    out = augment(jax.random.PRNGKey(3), pts, mask, poses, rep, AugmentConfig(enabled=False))
    assert out[0] is pts and out[1] is mask and out[2] is poses


def test_default_rotation_is_about_z_only():
    rng = np.random.default_rng(4)
    pts, mask = _object(rng)
    cfg = AugmentConfig(scale_lo=1.0, scale_hi=1.0, translate=0.0, jitter_sigma=0.0,
                        max_dropout=0.0, perturb_sigma=0.0)
    assert cfg.rotate_axes == (2,)
    p2, *_ = augment(jax.random.PRNGKey(5), pts, mask, _random_poses(rng, 1), jnp.zeros(3), cfg)
    np.testing.assert_allclose(np.asarray(p2)[np.asarray(mask), 2],
                               np.asarray(pts)[np.asarray(mask), 2], atol=1e-6)


def test_jitter_is_relative_to_the_unit_radius():
    """docs/spec.md#4's sigma 0.01 / clip 0.05 are fractions of the max radius, not metres: the
    regression the affordance issue found (jitter 7x too large in the model's frame)."""
    rng = np.random.default_rng(0)
    for radius in (0.05, 0.3):
        pts, mask = _object(rng, n=2000, radius=radius)
        _, r = _unit_frame_numpy(pts, mask)
        cfg = AugmentConfig(scale_lo=1.0, scale_hi=1.0, rotate_axes=(), perturb_sigma=0.0,
                            translate=0.0, max_dropout=0.0)
        p2, *_ = augment(jax.random.PRNGKey(1), pts, mask, _random_poses(rng, 1), jnp.zeros(3), cfg)
        delta = (np.asarray(p2, np.float64) - np.asarray(pts, np.float64))[np.asarray(mask)] / r
        assert np.std(delta) == pytest.approx(0.01, rel=0.05)
        assert np.abs(delta).max() <= 0.05 + 1e-4
        big = AugmentConfig(scale_lo=1.0, scale_hi=1.0, rotate_axes=(), perturb_sigma=0.0,
                            translate=0.0, max_dropout=0.0, jitter_sigma=1.0, jitter_clip=0.05)
        p3, *_ = augment(jax.random.PRNGKey(2), pts, mask, _random_poses(rng, 1), jnp.zeros(3), big)
        delta = (np.asarray(p3, np.float64) - np.asarray(pts, np.float64))[np.asarray(mask)] / r
        assert np.abs(delta).max() == pytest.approx(0.05, rel=1e-3)


def test_dropout_masks_points_and_keeps_the_normalisation():
    rng = np.random.default_rng(3)
    pts, mask = _object(rng, n=1024)
    c, r = _unit_frame_numpy(pts, mask)
    drop = AugmentConfig(scale_lo=1.0, scale_hi=1.0, rotate_axes=(), perturb_sigma=0.0,
                         translate=0.0, jitter_sigma=0.0, max_dropout=0.875)
    fractions = []
    for seed in range(8):
        p3, m3, _, _ = augment(jax.random.PRNGKey(seed), pts, mask, _random_poses(rng, 1),
                               jnp.zeros(3), drop)
        m3 = np.asarray(m3)
        np.testing.assert_allclose(np.asarray(p3), np.asarray(pts), atol=1e-5)  # nothing moves
        assert not (m3 & ~np.asarray(mask)).any() and m3[0]  # padding stays out, point 0 stays in
        fractions.append(1 - m3.sum() / np.asarray(mask).sum())
        c3 = np.asarray(pts, np.float64)[m3].mean(0)
        assert np.linalg.norm(c3 - c) / r < 0.12  # copies of point 0 moved it by up to 0.58
    assert 0.05 < max(fractions) <= 0.9


def test_augment_config_rejects_settings_outside_the_unit_frame():
    with pytest.raises(ValueError, match="augment.jitter_clip"):
        AugmentConfig(jitter_clip=1.0)
    with pytest.raises(ValueError, match="augment.scale_lo"):
        AugmentConfig(scale_lo=0.0)
    with pytest.raises(ValueError, match="augment.rotate_axes"):
        AugmentConfig(rotate_axes=(3,))
    with pytest.raises(ValueError, match="augment.max_dropout"):
        AugmentConfig(max_dropout=1.0)
    with pytest.raises(ValueError, match="augment.warp"):
        AugmentConfig(warp=0.9)
    with pytest.raises(ValueError, match="augment.warp_segments"):
        AugmentConfig(warp_segments=0)


def _rep_numpy(c, y, m):
    c, y = c[m], y[m].astype(bool)
    if y.all() or not y.any():
        return None
    cost = np.linalg.norm(c - c[y].mean(0), axis=1) - np.linalg.norm(c - c[~y].mean(0), axis=1)
    return c[np.argmin(cost)]


def test_representative_point_matches_numpy():
    rng = np.random.default_rng(2)
    fn = jax.jit(jax.vmap(representative_point))
    c = rng.normal(size=(6, 10, 3)).astype(np.float32)
    y = (rng.uniform(size=(6, 10)) < 0.4).astype(np.float32)
    m = rng.uniform(size=(6, 10)) < 0.8
    y[4] = 1.0  # all positive
    y[5] = 0.0  # all negative
    m[:, 0] = True
    u, has = fn(jnp.asarray(c), jnp.asarray(y), jnp.asarray(m))
    for i in range(6):
        ref = _rep_numpy(c[i], y[i], m[i])
        assert bool(has[i]) == (ref is not None)
        if ref is not None:
            np.testing.assert_allclose(np.asarray(u[i]), ref, atol=1e-6)


def test_losses_respect_masks():
    logits = jnp.array([[2.0, -1.0, 50.0]])
    labels = jnp.array([[1.0, 0.0, 0.0]])
    mask = jnp.array([[True, True, False]])
    ref = (np.log1p(np.exp(-2.0)) + np.log1p(np.exp(-1.0))) / 2
    assert float(masked_bce(logits, labels, mask)) == pytest.approx(ref, rel=1e-5)
    aff = jnp.array([[0.5, 0.5], [1.0, 0.0]])
    pts = jnp.array([[[0.0, 0, 0], [2, 0, 0]], [[0, 0, 0], [1, 1, 1]]])
    rep = jnp.array([[1.0, 1, 0], [5, 5, 5]])
    ones = jnp.ones(2)
    assert float(affordance_loss(aff, pts, rep, jnp.array([True, False]), ones)) == pytest.approx(
        1.0)
    assert float(affordance_loss(aff, pts, rep, jnp.array([False, False]), ones)) == 0.0
    # In the unit frame: squared distances scale with the cloud's 1 / radius, squared.
    scale = jnp.array([4.0, 1.0])
    both = jnp.array([True, True])
    centroids = np.einsum("pn,pnc->pc", np.asarray(aff), np.asarray(pts))
    ref = np.mean(np.sum((centroids - np.asarray(rep)) ** 2, axis=1) * np.asarray(scale) ** 2)
    assert float(affordance_loss(aff, pts, rep, both, scale)) == pytest.approx(ref, rel=1e-6)


def test_warp_matches_numpy_interp_and_fixes_the_ends():
    rng = np.random.default_rng(3)
    for k in (1, 3, 4):
        slopes = rng.uniform(0.5, 2.0, size=k)
        slopes *= k / slopes.sum()
        knots = np.linspace(-1, 1, k + 1)
        values = np.concatenate([[-1.0], -1.0 + np.cumsum(slopes * 2.0 / k)])
        c = np.concatenate([rng.uniform(-1, 1, 50), knots, [-1.3, 1.2]])   # knots, ends, outside
        want = np.interp(c, knots, values)
        want[-2] = -1.0 - 0.3 * slopes[0]
        want[-1] = 1.0 + 0.2 * slopes[-1]
        got = warp_coordinate(jnp.asarray(c, jnp.float32), jnp.asarray(slopes, jnp.float32))
        np.testing.assert_allclose(got, want, atol=1e-5)
        assert abs(float(got[50]) + 1) < 1e-6 and abs(float(got[50 + k]) - 1) < 1e-5


def test_warp_moves_points_grasps_and_rep_point_by_one_map():
    rng = np.random.default_rng(4)
    pts, mask = _object(rng)
    poses = _random_poses(rng, 6)
    # Grasps and the representative point placed on cloud points must stay on the warped points.
    poses = poses.at[:, :3, 3].set(pts[:6])
    rep = pts[7]
    cfg = AugmentConfig(warp=1.6, rotate_axes=(), perturb_sigma=0.0, scale_lo=1.0, scale_hi=1.0,
                        translate=0.0, jitter_sigma=0.0, max_dropout=0.0)
    out, _, poses2, rep2 = augment(jax.random.PRNGKey(5), pts, mask, poses, rep, cfg)
    np.testing.assert_allclose(poses2[:, :3, 3], out[:6], atol=1e-6)
    np.testing.assert_allclose(rep2, out[7], atol=1e-6)
    np.testing.assert_array_equal(poses2[:, :3, :3], poses[:, :3, :3])     # rotations stay rigid
    assert float(jnp.max(jnp.abs(out[mask] - pts[mask]))) > 1e-3           # it did warp
    # The warp keeps the order of points along z (monotone) and the unit frame's z range.
    c, r = _unit_frame_numpy(pts, mask)
    valid = np.asarray(mask)
    z, z2 = (np.asarray(pts)[valid, 2] - c[2]) / r, (np.asarray(out)[valid, 2] - c[2]) / r
    np.testing.assert_array_equal(np.argsort(z, kind="stable"), np.argsort(z2, kind="stable"))
    axes, slopes = random_warp(jax.random.PRNGKey(0), cfg)
    np.testing.assert_allclose(axes @ axes.T, np.eye(2), atol=1e-6)
    np.testing.assert_allclose(np.sum(slopes, axis=1), [cfg.warp_segments] * 2, rtol=1e-5)
    assert float(slopes.min()) >= 1 / cfg.warp / 1.6 and float(slopes.max()) <= cfg.warp * 1.6
    # Off by default: the augmentation's random streams and outputs are those without a warp.
    base = AugmentConfig()
    a = augment(jax.random.PRNGKey(5), pts, mask, poses, rep, base)
    b = augment(jax.random.PRNGKey(5), pts, mask, poses, rep, AugmentConfig(warp=1.0))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
