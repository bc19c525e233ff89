"""Camera geometry shared by the synthetic world and the view planner (docs/spec.md#7.2), in JAX.

One implementation each of the look-at rule and of the spherical view band. Both are pure JAX, so
the planner traces them inside its jitted code; NumPy callers (the world's renderer) pass arrays
and take `np.asarray` of the result. Elevations are degrees (`_deg` names), as everywhere in the
project; the band converts them to radians in float64 NumPy.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp import ops, validation

__all__ = [
    "TOP_DOWN_TOLERANCE", "band_directions", "fibonacci_sphere", "look_at_rotation",
    "safe_normalize",
]

#: docs/spec.md#7.2's "||rx|| ~ 0" (top-down view): below this, camera x is world x projected
#: orthogonal
#: to the view direction.
TOP_DOWN_TOLERANCE = 1e-3


def safe_normalize(x: jax.Array, axis: int = -1) -> jax.Array:
    """x / ||x|| with 0 for a zero vector (and a finite gradient there)."""
    sq = jnp.sum(jnp.square(x), axis=axis, keepdims=True)
    safe = jnp.where(sq > 0, sq, 1.0)
    return jnp.where(sq > 0, x / jnp.sqrt(safe), 0.0)


def look_at_rotation(position: jax.Array, target: jax.Array) -> jax.Array:
    """Camera rotation from `position` at `target` (docs/spec.md#7.2, OpenCV axes). Unchecked.

    `v = (target - p)/||target - p||`, `rx = v x [0,0,1]`, `R = [rx/|rx|, (v x rx)/|v x rx|, v]`:
    camera x is horizontal, camera y points down the image (towards -z in the world for a level
    camera). Top-down views (||rx|| < TOP_DOWN_TOLERANCE) use `rx = [1,0,0]` projected orthogonal
    to v.

    Args:
      position: [3] float camera centre.
      target: [3] float point to look at.

    Returns:
      [3, 3] rotation, columns camera x, y, z (world <- camera).
    """
    v = safe_normalize(target - position)
    rx = jnp.cross(v, jnp.array([0.0, 0.0, 1.0], v.dtype))
    ex = jnp.array([1.0, 0.0, 0.0], v.dtype)
    fallback = ex - jnp.dot(ex, v) * v
    rx = jnp.where(jnp.linalg.norm(rx) < TOP_DOWN_TOLERANCE, fallback, rx)
    rx = safe_normalize(rx)
    ry = safe_normalize(jnp.cross(v, rx))
    return jnp.stack([rx, ry, v], axis=1)


def fibonacci_sphere(n: int) -> np.ndarray:
    """[n, 3] float64 nearly uniform unit vectors (golden-angle spiral, z from +1 to -1)."""
    i = np.arange(n, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * i / n
    rho = np.sqrt(1.0 - z * z)
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def band_directions(count: int, min_elevation_deg: float, max_elevation_deg: float,
                    dense: int) -> jax.Array:
    """`count` unit directions spread evenly over the elevation band of the sphere.

    Farthest point sampling (from the band's first spiral point) over a Fibonacci sphere of
    `dense` points restricted to elevations in [min_elevation_deg, max_elevation_deg] above the
    horizontal plane. Deterministic: the same arguments give the same directions.

    Args:
      count: number of directions, a static int >= 1.
      min_elevation_deg, max_elevation_deg: the band, static degrees in [-90, 90].
      dense: points of the spiral over the whole sphere.

    Returns:
      [count, 3] float32 unit vectors.

    Raises:
      ValueError: count < 1, a bad band, or a band holding fewer than `count` spiral points.
    """
    count = validation.check_positive_int("count", count)
    dense = validation.check_positive_int("dense", dense)
    if not -90.0 <= min_elevation_deg <= max_elevation_deg <= 90.0:
        raise ValueError(f"elevation band: need -90 <= min <= max <= 90 (degrees), got "
                         f"[{min_elevation_deg}, {max_elevation_deg}]")
    lo_rad, hi_rad = np.radians(np.asarray([min_elevation_deg, max_elevation_deg], np.float64))
    sphere = fibonacci_sphere(dense)
    elevation_rad = np.arcsin(np.clip(sphere[:, 2], -1.0, 1.0))
    band = sphere[(elevation_rad >= lo_rad) & (elevation_rad <= hi_rad)]
    if len(band) < count:
        raise ValueError(f"elevation band [{min_elevation_deg}, {max_elevation_deg}] deg holds "
                         f"only {len(band)} of {dense} dense points; need {count} (raise dense)")
    band = jnp.asarray(band, jnp.float32)
    return band[ops.farthest_point_sampling_unchecked(band, count, jnp.ones((len(band),), bool))]
