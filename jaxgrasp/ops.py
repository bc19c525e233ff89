"""Point-cloud ops with the semantics of the reference PointNet++ CUDA kernels (SPEC section 2).

Every op works on one cloud (no batch axis) and is pure, so `jax.vmap` batches it. Padded points
are marked by a bool `mask` (True = real point): they are never sampled, never returned as a
neighbour and never counted.

These public functions validate shapes (at trace time) and values (on concrete arrays only, see
`jaxgrasp._checks`) and call the unchecked kernels of `jaxgrasp._point_kernels`, which jaxgrasp's
own modules call directly inside their jitted code.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxgrasp import _checks
from jaxgrasp import _point_kernels as _k
from jaxgrasp._point_kernels import batched_gather, gather_points, sq_distances

__all__ = [
    "ball_query", "batched_gather", "farthest_point_sampling", "gather_points", "knn",
    "sq_distances", "three_nn_interpolate",
]



# ---------------------------------------------------------------------------------------------
# Farthest point sampling


def farthest_point_sampling(points, n: int, mask=None) -> jax.Array:
    """Farthest point sampling (SPEC 2).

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
    points = _checks.check_points("points", points)
    count = points.shape[0]
    n = _checks.check_positive_int("n", n)
    mask = _checks.check_mask("mask", mask, count, min_valid=n)
    _checks.check_finite("points", points, mask)
    return _k.farthest_point_sampling(points, n, mask)


# ---------------------------------------------------------------------------------------------
# Ball query


def ball_query(points, centers, radius, k: int, mask=None) -> jax.Array:
    """Ball query (SPEC 2).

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
    points = _checks.check_points("points", points)
    centers = _checks.check_points("centers", centers)
    k = _checks.check_positive_int("k", k)
    mask = _checks.check_mask("mask", mask, points.shape[0])
    _checks.check_finite("points", points, mask)
    _checks.check_finite("centers", centers)
    radius = _checks.check_array("radius", radius, (), kind="float")
    if _checks.is_concrete(radius) and not float(radius) > 0:
        raise ValueError(f"radius: expected a positive finite value, got {float(radius)}")
    return _k.ball_query(points, centers, radius, k, mask)


# ---------------------------------------------------------------------------------------------
# k nearest neighbours and three-NN interpolation


def knn(query, points, k: int, mask=None):
    """k nearest valid neighbours of each query point (SPEC 2), ascending, ties by lower index.

    Args:
      query: [Q, 3] float.
      points: [N, 3] float.
      k: static int, at most N (and at most the number of valid points on eager calls).
      mask: optional [N] bool.

    Returns:
      (sq_dist [Q, k] float32, idx [Q, k] int32). Under `jit`, slots beyond the valid count have
      sq_dist = inf and repeat the nearest index.
    """
    query = _checks.check_points("query", query)
    points = _checks.check_points("points", points)
    k = _checks.check_positive_int("k", k, maximum=points.shape[0])
    mask = _checks.check_mask("mask", mask, points.shape[0], min_valid=k)
    _checks.check_finite("points", points, mask)
    _checks.check_finite("query", query)
    return _k.knn(query, points, k, mask)


def three_nn_interpolate(query, points, values, mask=None) -> jax.Array:
    """Inverse-distance interpolation from the 3 nearest valid source points (SPEC 2).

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
    query = _checks.check_points("query", query)
    points = _checks.check_points("points", points)
    count = points.shape[0]
    vector = jnp.ndim(values) == 1
    values = _checks.check_array("values", values, (count,) if vector else (count, None))
    mask = _checks.check_mask("mask", mask, count)
    _checks.check_finite("points", points, mask)
    _checks.check_finite("values", values, mask)
    _checks.check_finite("query", query)
    out = _k.three_nn_interpolate(query, points, values[:, None] if vector else values, mask)
    return out[:, 0] if vector else out
