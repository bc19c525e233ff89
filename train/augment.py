"""TaskGrasp training augmentation (SPEC §4) in JAX, for one object-task sample; vmap over the batch.

One similarity transform `x -> s R x + t` is drawn per sample and applied to the object points, the
grasp poses and the representative point alike, so labels stay valid:
- scale `s ~ U(scale_lo, scale_hi)` (one scalar);
- rotation `R = Rz Ry Rx`, each a uniform angle in [0, 2pi) about its axis (axes switchable) followed
  by a perturbation N(0, 0.06) clipped to 0.18 rad per axis;
- translation `t`: one scalar U(-0.1, 0.1) on all three axes (as pointnet2's PointcloudTranslate).
Grasp poses keep a rigid rotation (the gripper is not scaled; its position scales with the object).
Then, on the object points only: jitter N(0, 0.01) clipped 0.05, and point dropout with a ratio
U(0, 0.875), dropped points replaced by point 0 (which the batcher guarantees is valid).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Augmentation parameters (SPEC §4 defaults)."""

    enabled: bool = True
    scale_lo: float = 0.8
    scale_hi: float = 1.25
    rotate_axes: tuple[int, ...] = (0, 1, 2)
    perturb_sigma: float = 0.06
    perturb_clip: float = 0.18
    translate: float = 0.1
    jitter_sigma: float = 0.01
    jitter_clip: float = 0.05
    max_dropout: float = 0.875

    def __post_init__(self):
        """Range checks, naming the field (ValueError): a config error, not a silent augmentation."""
        bounds = {
            "scale_lo": (0 < self.scale_lo, "> 0"),
            "scale_hi": (self.scale_lo <= self.scale_hi, ">= scale_lo"),
            "rotate_axes": (set(self.rotate_axes) <= {0, 1, 2}, "axes among 0, 1, 2"),
            "perturb_sigma": (0 <= self.perturb_sigma, ">= 0"),
            "perturb_clip": (0 <= self.perturb_clip, ">= 0"),
            "translate": (0 <= self.translate, ">= 0"),
            "jitter_sigma": (0 <= self.jitter_sigma, ">= 0"),
            # metres: a clip of 1 m would move points beyond the size of any object
            "jitter_clip": (0 <= self.jitter_clip < 1, "in [0, 1)"),
            "max_dropout": (0 <= self.max_dropout < 1, "in [0, 1)"),
        }
        for name, (ok, expected) in bounds.items():
            if not ok:  # NaN fails every comparison, so it lands here too
                raise ValueError(f"augment.{name}: expected {expected}, got {getattr(self, name)!r}")


def axis_rotation(axis: int, angle: jax.Array) -> jax.Array:
    """[3, 3] rotation by `angle` about coordinate axis `axis` (0 x, 1 y, 2 z)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = jnp.eye(3)
    return r.at[i, i].set(c).at[i, j].set(-s).at[j, i].set(s).at[j, j].set(c)


def random_similarity(key: jax.Array, cfg: AugmentConfig):
    """Draws (s [], R [3,3], t [3]) for `x -> s R x + t`."""
    k_scale, k_rot, k_pert, k_trans = jax.random.split(key, 4)
    s = jax.random.uniform(k_scale, (), minval=cfg.scale_lo, maxval=cfg.scale_hi)
    angles = jax.random.uniform(k_rot, (3,), maxval=2 * jnp.pi)
    angles = angles * jnp.array([a in cfg.rotate_axes for a in range(3)], jnp.float32)
    pert = jnp.clip(cfg.perturb_sigma * jax.random.normal(k_pert, (3,)), -cfg.perturb_clip, cfg.perturb_clip)
    angles = angles + pert
    rot = axis_rotation(2, angles[2]) @ axis_rotation(1, angles[1]) @ axis_rotation(0, angles[0])
    t = jnp.full((3,), jax.random.uniform(k_trans, (), minval=-cfg.translate, maxval=cfg.translate))
    return s, rot, t


def apply_similarity(s, rot, t, points, poses, rep_point):
    """Applies `x -> s R x + t` to points [N,3], poses [B,4,4] (rotation stays rigid), rep_point [3]."""
    points = s * points @ rot.T + t
    rep_point = s * rot @ rep_point + t
    new_rot = jnp.einsum("ij,bjk->bik", rot, poses[:, :3, :3])
    new_pos = s * poses[:, :3, 3] @ rot.T + t
    poses = poses.at[:, :3, :3].set(new_rot).at[:, :3, 3].set(new_pos)
    return points, poses, rep_point


def augment(key: jax.Array, points, poses, rep_point, cfg: AugmentConfig):
    """Augments one sample.

    Args:
      key: PRNG key.
      points: [N, 3] object points, point 0 valid (padded points are moved but stay masked).
      poses: [B, 4, 4] grasp poses in the same frame.
      rep_point: [3] representative point.
      cfg: AugmentConfig; `enabled=False` returns the inputs unchanged.

    Returns:
      (points [N,3], poses [B,4,4], rep_point [3]).
    """
    if not cfg.enabled:
        return points, poses, rep_point
    k_sim, k_jit, k_ratio, k_drop = jax.random.split(key, 4)
    s, rot, t = random_similarity(k_sim, cfg)
    points, poses, rep_point = apply_similarity(s, rot, t, points, poses, rep_point)
    jitter = jnp.clip(cfg.jitter_sigma * jax.random.normal(k_jit, points.shape), -cfg.jitter_clip, cfg.jitter_clip)
    points = points + jitter
    ratio = jax.random.uniform(k_ratio, (), maxval=cfg.max_dropout)
    drop = jax.random.uniform(k_drop, points.shape[:1]) <= ratio
    points = jnp.where(drop[:, None], points[0], points)
    return points, poses, rep_point
