"""TaskGrasp training augmentation (docs/spec.md#4) in the model's unit frame, one object-task pair.

docs/spec.md#4's sizes (translation 0.1, jitter sigma 0.01 clipped at 0.05) are in the frame the
reference
loader augments in: the cloud centred on its mean and divided by its max radius. GCNGrasp's models
normalise their input the same way (`jaxgrasp.models.encoders.normalize_cloud`), so this module
maps a sample into that frame, augments there, and maps back: applied in metres, the same sizes
would be out of scale with small objects (the small model's first ball radius is 0.2 in the unit
frame) and wash out the small task parts that the affordance field has to find.

One similarity `x -> s R x + t` is drawn per sample and applied to the points, the grasp positions
and the representative point alike, so labels stay valid:
- scale `s ~ U(scale_lo, scale_hi)`: the object grows or shrinks against the (fixed-size) gripper;
- rotation `R = Rz Ry Rx`: a uniform angle about each axis in `rotate_axes`, then a perturbation
  N(0, perturb_sigma) clipped at perturb_clip on every axis. Our world is gravity-aligned (objects
  rest on a table, the planner's frame has z up), so the default rotates about z only, a departure
  from docs/spec.md#4's x, y, z; `rotate_axes=(0, 1, 2)` restores it;
- translation `t`: one scalar U(-translate, translate) on all axes (pointnet2's
  PointcloudTranslate). The model re-centres its input, so this moves nothing the model sees; it
  is kept for fidelity.
Grasp rotations stay rigid. Before the similarity, an optional proportion warp (`warp` > 1, a
departure from docs/spec.md#4, off by default): a monotone piecewise-linear map of the height and of
one
random horizontal coordinate, `warp_segments` equal segments of [-1, 1] each stretched by a
log-uniform factor in [1/warp, warp] and renormalised so that [-1, 1] maps onto itself. It moves
points, grasp positions and the representative point by the same map, so a neck, a head or a
handle changes its length relative to the rest of the object while each grasp keeps the part it
touches (its rotation stays rigid, so its fit to a stretched surface is approximate). The world's
generator draws each class from one family of proportions; the warp lets training reach shapes
outside it (`bench_heldout --shapes foreign` tests on such shapes). Then, on the points only: jitter
N(0, jitter_sigma) clipped at jitter_clip, and point dropout with a ratio U(0, max_dropout).
Dropped points become *masked* (the reference replaces them by copies of point 0, which for a
masked model would pile weight on one point and drag the normalisation's centre toward it); the
first valid point is never dropped.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxgrasp.models.encoders import normalize_cloud
from jaxgrasp.validation import check_range


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Augmentation parameters: docs/spec.md#4's, in the unit-radius frame; z rotation by default.

    Raises:
      ValueError: a setting that would leave the unit frame or has no meaning (names the field).
    """

    enabled: bool = True
    scale_lo: float = 0.8
    scale_hi: float = 1.25
    rotate_axes: tuple[int, ...] = (2,)
    perturb_sigma: float = 0.06
    perturb_clip: float = 0.18
    translate: float = 0.1
    jitter_sigma: float = 0.01
    jitter_clip: float = 0.05
    max_dropout: float = 0.875
    warp: float = 1.0
    warp_segments: int = 4

    def __post_init__(self):
        check_range("augment.scale_lo", self.scale_lo, 0.0, low_open=True)
        check_range("augment.scale_hi", self.scale_hi, self.scale_lo)
        if not isinstance(self.rotate_axes, (tuple, list)):
            raise ValueError("augment.rotate_axes: expected a tuple of axes among 0, 1, 2, "
                             f"got {self.rotate_axes!r}")
        for axis in self.rotate_axes:
            check_range("augment.rotate_axes", axis, 0, 2, integer=True)
        object.__setattr__(self, "rotate_axes", tuple(int(a) for a in self.rotate_axes))
        check_range("augment.perturb_sigma", self.perturb_sigma, 0.0)
        check_range("augment.perturb_clip", self.perturb_clip, 0.0)
        # translation and jitter are fractions of the unit radius
        check_range("augment.translate", self.translate, 0.0, 1.0, high_open=True)
        check_range("augment.jitter_sigma", self.jitter_sigma, 0.0)
        check_range("augment.jitter_clip", self.jitter_clip, 0.0, 1.0, high_open=True)
        check_range("augment.max_dropout", self.max_dropout, 0.0, 1.0, high_open=True)
        check_range("augment.warp", self.warp, 1.0)  # 1: no warp
        check_range("augment.warp_segments", self.warp_segments, 1, integer=True)


def axis_rotation(axis: int, angle: jax.Array) -> jax.Array:
    """[3, 3] rotation by `angle` about coordinate axis `axis` (0 x, 1 y, 2 z)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = jnp.eye(3)
    return r.at[i, i].set(c).at[i, j].set(-s).at[j, i].set(s).at[j, j].set(c)


def random_similarity(key: jax.Array, cfg: AugmentConfig):
    """Draws (s [], R [3,3], t [3]) for `x -> s R x + t` (in the unit frame)."""
    k_scale, k_rot, k_pert, k_trans = jax.random.split(key, 4)
    s = jax.random.uniform(k_scale, (), minval=cfg.scale_lo, maxval=cfg.scale_hi)
    angles = jax.random.uniform(k_rot, (3,), maxval=2 * jnp.pi)
    angles = angles * jnp.array([a in cfg.rotate_axes for a in range(3)], jnp.float32)
    pert = jnp.clip(cfg.perturb_sigma * jax.random.normal(k_pert, (3,)), -cfg.perturb_clip,
                    cfg.perturb_clip)
    angles = angles + pert
    rot = axis_rotation(2, angles[2]) @ axis_rotation(1, angles[1]) @ axis_rotation(0, angles[0])
    t = jnp.full((3,), jax.random.uniform(k_trans, (), minval=-cfg.translate, maxval=cfg.translate))
    return s, rot, t


def apply_similarity(s, rot, t, points, poses, rep_point):
    """Applies `x -> s R x + t` to points [N,3], poses [B,4,4] (rotation stays rigid), rep_point
    [3]."""
    points = s * points @ rot.T + t
    rep_point = s * rot @ rep_point + t
    new_rot = jnp.einsum("ij,bjk->bik", rot, poses[:, :3, :3])
    new_pos = s * poses[:, :3, 3] @ rot.T + t
    poses = poses.at[:, :3, :3].set(new_rot).at[:, :3, 3].set(new_pos)
    return points, poses, rep_point


def warp_coordinate(c: jax.Array, slopes: jax.Array) -> jax.Array:
    """The monotone piecewise-linear map of [-1, 1] onto itself with these segment slopes.

    Args:
      c: [...] coordinates (outside [-1, 1] the end slopes extrapolate).
      slopes: [K] > 0, one per equal segment of [-1, 1], summing to K.
    """
    k = slopes.shape[0]
    width = 2.0 / k
    edges = -1.0 + width * jnp.arange(k)
    inside = jnp.clip(c[..., None] - edges, 0.0, width) @ slopes
    outside = slopes[0] * jnp.minimum(c + 1.0, 0.0) + slopes[-1] * jnp.maximum(c - 1.0, 0.0)
    return -1.0 + inside + outside


def random_warp(key: jax.Array, cfg: AugmentConfig):
    """(axes [2, 3] unit directions (z, then a random horizontal one), slopes [2, K])."""
    k_dir, k_slope = jax.random.split(key)
    angle = jax.random.uniform(k_dir, (), maxval=2 * jnp.pi)
    axes = jnp.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    axes = axes.at[1, :2].set(jnp.stack([jnp.cos(angle), jnp.sin(angle)]))
    log_w = jnp.log(cfg.warp)
    slopes = jnp.exp(jax.random.uniform(k_slope, (2, cfg.warp_segments), minval=-log_w,
                                        maxval=log_w))
    return axes, slopes * cfg.warp_segments / jnp.sum(slopes, axis=1, keepdims=True)


def apply_warp(axes, slopes, x: jax.Array) -> jax.Array:
    """Warps points x [..., 3]: along each orthogonal axis [A, 3], c -> warp_coordinate(c)."""
    for axis, slope in zip(axes, slopes):
        c = x @ axis
        x = x + (warp_coordinate(c, slope) - c)[..., None] * axis
    return x


def unit_frame(points: jax.Array, mask: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(centre [3], radius []) of one cloud's valid points, exactly as the model normalises.

    Args:
      points: [N, 3]; mask: [N] bool.
    """
    centre, scale = normalize_cloud(points[None], mask[None])
    return centre[0], 1.0 / scale[0]


def augment(key: jax.Array, points, mask, poses, rep_point, cfg: AugmentConfig):
    """Augments one sample in its unit frame (see the module docstring).

    Args:
      key: PRNG key.
      points: [N, 3] object points (metres, any frame); mask: [N] bool, at least one True.
      poses: [B, 4, 4] grasp poses in the same frame.
      rep_point: [3] representative point.
      cfg: AugmentConfig; `enabled=False` returns the inputs unchanged.

    Returns:
      (points [N,3], mask [N] bool, poses [B,4,4], rep_point [3]), in the input's frame and units.
    """
    if not cfg.enabled:
        return points, mask, poses, rep_point
    k_sim, k_jit, k_ratio, k_drop = jax.random.split(key, 4)
    centre, radius = unit_frame(points, mask)
    warp = lambda x: x
    if cfg.warp > 1:
        axes, slopes = random_warp(jax.random.fold_in(key, 1), cfg)  # warp off: streams unchanged
        warp = lambda x: apply_warp(axes, slopes, x)
    to_unit = lambda x: warp((x - centre) / radius)
    unit_poses = poses.at[:, :3, 3].set(to_unit(poses[:, :3, 3]))
    s, rot, t = random_similarity(k_sim, cfg)
    pts, unit_poses, rep = apply_similarity(s, rot, t, to_unit(points), unit_poses,
                                            to_unit(rep_point))
    jitter = jax.random.normal(k_jit, pts.shape) * cfg.jitter_sigma
    pts = pts + jnp.clip(jitter, -cfg.jitter_clip, cfg.jitter_clip)

    ratio = jax.random.uniform(k_ratio, (), maxval=cfg.max_dropout)
    drop = jax.random.uniform(k_drop, mask.shape) < ratio
    first_valid = jnp.argmax(mask)
    new_mask = (mask & ~drop).at[first_valid].set(mask[first_valid])

    from_unit = lambda x: x * radius + centre
    poses = unit_poses.at[:, :3, 3].set(from_unit(unit_poses[:, :3, 3]))
    return from_unit(pts), new_mask, poses, from_unit(rep)
