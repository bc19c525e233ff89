"""View losses of Affordance-VP (SPEC 7.3-7.6), every term for every candidate view.

The occlusion term is the expensive one: for each (view, target, obstacle) triple it runs the
cylinder query of SPEC 7.4. It is computed brute force, chunked so that memory stays bounded:
`lax.map` over chunks of `config.view_chunk` views, and inside, `lax.scan` over chunks of
`config.obstacle_chunk` obstacles keeping a running minimum of the squared perpendicular
distance. The working set grows with `view_chunk * T * obstacle_chunk`, not with V or M: XLA's
compiled peak (arguments + temporaries) is about 100 MB for 4096 views x 2048 targets x 16384
obstacles at the defaults (`benchmarks/bench_planner.py`). The obstacle axis is the reduced,
major axis and the target axis the minor one, which XLA's CPU backend vectorises (about 4x
faster than the reverse layout).

Accuracy: `perp = ||(o - p) - t u||` is formed from difference vectors, never as
`||o - p||^2 - t^2`, which loses the small perpendicular distances to cancellation in float32.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxgrasp import _checks
from planner.views import _safe_normalize


class ViewLosses(NamedTuple):
    """Per-view loss terms (SPEC 7): every field is [V] float32 (or [..., V] when batched).

    Attributes:
      orient: L_orient, in [0, 2].
      occ: L_occ, in [0, 1].
      elev: L_elev = |p_z| / ||p_xy|| in the object frame; +inf straight above the centroid.
      total: L_nbv = orient + w1 occ + w2 elev (the w2 term is 0 when w2 = 0, even if elev = inf).
    """

    orient: jax.Array
    occ: jax.Array
    elev: jax.Array
    total: jax.Array


def normalized_weights(weights: jax.Array, mask: jax.Array) -> jax.Array:
    """Target weights z_i / sum z over the mask; uniform over the mask when that sum is not > 0.

    The fallback keeps L_orient and L_occ finite for an all-zero affordance (never a NaN argmin);
    with an empty mask every weight is 0.
    """
    w = jnp.where(mask & jnp.isfinite(weights), weights, 0.0)
    total = jnp.sum(w)
    uniform = mask.astype(w.dtype) / jnp.maximum(jnp.sum(mask), 1)
    return jnp.where(total > 0, w / jnp.where(total > 0, total, 1.0), uniform)


def orientation_loss(positions, target_points, weights, centroid) -> jax.Array:
    """L_orient [V] = 1 - sum_i w_i v . (c - x_i)/||c - x_i|| with normalised weights w [T].

    Linear in v, so it is `1 - v . m` with `m = sum_i w_i n_i`: O(T + V) instead of O(T V).
    A target point at the centroid has no direction and contributes s_i = 0.
    """
    view_dirs = _safe_normalize(centroid - positions)
    mean_dir = weights @ _safe_normalize(centroid - target_points)
    return 1.0 - view_dirs @ mean_dir


def elevation_loss(positions, centroid) -> jax.Array:
    """L_elev [V] = |q_z| / sqrt(q_x^2 + q_y^2), q = p - c; +inf where the denominator is 0."""
    q = positions - centroid
    rho = jnp.sqrt(jnp.square(q[:, 0]) + jnp.square(q[:, 1]))
    return jnp.where(rho > 0, jnp.abs(q[:, 2]) / jnp.where(rho > 0, rho, 1.0), jnp.inf)


def _pad_to(x: jax.Array, size: int, value) -> jax.Array:
    pad = size - x.shape[0]
    if pad == 0:
        return x
    return jnp.concatenate([x, jnp.full((pad,) + x.shape[1:], value, x.dtype)])


def _chunk_min_perp_sq(positions, target_points, obstacles, obstacle_mask, radius):
    """[Vc, T] min over kept obstacles of perp^2 (inf when none) for one chunk of views.

    obstacles: [C, Mc, 3] and obstacle_mask [C, Mc], pre-chunked.
    """
    rel = target_points[None, :, :] - positions[:, None, :]            # [Vc, T, 3]
    length = jnp.linalg.norm(rel, axis=-1)                               # [Vc, T]
    u = rel / jnp.where(length > 0, length, 1.0)[..., None]
    ux, uy, uz = (u[:, None, :, k] for k in range(3))                    # [Vc, 1, T]
    far = length[:, None, :]
    r2 = jnp.square(radius)

    def body(best, chunk):
        obs, valid = chunk
        d = obs[None, :, :] - positions[:, None, :]                      # [Vc, Mc, 3]
        dx, dy, dz = (d[:, :, None, k] for k in range(3))                # [Vc, Mc, 1]
        t = ux * dx + uy * dy + uz * dz                                  # [Vc, Mc, T]
        perp_sq = jnp.square(dx - t * ux) + jnp.square(dy - t * uy) + jnp.square(dz - t * uz)
        kept = (t > 0) & (t < far) & (perp_sq < r2) & valid[None, :, None]
        return jnp.minimum(best, jnp.min(jnp.where(kept, perp_sq, jnp.inf), axis=1)), None

    init = jnp.full(length.shape, jnp.inf, positions.dtype)
    best, _ = lax.scan(body, init, (obstacles, obstacle_mask))
    return best


def min_perp_distance(positions, target_points, obstacles, obstacle_mask, radius,
                      view_chunk: int, obstacle_chunk: int) -> jax.Array:
    """d [V, T]: SPEC 7.4's min perpendicular distance over obstacles in the cylinder (inf: none).

    An obstacle o is kept for target x and camera p when `0 < t < ||x - p||` and
    `perp < radius`, with `u = (x - p)/||x - p||`, `t = u.(o - p)`, `perp = ||(o - p) - t u||`.

    Args:
      positions: [V, 3], V >= 1.
      target_points: [T, 3].
      obstacles: [M, 3].
      obstacle_mask: [M] bool.
      radius: cylinder radius, scalar (traced).
      view_chunk, obstacle_chunk: static chunk sizes.
    """
    v, m = positions.shape[0], obstacles.shape[0]
    if m == 0:
        return jnp.full((v, target_points.shape[0]), jnp.inf, positions.dtype)
    vc = min(view_chunk, v)
    mc = min(obstacle_chunk, m)
    nv = -(-v // vc)
    nm = -(-m // mc)
    pos = _pad_to(positions, nv * vc, 0.0).reshape(nv, vc, 3)
    obs = _pad_to(obstacles, nm * mc, 0.0).reshape(nm, mc, 3)
    valid = _pad_to(obstacle_mask, nm * mc, False).reshape(nm, mc)
    best = lax.map(lambda p: _chunk_min_perp_sq(p, target_points, obs, valid, radius), pos)
    return jnp.sqrt(best.reshape(nv * vc, -1)[:v])


def combine(orient, occ, elev, w1, w2) -> jax.Array:
    """L_nbv = orient + w1 occ + w2 elev, with the elev term 0 when w2 = 0 (elev may be inf)."""
    return orient + w1 * occ + jnp.where(w2 != 0, w2 * elev, 0.0)


def _view_losses(positions, target_points, target_weights, target_mask, obstacles,
                 obstacle_mask, centroid, config) -> ViewLosses:
    """Unchecked kernel of `view_losses`."""
    w = normalized_weights(target_weights, target_mask)
    orient = orientation_loss(positions, target_points, w, centroid)
    d = min_perp_distance(positions, target_points, obstacles, obstacle_mask,
                          config.cylinder_radius, config.view_chunk, config.obstacle_chunk)
    occ = (1.0 / (1.0 + config.occlusion_scale * d)) @ w
    elev = elevation_loss(positions, centroid)
    return ViewLosses(orient, occ, elev, combine(orient, occ, elev, config.w1, config.w2))


def view_losses(positions, target_points, target_weights, target_mask, obstacles, obstacle_mask,
                centroid, config) -> ViewLosses:
    """Every loss term of SPEC 7 for every candidate view.

    Args:
      positions: [V, 3] camera centres, V >= 1.
      target_points: [T, 3] the target cluster C* (padded, see target_mask).
      target_weights: [T] affordance z_i of the target points, >= 0. When their sum over the mask
        is 0 the weights fall back to uniform (documented fallback, never a NaN).
      target_mask: [T] bool.
      obstacles: [M, 3] obstacle points O (M may be 0).
      obstacle_mask: [M] bool.
      centroid: [3] the object centroid c (origin of the object frame).
      config: `PlannerConfig` (w1, w2, cylinder_radius, occlusion_scale, chunk sizes).

    Returns:
      `ViewLosses`, each [V] float32.

    Raises:
      ValueError: bad shapes or dtypes, V = 0, or (eager) non-finite inputs.
    """
    positions = _checks.check_points("positions", positions)
    if positions.shape[0] == 0:
        raise ValueError("positions: got 0 candidate views; need at least 1")
    target_points = _checks.check_points("target_points", target_points)
    t = target_points.shape[0]
    target_weights = _checks.check_array("target_weights", target_weights, (t,))
    target_mask = _checks.check_mask("target_mask", target_mask, t, min_valid=0)
    obstacles = _checks.check_points("obstacles", obstacles)
    obstacle_mask = _checks.check_mask("obstacle_mask", obstacle_mask, obstacles.shape[0],
                                       min_valid=0)
    centroid = _checks.check_array("centroid", centroid, (3,))
    _checks.check_finite("positions", positions)
    _checks.check_finite("target_points", target_points, target_mask)
    _checks.check_finite("target_weights", target_weights, target_mask)
    _checks.check_finite("obstacles", obstacles, obstacle_mask)
    _checks.check_finite("centroid", centroid)
    return _view_losses_jit(positions, target_points, target_weights, target_mask, obstacles,
                            obstacle_mask, centroid, config)


_view_losses_jit = jax.jit(_view_losses)
