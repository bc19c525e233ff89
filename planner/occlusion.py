"""docs/spec.md#7.4's cylinder query: d_i, the min perpendicular distance of an obstacle in it.

For camera p, target x and obstacle o, with `u = (x - p)/||x - p||`, `t = u.(o - p)` and
`perp = ||(o - p) - t u||`, the obstacle is in the cylinder when `0 < t < ||x - p||` and
`perp < r`; d_i is the smallest such perp (inf when none).

`brute_min_perp_distance` (the reference) tests every (view, target, obstacle) triple, chunked so
that memory stays bounded: `lax.map` over chunks of views and, inside, `lax.scan` over chunks of
obstacles keeping a running minimum of perp^2. The obstacle axis is the reduced, major axis and
the target axis the minor one, the layout XLA's CPU backend vectorises.

`min_perp_distance` (the default of `planner.losses.view_losses`) returns the same d_i bitwise and
tests only the triples that survive two conservative bounds:
1. Views and targets are put in k-d tree order and cut into groups of 16 (static sizes).
2. Level 1, per view group, from `first_level_views` views up: a tapered capsule around every
   cylinder of the group, from the ball around its views to the ball around all targets
   (`frustum_keep`), one test per obstacle. With fewer views a group spans much of the view
   sphere and its capsule drops (almost) nothing, so level 1 is skipped.
3. Level 2, per (view, target group), on level 1's survivors `chunk` at a time: for rays u
   (unit) of lengths L, an obstacle at d = o - p (distance D, direction n) that is kept for ray
   u lies within r of the ray and in front of p, so |n - u| <= chord(asin(min(1, r / D)))
   (chord(a) = 2 sin(a/2)) and D^2 < L^2 + r^2. With the group's axis a (normalised mean ray)
   and spread = max |u - a|, the triangle inequality gives |n - a| <= chord + spread, tested as
   a dot product. Obstacles closer than r to the camera always pass. The survivors of the 16
   views are appended to one list per (view group, target group).
4. Each list is tested `slab` survivors at a time in a `lax.while_loop` that runs until every
   survivor is tested: there is no capacity to overflow. Under `vmap` the loop runs to the
   longest list of the batch, masked.
Exactness: a tested triple goes through `_kept_perp_sq_xyz`, the brute force's arithmetic on the
same float inputs (o - p, and u and L from `_rays`), and the minimum does not depend on order, so
d_i agree bitwise; pruning only drops obstacles outside every widened bound. The bounds absorb
float error: r grows by 0.1 % and, in quadrature, by 1e-3 times the coordinate scale (the brute
force's perp^2 < r^2 is rounded with an absolute error of ~1e-7 scale^2), chords, ball radii and
reaches by 0.1 % + 1e-5 (times the scale for lengths), and the dot product test by 1e-5.

Devices: XLA:CPU runs the loops on one core, so `planner.sharding.split_views`
(`PlannerConfig.view_devices`) spreads one scene's views over the local devices (on a CPU host,
one JAX device per core), and the planner's jits ask XLA:CPU for 512-bit vectors
(`planner.config.COMPILER_OPTIONS`).
`docs/occlusion.md` has the measurements behind these choices and the designs that were slower.

Internal API: `frustum_keep`, level 1's bound, is documented for its test (it must keep every
obstacle some cylinder of the group keeps); the underscored helpers are private.

Accuracy: `perp` is formed from difference vectors, never as `||o - p||^2 - t^2`, which loses the
small perpendicular distances to cancellation in float32.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxgrasp import chunking

_REL, _ABS = 1e-3, 1e-5      # relative and absolute (unit-vector chord) float-error margins
_RADIUS_SLACK = 1e-3         # times the coordinate scale, added to r in quadrature
_DOT_SLACK = 1e-5            # on n.a near 1 (unit vectors rounded to ~3e-7)


def _kept_perp_sq(d, u, length, r2):
    """perp^2 where obstacle offsets d [..., 3] are in the cylinder of rays u [..., 3], else inf.

    Shapes broadcast; `length` is ||x - p|| of the ray.
    """
    return _kept_perp_sq_xyz([d[..., k] for k in range(3)], [u[..., k] for k in range(3)],
                             length, r2)


def _kept_perp_sq_xyz(d, u, length, r2):
    """`_kept_perp_sq` on coordinate lists d = [dx, dy, dz], u = [ux, uy, uz] (the one arithmetic
    of the cylinder test, shared by both queries so that their d_i agree bitwise)."""
    t = u[0] * d[0] + u[1] * d[1] + u[2] * d[2]
    perp_sq = (jnp.square(d[0] - t * u[0]) + jnp.square(d[1] - t * u[1])
               + jnp.square(d[2] - t * u[2]))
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


def _kd_groups(points, group: int) -> jax.Array:
    """Indices [G, group] of points [N, 3] in k-d tree order: segments are halved along their
    widest axis (at a multiple of `group`) until each holds one group. The last index is repeated
    to fill the last group (a copy never widens a group's bounds). Segment bounds are static."""
    n = points.shape[0]
    finite = jnp.where(jnp.isfinite(points), points, 0.0)
    order = jnp.arange(n)
    segments = [(0, n)]
    while any(b - a > group for a, b in segments):
        seg = np.repeat(np.arange(len(segments)), [b - a for a, b in segments])
        q = finite[order]
        lo = jax.ops.segment_min(q, seg, len(segments), indices_are_sorted=True)
        hi = jax.ops.segment_max(q, seg, len(segments), indices_are_sorted=True)
        axis = jnp.argmax(hi - lo, axis=1)[seg]
        key = jnp.take_along_axis(q, axis[:, None], axis=1)[:, 0]
        order = lax.sort((jnp.asarray(seg), key, order), num_keys=2)[2]
        split = []
        for a, b in segments:
            half = a + (-(-(b - a) // group) // 2) * group
            split += [(a, half), (half, b)] if b - a > group else [(a, b)]
        segments = split
    fill = jnp.full((-(-n // group) * group - n,), order[-1], order.dtype)
    return jnp.concatenate([order, fill]).reshape(-1, group)


def _chord(sin_angle):
    """2 sin(a/2) = |n - u| for unit vectors at angle a = asin(s) <= 90 deg, no cancellation."""
    s2 = jnp.square(sin_angle)
    return jnp.sqrt(2.0 * s2 / (1.0 + jnp.sqrt(1.0 - s2)))


def _group_keep(p, u, length, obstacles, valid, radius):
    """bool [Gt, M]: obstacles that may lie in a cylinder of some view in p [Vg, 3] to some target
    of group g (rays u [Vg, Gt, Tg, 3], lengths [Vg, Gt, Tg]); a superset, see the module doc.

    The per-(view, obstacle) terms go through an `optimization_barrier` so that the [Vg, Gt, M]
    test is a dot product and a compare per element (M the minor axis); XLA:CPU may expand the
    barrier before fusion and recompute them per element (docs/occlusion.md).
    """
    ray_ok = jnp.isfinite(length) & (length > 0) & jnp.all(jnp.isfinite(u), axis=-1)
    axis = jnp.sum(jnp.where(ray_ok[..., None], u, 0.0), axis=2)                  # [Vg, Gt, 3]
    norm = jnp.linalg.norm(axis, axis=-1, keepdims=True)
    axis = jnp.where(norm > 0, axis / jnp.where(norm > 0, norm, 1.0), jnp.array([1.0, 0.0, 0.0]))
    # The chord, [Vg, Gt].
    spread = jnp.max(jnp.where(ray_ok, jnp.linalg.norm(u - axis[:, :, None], axis=-1), -1.0),
                     axis=2)
    reach = jnp.max(jnp.where(ray_ok, length, 0.0), axis=2)                         # [Vg, Gt]
    # Float-error allowances (module docstring): offsets of coordinates of size `scale` carry
    # absolute errors ~1e-7 scale, so the brute force's perp^2 < r^2 can hold for a true perp up
    # to sqrt(r^2 + ~1e-7 scale^2); r below covers that with room to spare.
    scale = (jnp.max(jnp.where(jnp.isfinite(p), jnp.abs(p), 0.0))
             + jnp.max(jnp.where(valid[:, None], jnp.abs(obstacles), 0.0)))
    r = jnp.sqrt(jnp.square(radius * (1.0 + _REL)) + jnp.square(_RADIUS_SLACK * scale))
    d = [obstacles[None, :, k] - p[:, k, None] for k in range(3)]                  # 3 x [Vg, M]
    dist = jnp.sqrt(jnp.square(d[0]) + jnp.square(d[1]) + jnp.square(d[2]))
    inv = 1.0 / jnp.where(dist > 0, dist, 1.0)
    footprint = _chord(jnp.minimum(1.0, r * inv)) * (1.0 + _REL)
    far = jnp.square(reach * (1.0 + _REL) + _ABS * scale) + jnp.square(jnp.max(r))  # [Vg, Gt]
    # |n - a| <= footprint + spread, with |n - a|^2 = 2 - 2 n.a for unit n and a, expanded as
    # n.a + footprint spread >= (1 - footprint^2 / 2 - slack) - spread^2 / 2 so that the
    # [Vg, Gt, M] test is four multiply-adds and a compare per element (M the minor axis).
    own = jnp.where(valid, 1.0 - _DOT_SLACK - 0.5 * jnp.square(footprint), jnp.inf)  # [Vg, M]
    spread = jnp.where(spread >= 0, spread * (1.0 + _REL) + _ABS, 0.0)
    group = jnp.where(spread > 0, -0.5 * jnp.square(spread), jnp.inf)              # [Vg, Gt]
    n0, n1, n2, footprint, own, dist_sq, close = lax.optimization_barrier(
        (d[0] * inv, d[1] * inv, d[2] * inv, footprint, own, jnp.square(dist),
         (dist <= r * (1.0 + _REL)) & valid))
    score = (n0[:, None] * axis[:, :, 0, None] + n1[:, None] * axis[:, :, 1, None]
             + n2[:, None] * axis[:, :, 2, None] + footprint[:, None] * spread[..., None]
             - group[..., None])
    keep = (score >= own[:, None]) & (dist_sq[:, None] <= far[..., None])           # [Vg, Gt, M]
    # An unrolled OR over the views: XLA's CPU reduction over a leading axis is slower.
    return functools.reduce(jnp.logical_or, list(keep) + list(close[:, None]))


def _cumsum(mask, block: int = 64):
    """Inclusive int32 cumsum of bool [M], as block matmuls (exact: float32 sums of 0/1 < 2^24),
    which XLA's CPU backend runs faster than `jnp.cumsum` (docs/occlusion.md)."""
    m = mask.shape[0]
    pad = -(-m // block) * block
    b = jnp.concatenate([mask, jnp.zeros(pad - m, bool)]).astype(jnp.float32).reshape(-1, block)
    inner = b @ jnp.triu(jnp.ones((block, block), jnp.float32))
    total = inner[:, -1]
    return (inner + (jnp.cumsum(total) - total)[:, None]).reshape(-1)[:m].astype(jnp.int32)


def frustum_keep(p, targets, obstacles, valid, radius):
    """bool [M]: a superset of the obstacles in some cylinder of views p [Vg, 3] to targets
    [Gt, Tg, 3], from the balls (b, rho_v) around the views and (c, rho_t) around the targets.

    A point at s along p -> x is within (1 - s)|p - b| + s|x - c| of the point at s along
    b -> c, so an obstacle o within r of p -> x at s* is within R(s*) = r + (1 - s*) rho_v +
    s* rho_t of b + s* e (e = c - b). With s0 the closest point of the segment b -> c to o and
    d = s* - s0, |o - b - s* e|^2 >= |o - b - s0 e|^2 + d^2 |e|^2, and R(s*) = R(s0) - d k with
    k = rho_v - rho_t; maximising (R(s0) - d k)^2 - d^2 |e|^2 over d gives
    |o - b - s0 e|^2 <= R(s0)^2 |e|^2 / (|e|^2 - k^2) when |e| > |k|. With R <= r + max(rho_v,
    rho_t) the same holds as a capsule, used when it is tighter. Non-finite views and targets
    are left out (no cylinder of theirs keeps anything).
    """
    def ball(points):
        ok = jnp.all(jnp.isfinite(points), axis=-1)
        centre = (jnp.sum(jnp.where(ok[:, None], points, 0.0), axis=0)
                  / jnp.maximum(jnp.sum(ok), 1))
        rho = jnp.max(jnp.where(ok, jnp.linalg.norm(points - centre, axis=-1), 0.0))
        scale = jnp.max(jnp.where(ok[:, None], jnp.abs(points), 0.0))
        return centre, rho * (1.0 + _REL), scale

    b, rho_v, scale_v = ball(p)
    c, rho_t, scale_t = ball(targets.reshape(-1, 3))
    scale = scale_v + scale_t + jnp.max(jnp.where(valid[:, None], jnp.abs(obstacles), 0.0))
    r = jnp.sqrt(jnp.square(radius * (1.0 + _REL)) + jnp.square(_RADIUS_SLACK * scale))
    e = c - b
    e2 = e @ e
    rel = obstacles - b                                                             # [M, 3]
    s = jnp.clip(rel @ e / jnp.maximum(e2, jnp.finfo(e.dtype).tiny), 0.0, 1.0)
    off_sq = jnp.sum(jnp.square(rel - s[:, None] * e), axis=-1)
    grow = lambda reach: jnp.square(reach * (1.0 + _REL) + _ABS * scale)
    capsule = grow(r + jnp.maximum(rho_v, rho_t))
    k2 = jnp.square(rho_v - rho_t)
    cone = grow(r + (1.0 - s) * rho_v + s * rho_t) * e2 / jnp.where(e2 > 2.0 * k2, e2 - k2, 1.0)
    bound = jnp.where(e2 > 2.0 * k2, jnp.minimum(cone, capsule), capsule)
    return valid & (off_sq <= bound)


def _compact(mask, size: int, fill: int):
    """(int32 [size] the indices where bool [M] mask holds, in order, then `fill`; their count).
    size >= M."""
    m = mask.shape[0]
    slot = _cumsum(mask) - 1
    index = jnp.full(size, fill, jnp.int32).at[jnp.where(mask, slot, size)].set(
        jnp.arange(m, dtype=jnp.int32), mode="drop")
    return index, slot[-1] + 1


def _lists_one_level(p, u, length, obstacles, valid, radius, size: int):
    """(lists int32 [Gt, size], counts [Gt]): per target group the indices of the obstacles that
    pass the cone test for some view of the group (`_group_keep`), then M (a NaN obstacle)."""
    m = obstacles.shape[0]
    keep = _group_keep(p, u, length, obstacles, valid, radius)                      # [Gt, M]
    return lax.map(lambda k: _compact(k, size, m), keep)


def _lists_two_level(p, targets, u, length, obstacles, xyz, valid, radius, size: int,
                     chunk: int):
    """`_lists_one_level` after a first level: one tapered capsule around all the group's
    cylinders (`frustum_keep`); its survivors take the cone test `chunk` at a time, appended
    to the lists. xyz: the obstacles' coordinates, 3 x [M + 1] with a NaN obstacle last."""
    gt, m = targets.shape[0], obstacles.shape[0]
    listed = jnp.append(valid, False)
    near, near_count = _compact(frustum_keep(p, targets, obstacles, valid, radius),
                                -(-m // chunk) * chunk, m)

    def add_chunk(state):
        start, lists, counts = state
        take = lax.dynamic_slice_in_dim(near, start, chunk)                         # [C]
        obs = jnp.stack([c[take] for c in xyz], axis=-1)
        keep = _group_keep(p, u, length, obs, listed[take], radius)                 # [Gt, C]
        slot = jax.vmap(_cumsum)(keep) - 1 + counts[:, None]
        lists = lists.at[jnp.arange(gt)[:, None], jnp.where(keep, slot, size)].set(
            jnp.broadcast_to(take, keep.shape), mode="drop")
        return start + chunk, lists, counts + jnp.sum(keep, axis=1, dtype=jnp.int32)

    init = (0, jnp.full((gt, size), m, jnp.int32), jnp.zeros(gt, jnp.int32))
    return lax.while_loop(lambda s: s[0] < near_count, add_chunk, init)[1:]


def _pruned_group(p, targets, obstacles, valid, radius, slab, chunk, first_level: bool):
    """[Vg, Gt, Tg] min kept perp^2 for one group of views p [Vg, 3], targets [Gt, Tg, 3]."""
    gt, tg = targets.shape[:2]
    u, length = jax.vmap(_rays, in_axes=(0, None))(p, targets.reshape(-1, 3))
    u, length = u.reshape(-1, gt, tg, 3), length.reshape(-1, gt, tg)
    r2 = jnp.square(radius)
    m = obstacles.shape[0]
    size = -(-m // slab) * slab
    # Index m, which fills the ends of the lists, is an extra NaN obstacle: never kept.
    xyz = [jnp.append(obstacles[:, k], jnp.nan) for k in range(3)]
    if first_level:
        lists, counts = _lists_two_level(p, targets, u, length, obstacles, xyz, valid, radius,
                                         size, chunk)
    else:
        lists, counts = _lists_one_level(p, u, length, obstacles, valid, radius, size)

    def one_target_group(args):
        index, count, u, length = args                        # [size], [], [Vg, Tg, 3], [Vg, Tg]
        u = [u[None, ..., k].swapaxes(0, 1) for k in range(3)]        # 3 x [Vg, 1, Tg]

        def body(state):
            start, best = state
            take = lax.dynamic_slice_in_dim(index, start, slab)                     # [S]
            d = [c[take][None, :, None] - p[:, k, None, None] for k, c in enumerate(xyz)]
            sq = _kept_perp_sq_xyz(d, u, length[:, None], r2)                       # [Vg, S, Tg]
            return start + slab, jnp.minimum(best, jnp.min(sq, axis=1))

        init = jnp.full(length.shape, jnp.inf, p.dtype)
        return lax.while_loop(lambda s: s[0] < count, body, (0, init))[1]

    best = lax.map(one_target_group,
                   (lists, counts, jnp.moveaxis(u, 1, 0), jnp.moveaxis(length, 1, 0)))
    return jnp.moveaxis(best, 0, 1)


def min_perp_distance(positions, target_points, obstacles, obstacle_mask, radius,
                      view_group: int = 16, target_group: int = 16, slab: int = 128,
                      chunk: int = 128, first_level_views: int = 128) -> jax.Array:
    """d [V, T], bitwise equal to `brute_min_perp_distance`, testing only the triples that survive
    a conservative test per group of views and then per (view, group of targets); see the module
    docstring.

    Args:
      positions: [V, 3], V >= 1.
      target_points: [T, 3].
      obstacles: [M, 3].
      obstacle_mask: [M] bool.
      radius: cylinder radius, scalar (traced).
      view_group, target_group: static sizes of the k-d groups of views and of targets that
        share one list of surviving obstacles.
      slab: static number of surviving obstacles tested per step (a `lax.while_loop` runs until
        every survivor of every group is tested, so nothing is ever dropped).
      chunk: static number of the first level's survivors given the cone test per step (again
        until all are done).
      first_level_views: static; the first level runs when V >= this. With few views a group
        spans much of the view sphere and its capsule drops (almost) nothing, so the first level
        only costs time (docs/occlusion.md has the measured threshold).
    """
    positions, target_points, obstacles = map(jnp.asarray, (positions, target_points, obstacles))
    v, t, m = positions.shape[0], target_points.shape[0], obstacles.shape[0]
    if m == 0 or t == 0:
        return jnp.full((v, t), jnp.inf, positions.dtype)
    valid = jnp.asarray(obstacle_mask) & jnp.all(jnp.isfinite(obstacles), axis=-1)
    views = _kd_groups(positions, min(view_group, v))                               # [Gv, Vg]
    groups = _kd_groups(target_points, min(target_group, t))                        # [Gt, Tg]
    targets = target_points[groups]
    first_level = v >= first_level_views
    # [Gv, Vg, Gt, Tg]
    best = lax.map(lambda idx: _pruned_group(positions[idx], targets, obstacles, valid, radius,
                                             slab, chunk, first_level), views)
    best = best.reshape(views.size, groups.size)
    # The first V (T) grouped indices are a permutation; the padding copies come after them.
    best = best[jnp.argsort(views.reshape(-1)[:v])][:, jnp.argsort(groups.reshape(-1)[:t])]
    return jnp.sqrt(best)

