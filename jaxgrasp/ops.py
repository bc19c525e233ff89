"""Point-cloud ops with the semantics of the reference PointNet++ CUDA kernels (docs/spec.md#2).

Every op works on one cloud (no batch axis) and is pure, so `jax.vmap` batches it. Padded points
are marked by a bool `mask` (True = real point): they are never sampled, never returned as a
neighbour and never counted.

The public ops (`__all__`) validate shapes (at trace time) and values (on concrete arrays only,
see `jaxgrasp.validation`). Each calls its unchecked kernel `<op>_unchecked`, defined here with the
same semantics and no checks: a documented internal API (not in `__all__`) that jaxgrasp's Flax
layers, models, world and the planner call inside their jitted code, where shapes were checked
once at the entry.

Distances are computed from coordinate differences, never as `|a|^2 + |b|^2 - 2 a.b`, which
cancels badly in float32 when the points are far from the origin; XLA fuses the difference into
the reduction so the `[P, Q, 3]` intermediate is not materialised.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxgrasp import validation

__all__ = [
    "ball_query", "batched_gather", "farthest_point_sampling", "gather_points", "knn",
    "sq_distances", "three_nn_interpolate",
]

_FAR = jnp.inf


# ---------------------------------------------------------------------------------------------
# Distances and gathers


def sq_distances_unchecked(a: jax.Array, b: jax.Array) -> jax.Array:
    """`sq_distances` without checks."""
    # One coordinate at a time: XLA:CPU vectorises this far better than a reduction over a
    # trailing axis of size 3 (docs/ops.md).
    return sum(jnp.square(a[:, None, i] - b[None, :, i]) for i in range(3))


def sq_distances(a, b) -> jax.Array:
    """Squared Euclidean distances between two clouds.

    Args:
      a: [P, 3] float.
      b: [Q, 3] float.

    Returns:
      [P, Q] float32, `out[p, q] = ||a_p - b_q||^2`.
    """
    return sq_distances_unchecked(validation.check_points("a", a), validation.check_points("b", b))


def gather_points_unchecked(values: jax.Array, idx: jax.Array) -> jax.Array:
    """`gather_points` without checks (out-of-range indices follow `jnp.take`'s fill rule)."""
    return jnp.take(values, idx, axis=0)


def batched_gather_unchecked(values: jax.Array, idx: jax.Array) -> jax.Array:
    """`batched_gather` without checks."""
    return jax.vmap(gather_points_unchecked)(values, idx)


def _check_indices(name: str, idx, count: int, lead=()) -> jax.Array:
    """`idx` as int32 with leading axes `lead`, every entry in [0, count) when concrete."""
    idx = validation.check_array(
        name, idx, lead + (None,) * (jnp.ndim(idx) - len(lead)), kind="int"
    )
    if validation.is_concrete(idx) and idx.size:
        host = np.asarray(idx)
        if host.min() < 0 or host.max() >= count:
            raise ValueError(f"{name}: expected indices in [0, {count}), got "
                             f"{host.min()} to {host.max()}")
    return idx


def gather_points(values, idx) -> jax.Array:
    """`values[idx]` along the first axis.

    Args:
      values: [N, ...] any dtype.
      idx: [...] int, each in [0, N).

    Returns:
      [*idx.shape, ...] of `values`' dtype.
    """
    values = validation.check_array(
        "values", values, (None,) * max(jnp.ndim(values), 1), kind="any"
    )
    return gather_points_unchecked(values, _check_indices("idx", idx, values.shape[0]))


def batched_gather(values, idx) -> jax.Array:
    """Per-row gather: `out[b] = values[b][idx[b]]`.

    Args:
      values: [Bt, N, ...] any dtype.
      idx: [Bt, ...] int, each in [0, N).

    Returns:
      [Bt, *idx.shape[1:], ...] of `values`' dtype.
    """
    values = validation.check_array(
        "values", values, (None,) * max(jnp.ndim(values), 2), kind="any"
    )
    idx = _check_indices("idx", idx, values.shape[1], lead=(values.shape[0],))
    return batched_gather_unchecked(values, idx)


# ---------------------------------------------------------------------------------------------
# Farthest point sampling


def farthest_point_sampling_unchecked(points: jax.Array, n: int, mask: jax.Array,
                                      start: jax.Array | int | None = None) -> jax.Array:
    """`farthest_point_sampling` without checks, starting at `start` (default: the first valid
    point): points [N, 3], mask [N] -> int32 [n]."""
    first = jnp.argmax(mask) if start is None else jnp.asarray(start)
    first = first.astype(jnp.int32)
    # Padded points hold -1 so they never win the argmax; real points start at +inf.
    min_sq = jnp.where(mask, _FAR, -1.0)

    def step(i, state):
        chosen, min_sq, last = state
        d = jnp.sum(jnp.square(points - points[last]), axis=-1)
        min_sq = jnp.where(mask, jnp.minimum(min_sq, d), -1.0)
        nxt = jnp.argmax(min_sq).astype(jnp.int32)  # ties: lowest index
        return chosen.at[i].set(nxt), min_sq, nxt

    chosen = jnp.zeros((n,), jnp.int32).at[0].set(first)
    chosen, _, _ = lax.fori_loop(1, n, step, (chosen, min_sq, first))
    return chosen


def farthest_point_sampling(points, n: int, mask=None) -> jax.Array:
    """Farthest point sampling (docs/spec.md#2).

    Starts at the first valid point; each step picks the valid point farthest from the chosen set
    (ties: lowest index). Memory is O(N) per step (a `lax.fori_loop`).

    Args:
      points: [N, 3] float.
      n: number of samples, a static int.
      mask: optional [N] bool, True = real point.

    Returns:
      int32 [n] indices into `points`. Under `jit`, if `n` exceeds the number of points the mask
      marks valid, the extra slots repeat already chosen points (eager calls raise instead).

    Raises:
      ValueError: bad shapes, NaN/inf points, an empty or all-masked cloud, or `n` > N (always)
        or > the valid points of a concrete mask.
    """
    points = validation.check_points("points", points)
    count = points.shape[0]
    n = validation.check_positive_int("n", n)
    mask = validation.check_mask("mask", mask, count, min_valid=n)
    validation.check_finite("points", points, mask)
    return farthest_point_sampling_unchecked(points, n, mask)


# ---------------------------------------------------------------------------------------------
# Ball query


def ball_query_unchecked(points, centers, radius, k: int, mask) -> jax.Array:
    """`ball_query` without checks: points [N, 3], centers [S, 3], mask [N] -> int32 [S, k]."""
    count = points.shape[0]
    sq = sq_distances_unchecked(centers, points)  # [S, N]
    hit = (sq < jnp.square(radius)) & mask[None, :]
    # The j-th hit in index order is where the running hit count first reaches j + 1: a binary
    # search per slot (log N steps), much cheaper on CPU than a top-k over N, and exact.
    running = jnp.cumsum(hit, axis=1, dtype=jnp.int32)
    slots = jnp.arange(1, k + 1, dtype=jnp.int32)
    first_k = jax.vmap(lambda r: jnp.searchsorted(r, slots, side="left"))(running)  # count = miss
    nearest = jnp.argmin(jnp.where(mask[None, :], sq, _FAR), axis=1).astype(jnp.int32)
    first = jnp.where(first_k[:, 0] < count, first_k[:, 0], nearest)
    return jnp.where(first_k < count, first_k, first[:, None]).astype(jnp.int32)


def ball_query(points, centers, radius, k: int, mask=None) -> jax.Array:
    """Ball query (docs/spec.md#2).

    For each centre, the first `k` point indices in index order with squared distance < r^2.
    Missing slots repeat the first hit; a centre with no hit returns its nearest valid point in
    every slot (an empty neighbourhood never yields a padded or out-of-range index).

    Args:
      points: [N, 3] float.
      centers: [S, 3] float.
      radius: scalar (may be traced).
      k: static int, slots per centre (may exceed N; slots are then repeats).
      mask: optional [N] bool.

    Returns:
      int32 [S, k] indices into `points`.
    """
    points = validation.check_points("points", points)
    centers = validation.check_points("centers", centers)
    k = validation.check_positive_int("k", k)
    mask = validation.check_mask("mask", mask, points.shape[0])
    validation.check_finite("points", points, mask)
    validation.check_finite("centers", centers)
    radius = validation.check_array("radius", radius, (), kind="float")
    if validation.is_concrete(radius) and not float(radius) > 0:
        raise ValueError(f"radius: expected a positive finite value, got {float(radius)}")
    return ball_query_unchecked(points, centers, radius, k, mask)


# ---------------------------------------------------------------------------------------------
# k nearest neighbours and three-NN interpolation


def knn_unchecked(query, points, k: int, mask):
    """`knn` without checks: query [Q, 3], points [N, 3], mask [N] -> (sq_dist [Q, k], int32 idx
    [Q, k])."""
    sq = jnp.where(mask[None, :], sq_distances_unchecked(query, points), _FAR)
    # The barrier keeps XLA:CPU on its fast top-k: any use of the indices fused after it makes XLA
    # fall back to a full sort of every row (docs/ops.md).
    neg_sq, idx = lax.optimization_barrier(lax.top_k(-sq, k))  # ties: lower index first
    sq = -neg_sq
    # Slots beyond the valid count keep sq = inf; point them at the nearest valid point rather
    # than at padding so a caller's gather never reads a padded row.
    return sq, jnp.where(jnp.isinf(sq), idx[:, :1], idx).astype(jnp.int32)


def knn(query, points, k: int, mask=None):
    """k nearest valid neighbours of each query (docs/spec.md#2), ascending, ties by lower index.

    Args:
      query: [Q, 3] float.
      points: [N, 3] float.
      k: static int, at most N (and at most the number of valid points on eager calls).
      mask: optional [N] bool.

    Returns:
      (sq_dist [Q, k] float32, idx [Q, k] int32). Under `jit`, slots beyond the valid count have
      sq_dist = inf and repeat the nearest index.
    """
    query = validation.check_points("query", query)
    points = validation.check_points("points", points)
    k = validation.check_positive_int("k", k, maximum=points.shape[0])
    mask = validation.check_mask("mask", mask, points.shape[0], min_valid=k)
    validation.check_finite("points", points, mask)
    validation.check_finite("query", query)
    return knn_unchecked(query, points, k, mask)


def three_nn_weights_unchecked(query, points, mask):
    """Indices [Q, 3] and inverse-distance weights [Q, 3] (sum 1) of the 3 nearest valid points
    (`three_nn_interpolate`'s weights; no checks)."""
    sq, idx = knn_unchecked(query, points, min(3, points.shape[0]), mask)
    # The floor keeps the gradient of sqrt finite for a query sitting on a source point; it is far
    # below float32 resolution of any real distance. inf (missing neighbour) gives weight 0.
    dist = jnp.sqrt(jnp.maximum(sq, 1e-20))
    inv = 1.0 / (dist + 1e-8)
    return idx, inv / jnp.sum(inv, axis=-1, keepdims=True)


def three_nn_interpolate_unchecked(query, points, values, mask):
    """`three_nn_interpolate` without checks: query [Q, 3], points [N, 3], values [N, C],
    mask [N] -> [Q, C]."""
    idx, weights = three_nn_weights_unchecked(query, points, mask)
    return jnp.einsum("qk,qkc->qc", weights, gather_points_unchecked(values, idx))


def three_nn_interpolate(query, points, values, mask=None) -> jax.Array:
    """Inverse-distance interpolation from the 3 nearest valid source points (docs/spec.md#2).

    Weights are `1 / (d + 1e-8)` normalised to sum 1. With fewer than 3 valid source points the
    missing neighbours get weight 0. (Feature propagation concatenates the skip features itself.)

    Args:
      query: [Q, 3] float.
      points: [N, 3] float, the source points.
      values: [N, C] float (a [N] vector is accepted and gives [Q]).
      mask: optional [N] bool over the source points.

    Returns:
      [Q, C] float32 (or [Q] for vector `values`).
    """
    query = validation.check_points("query", query)
    points = validation.check_points("points", points)
    count = points.shape[0]
    vector = jnp.ndim(values) == 1
    values = validation.check_array("values", values, (count,) if vector else (count, None))
    mask = validation.check_mask("mask", mask, count)
    validation.check_finite("points", points, mask)
    validation.check_finite("values", values, mask)
    validation.check_finite("query", query)
    out = three_nn_interpolate_unchecked(query, points, values[:, None] if vector else values,
                                         mask)
    return out[:, 0] if vector else out
