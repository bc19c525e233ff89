"""SPEC 7.4's cylinder query: d_i, the min perpendicular distance of an obstacle in the cylinder.

For camera p, target x and obstacle o, with `u = (x - p)/||x - p||`, `t = u.(o - p)` and
`perp = ||(o - p) - t u||`, the obstacle is in the cylinder when `0 < t < ||x - p||` and
`perp < r`; d_i is the smallest such perp (inf when none).

`brute_min_perp_distance` tests every (view, target, obstacle) triple, chunked so that memory
stays bounded: `lax.map` over chunks of views and, inside, `lax.scan` over chunks of obstacles
keeping a running minimum of perp^2. The obstacle axis is the reduced, major axis and the target
axis the minor one, which XLA's CPU backend vectorises (about 4x faster than the reverse layout).
Two exact pruned queries were tried and were slower than this on `bench_planner`'s W1: per-view
angular boxes of target groups (the scatter that compacts the surviving obstacles dominates, and
more than 512 of 4096 obstacles survive per group of 32 targets) and Z-order tiles with bounding
spheres (50-87 % of the triples survive: W1's clutter is spread over a 0.5 m cube).

Accuracy: `perp` is formed from difference vectors, never as `||o - p||^2 - t^2`, which loses the
small perpendicular distances to cancellation in float32.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from jaxgrasp import chunking


def _kept_perp_sq(d, u, length, r2):
    """perp^2 where obstacle offsets d [..., 3] are in the cylinder of rays u [..., 3], else inf.

    Shapes broadcast; `length` is ||x - p|| of the ray.
    """
    t = u[..., 0] * d[..., 0] + u[..., 1] * d[..., 1] + u[..., 2] * d[..., 2]
    perp_sq = (jnp.square(d[..., 0] - t * u[..., 0]) + jnp.square(d[..., 1] - t * u[..., 1])
               + jnp.square(d[..., 2] - t * u[..., 2]))
    kept = (t > 0) & (t < length) & (perp_sq < r2)
    return jnp.where(kept, perp_sq, jnp.inf)


def _rays(position, target_points):
    """(u [T, 3] unit directions, length [T]) from the camera to each target (u = 0 at p)."""
    rel = target_points - position
    length = jnp.linalg.norm(rel, axis=-1)
    return rel / jnp.where(length > 0, length, 1.0)[:, None], length


def _brute_chunk(positions, target_points, obstacles, obstacle_mask, radius):
    """[Vc, T] min kept perp^2 for one chunk of views; obstacles pre-chunked [C, Mc, 3]."""
    u, length = jax.vmap(_rays, in_axes=(0, None))(positions, target_points)   # [Vc, T, .]
    r2 = jnp.square(radius)

    def body(best, chunk):
        obs, valid = chunk
        d = obs[None, :, None, :] - positions[:, None, None, :]                 # [Vc, Mc, 1, 3]
        sq = _kept_perp_sq(d, u[:, None], length[:, None], r2)                  # [Vc, Mc, T]
        sq = jnp.where(valid[None, :, None], sq, jnp.inf)
        return jnp.minimum(best, jnp.min(sq, axis=1)), None

    init = jnp.full(length.shape, jnp.inf, positions.dtype)
    return lax.scan(body, init, (obstacles, obstacle_mask))[0]


def brute_min_perp_distance(positions, target_points, obstacles, obstacle_mask, radius,
                            view_chunk: int, obstacle_chunk: int) -> jax.Array:
    """d [V, T] by testing every (view, target, obstacle) triple; see the module docstring.

    Args:
      positions: [V, 3], V >= 1.
      target_points: [T, 3].
      obstacles: [M, 3].
      obstacle_mask: [M] bool.
      radius: cylinder radius, scalar (traced).
      view_chunk, obstacle_chunk: static chunk sizes.
    """
    positions, target_points, obstacles = map(jnp.asarray, (positions, target_points, obstacles))
    obstacle_mask = jnp.asarray(obstacle_mask)
    v, m = positions.shape[0], obstacles.shape[0]
    if m == 0:
        return jnp.full((v, target_points.shape[0]), jnp.inf, positions.dtype)
    (obs, valid), pad = chunking.to_chunks((obstacles, obstacle_mask), min(obstacle_chunk, m))
    valid = valid & pad
    best = chunking.chunked_map(
        lambda p: _brute_chunk(p, target_points, obs, valid, radius), positions, view_chunk)
    return jnp.sqrt(best)
