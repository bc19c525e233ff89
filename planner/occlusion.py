"""SPEC 7.4's cylinder query: d_i, the min perpendicular distance of an obstacle in the cylinder.

For camera p, target x and obstacle o, with `u = (x - p)/||x - p||`, `t = u.(o - p)` and
`perp = ||(o - p) - t u||`, the obstacle is in the cylinder when `0 < t < ||x - p||` and
`perp < r`; d_i is the smallest such perp (inf when none). Two exact implementations:

- `brute_min_perp_distance`: every (view, target, obstacle) triple, chunked so that memory stays
  bounded: `lax.map` over chunks of views and, inside, `lax.scan` over chunks of obstacles keeping
  a running minimum of perp^2. The obstacle axis is the reduced, major axis and the target axis
  the minor one, which XLA's CPU backend vectorises (about 4x faster than the reverse layout).
- `grouped_min_perp_distance`: per view, the targets are sorted by direction into groups and each
  group tests only the obstacles that can reach one of its cylinders (a conservative angular box
  test, below), compacted into `capacity` slots. The surviving triples run the same arithmetic as
  the brute force, so d_i is the same; when a group needs more than `capacity` slots the result
  says so (`overflow`) and the eager entry points rerun with a larger capacity.

Why the box test is conservative: an obstacle at distance D = ||o - p|| in direction w lies in the
cylinder of ray u only if the angle between w and u is below 90 degrees and sin(angle) < r / D;
the chord ||w - u|| is then below rho(D) = 2 sin(asin(min(1, r/D)) / 2) (sqrt(2) when D <= r),
and every coordinate of w - u in an orthonormal frame is at most the chord. Also
D^2 = t^2 + perp^2 < ||x - p||^2 + r^2. So an obstacle that fails either test for every target of
a group (with a small relative margin for rounding) can be skipped for that group.

Accuracy: `perp` is formed from difference vectors, never as `||o - p||^2 - t^2`, which loses the
small perpendicular distances to cancellation in float32.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from jaxgrasp import chunking
from planner.views import safe_normalize

# Relative and absolute slack of the pruning tests, far above float32 rounding of their inputs.
_MARGIN_REL, _MARGIN_ABS = 1e-3, 1e-6


def _kept_perp_sq(d, u, length, r2):
    """perp^2 where obstacle offsets d [..., 3] are in the cylinder of rays u [..., 3], else inf.

    Shapes broadcast; `length` is ||x - p|| of the ray. The one formula both queries use.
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


def _view_frame(u, target_mask):
    """Two orthonormal axes [2, 3] perpendicular to the mean target direction (any if none)."""
    axis = safe_normalize(jnp.sum(jnp.where(target_mask[:, None], u, 0.0), axis=0))
    axis = jnp.where(jnp.any(axis != 0), axis, jnp.array([0.0, 0.0, 1.0], u.dtype))
    helper = jnp.where(jnp.abs(axis[0]) < 0.9, jnp.array([1.0, 0.0, 0.0], u.dtype),
                       jnp.array([0.0, 1.0, 0.0], u.dtype))
    e1 = safe_normalize(jnp.cross(axis, helper))
    return jnp.stack([e1, jnp.cross(axis, e1)])


def _group_order(coords, target_mask, groups: int):
    """Target order [T] that puts nearby directions into the same group of T / groups.

    Strips of the first coordinate (about sqrt(groups) of them, equal counts), each sorted by the
    second coordinate; masked targets go last.
    """
    t = coords.shape[0]
    count = jnp.maximum(jnp.sum(target_mask), 1)
    strips = max(1, round(groups ** 0.5))
    rank = jnp.argsort(jnp.argsort(jnp.where(target_mask, coords[:, 0], jnp.inf)))
    strip = (rank * strips) // count
    span = jnp.max(jnp.abs(jnp.where(target_mask, coords[:, 1], 0.0))) + 1.0
    second = jnp.where(strip % 2 == 0, coords[:, 1], -coords[:, 1]) / (2 * span) + 0.5  # (0, 1)
    key = jnp.where(target_mask, strip.astype(coords.dtype) + second, jnp.inf)
    return jnp.argsort(key)[:t]


def _compact(relevant, capacity: int):
    """Indices [G, capacity] of the True entries of each row of [G, M] (M where a slot is empty)
    and each row's count [G]."""
    g, m = relevant.shape
    slot = jnp.cumsum(relevant, axis=1) - 1
    slot = jnp.where(relevant & (slot < capacity), slot, capacity)
    rows = jnp.broadcast_to(jnp.arange(g)[:, None], (g, m))
    cols = jnp.broadcast_to(jnp.arange(m, dtype=jnp.int32)[None, :], (g, m))
    idx = jnp.full((g, capacity + 1), m, jnp.int32).at[rows, slot].set(cols)
    return idx[:, :capacity], jnp.sum(relevant, axis=1)


def _grouped_view(position, target_points, target_mask, obstacles, obstacle_mask, radius,
                  group: int, capacity: int):
    """(min kept perp^2 [T], overflow []) for one camera position."""
    t = target_points.shape[0]
    ng = chunking.num_chunks(t, group)
    u, length = _rays(position, target_points)
    frame = _view_frame(u, target_mask)
    coords = u @ frame.T                                                      # [T, 2]
    order = _group_order(coords, target_mask, ng)
    (u_g, len_g, c_g, m_g), pad = chunking.to_chunks(
        (u[order], length[order], coords[order], target_mask[order]), group)  # [ng, group, .]
    m_g = m_g & pad
    lo = jnp.min(jnp.where(m_g[..., None], c_g, jnp.inf), axis=1)              # [ng, 2]
    hi = jnp.max(jnp.where(m_g[..., None], c_g, -jnp.inf), axis=1)
    reach_sq = jnp.max(jnp.where(m_g, jnp.square(len_g), -jnp.inf), axis=1) + jnp.square(radius)

    offset = obstacles - position                                             # [M, 3]
    dist = jnp.linalg.norm(offset, axis=-1)
    w = offset / jnp.where(dist > 0, dist, 1.0)[:, None]
    w_c = w @ frame.T                                                         # [M, 2]
    s = radius / jnp.where(dist > 0, dist, 1.0)
    chord = jnp.where((s < 1) & (dist > 0),
                      s * jnp.sqrt(2.0 / (1.0 + jnp.sqrt(jnp.maximum(1.0 - s * s, 0.0)))),
                      jnp.sqrt(2.0))
    chord = chord * (1 + _MARGIN_REL) + _MARGIN_ABS
    near = jnp.square(dist) <= reach_sq[:, None] * (1 + _MARGIN_REL) + _MARGIN_ABS   # [ng, M]
    in_box = jnp.all((w_c[None] >= lo[:, None] - chord[None, :, None])
                     & (w_c[None] <= hi[:, None] + chord[None, :, None]), axis=-1)
    relevant = near & in_box & obstacle_mask[None, :] & (dist > 0)[None, :]
    idx, count = _compact(relevant, capacity)
    obs_pad = jnp.concatenate([obstacles, jnp.zeros((1, 3), obstacles.dtype)])
    d = obs_pad[idx] - position                                               # [ng, cap, 3]
    slot_valid = jnp.arange(capacity)[None, :] < count[:, None]
    sq = _kept_perp_sq(d[:, :, None, :], u_g[:, None], len_g[:, None], jnp.square(radius))
    sq = jnp.where(slot_valid[:, :, None], sq, jnp.inf)                       # [ng, cap, group]
    best = jnp.min(sq, axis=1).reshape(-1)[:t]
    unsorted = jnp.zeros_like(best).at[order].set(best)
    return unsorted, jnp.any(count > capacity)


def grouped_min_perp_distance(positions, target_points, target_mask, obstacles, obstacle_mask,
                              radius, view_chunk: int, group: int, capacity: int):
    """d [V, T] and overflow [] by the grouped query; see the module docstring.

    Exact (equal to `brute_min_perp_distance` on the valid targets) when `overflow` is False.
    Masked targets get inf.

    Args:
      positions: [V, 3]; target_points [T, 3]; target_mask [T] bool.
      obstacles: [M, 3]; obstacle_mask [M] bool.
      radius: cylinder radius, scalar (traced).
      view_chunk: views per step (static).
      group: targets per group (static); capacity: obstacle slots per group (static).
    """
    positions, target_points, obstacles = map(jnp.asarray, (positions, target_points, obstacles))
    target_mask, obstacle_mask = jnp.asarray(target_mask), jnp.asarray(obstacle_mask)
    v, t, m = positions.shape[0], target_points.shape[0], obstacles.shape[0]
    if m == 0:
        return jnp.full((v, t), jnp.inf, positions.dtype), jnp.bool_(False)
    group, capacity = min(group, t), min(capacity, m)

    def views(p):
        return jax.vmap(_grouped_view, in_axes=(0, None, None, None, None, None, None, None))(
            p, target_points, target_mask, obstacles, obstacle_mask, radius, group, capacity)

    best, overflow = chunking.chunked_map(views, positions, view_chunk)
    best = jnp.where(target_mask[None, :], best, jnp.inf)
    return jnp.sqrt(best), jnp.any(overflow)


def min_perp_distance(positions, target_points, target_mask, obstacles, obstacle_mask, config):
    """(d [V, T], overflow []) with the query `config` selects (grouped when obstacle_capacity)."""
    if config.obstacle_capacity is None:
        d = brute_min_perp_distance(positions, target_points, obstacles, obstacle_mask,
                                    config.cylinder_radius, config.view_chunk,
                                    config.obstacle_chunk)
        return d, jnp.bool_(False)
    return grouped_min_perp_distance(positions, target_points, target_mask, obstacles,
                                     obstacle_mask, config.cylinder_radius, config.view_chunk,
                                     config.target_group, config.obstacle_capacity)
