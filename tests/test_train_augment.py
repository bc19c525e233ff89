"""Augmentation properties, the representative point against NumPy, the losses."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train.augment import AugmentConfig, apply_similarity, augment, random_similarity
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
        np.testing.assert_allclose(np.einsum("bij,bkj->bik", r2, r2), np.tile(np.eye(3), (4, 1, 1)), atol=1e-5)
        local = jnp.einsum("bji,bnj->bni", poses[:, :3, :3], pts[None] - poses[:, None, :3, 3])
        local2 = jnp.einsum("bji,bnj->bni", r2, p2[None] - poses2[:, None, :3, 3])
        np.testing.assert_allclose(local2, float(s) * local, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(rep2, float(s) * rot @ rep + t, atol=1e-6)


def test_rotation_only_preserves_distances_and_disabled_is_identity():
    rng = np.random.default_rng(1)
    pts = jnp.asarray(rng.normal(size=(64, 3)), jnp.float32)
    poses = _random_poses(rng, 3)
    rep = jnp.zeros(3)
    rigid = AugmentConfig(scale_lo=1.0, scale_hi=1.0, translate=0.0, jitter_sigma=0.0, max_dropout=0.0)
    p2, _, _ = augment(jax.random.PRNGKey(3), pts, poses, rep, rigid)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    np.testing.assert_allclose(np.linalg.norm(p2[:, None] - p2[None], axis=-1), d, atol=1e-4)
    out = augment(jax.random.PRNGKey(3), pts, poses, rep, AugmentConfig(enabled=False))
    assert out[0] is pts and out[1] is poses


def test_jitter_is_clipped_and_dropout_copies_point_zero():
    pts = jnp.zeros((500, 3)).at[:, 0].set(jnp.arange(500.0) * 0.01 + 0.01)
    cfg = AugmentConfig(scale_lo=1.0, scale_hi=1.0, rotate_axes=(), perturb_sigma=0.0, translate=0.0,
                        jitter_sigma=1.0, jitter_clip=0.05, max_dropout=0.0)
    p2, _, _ = augment(jax.random.PRNGKey(0), pts, _random_poses(np.random.default_rng(0), 1), jnp.zeros(3), cfg)
    assert float(jnp.max(jnp.abs(p2 - pts))) <= 0.05 + 1e-6
    drop = AugmentConfig(scale_lo=1.0, scale_hi=1.0, rotate_axes=(), perturb_sigma=0.0, translate=0.0,
                         jitter_sigma=0.0, max_dropout=0.875)
    fractions = []
    for seed in range(8):
        p3, _, _ = augment(jax.random.PRNGKey(seed), pts, _random_poses(np.random.default_rng(0), 1), jnp.zeros(3), drop)
        moved = np.asarray(p3[:, 0] != pts[:, 0])
        np.testing.assert_array_equal(np.asarray(p3[moved]), np.tile(np.asarray(pts[0]), (moved.sum(), 1)))
        fractions.append(moved.mean())
    assert 0.0 < max(fractions) <= 0.9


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
    assert float(affordance_loss(aff, pts, rep, jnp.array([True, False]))) == pytest.approx(1.0)
    assert float(affordance_loss(aff, pts, rep, jnp.array([False, False]))) == 0.0
