"""The unchecked point-cloud kernels behind `jaxgrasp.ops` (internal API).

`jaxgrasp.ops` validates its arguments and calls these; jaxgrasp's own modules (Flax layers, the
models, the world, the planner) call them directly inside their jitted code, where shapes were
checked once at the entry. Semantics are those of `jaxgrasp.ops` (SPEC section 2); nothing here
checks shapes or values.

Distances are computed from coordinate differences, never as `|a|^2 + |b|^2 - 2 a.b`, which
cancels badly in float32 when the points are far from the origin; XLA fuses the difference into
the reduction so the `[P, Q, 3]` intermediate is not materialised.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

_FAR = jnp.inf


def sq_distances(a: jax.Array, b: jax.Array) -> jax.Array:
    """Squared Euclidean distances.

    Args:
      a: [P, 3] float32.
      b: [Q, 3] float32.

    Returns:
      [P, Q] float32, `out[p, q] = ||a_p - b_q||^2`.
    """
    # One coordinate at a time: XLA:CPU vectorises this about 5x better than a reduction over a
    # trailing axis of size 3.
    return sum(jnp.square(a[:, None, i] - b[None, :, i]) for i in range(3))


def gather_points(values: jax.Array, idx: jax.Array) -> jax.Array:
    """`values[idx]` along the first axis: values [N, ...], idx [...] int -> [..., ...]."""
    return jnp.take(values, idx, axis=0)


def batched_gather(values: jax.Array, idx: jax.Array) -> jax.Array:
    """Per-batch gather: values [Bt, N, ...], idx [Bt, ...] -> [Bt, ..., ...]."""
    return jax.vmap(gather_points)(values, idx)


def farthest_point_sampling(points: jax.Array, n: int, mask: jax.Array,
                            start: jax.Array | int | None = None) -> jax.Array:
    """FPS: points [N,3], mask [N] -> int32 [n], from `start` (default: the first valid point)."""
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


def ball_query(points, centers, radius, k: int, mask) -> jax.Array:
    """Ball query: points [N,3], centers [S,3], mask [N] -> int32 [S,k]."""
    count = points.shape[0]
    sq = sq_distances(centers, points)  # [S, N]
    hit = (sq < jnp.square(radius)) & mask[None, :]
    # The j-th hit in index order is where the running hit count first reaches j + 1: a binary
    # search per slot (log N steps), much cheaper on CPU than a top-k over N, and exact.
    running = jnp.cumsum(hit, axis=1, dtype=jnp.int32)
    slots = jnp.arange(1, k + 1, dtype=jnp.int32)
    first_k = jax.vmap(lambda r: jnp.searchsorted(r, slots, side="left"))(running)  # count = miss
    nearest = jnp.argmin(jnp.where(mask[None, :], sq, _FAR), axis=1).astype(jnp.int32)
    first = jnp.where(first_k[:, 0] < count, first_k[:, 0], nearest)
    return jnp.where(first_k < count, first_k, first[:, None]).astype(jnp.int32)


def knn(query, points, k: int, mask):
    """kNN: query [Q,3], points [N,3], mask [N] -> (sq_dist [Q,k], int32 idx [Q,k])."""
    sq = jnp.where(mask[None, :], sq_distances(query, points), _FAR)
    # The barrier keeps XLA:CPU on its fast top-k: any use of the indices fused after it makes
    # XLA fall back to a full sort of every row (about 30x slower at 6144 x 1024, k = 16).
    neg_sq, idx = lax.optimization_barrier(lax.top_k(-sq, k))  # ties: lower index first
    sq = -neg_sq
    # Slots beyond the valid count keep sq = inf; point them at the nearest valid point rather
    # than at padding so a caller's gather never reads a padded row.
    return sq, jnp.where(jnp.isinf(sq), idx[:, :1], idx).astype(jnp.int32)


def three_nn_weights(query, points, mask):
    """Indices [Q,3] and inverse-distance weights [Q,3] (sum 1) of the 3 nearest valid points."""
    sq, idx = knn(query, points, min(3, points.shape[0]), mask)
    # The floor keeps the gradient of sqrt finite for a query sitting on a source point; it is far
    # below float32 resolution of any real distance. inf (missing neighbour) gives weight 0.
    dist = jnp.sqrt(jnp.maximum(sq, 1e-20))
    inv = 1.0 / (dist + 1e-8)
    return idx, inv / jnp.sum(inv, axis=-1, keepdims=True)


def three_nn_interpolate(query, points, values, mask):
    """Interpolation: query [Q,3], points [N,3], values [N,C], mask [N] -> [Q,C]."""
    idx, weights = three_nn_weights(query, points, mask)
    return jnp.einsum("qk,qkc->qc", weights, gather_points(values, idx))
