"""Candidate camera positions and camera orientation (SPEC 7.2).

Positions are in the object frame (origin at the centroid c, z up); add c for another frame.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp import _checks, ops
from jaxgrasp.world.camera import TOP_DOWN_TOLERANCE


def _fibonacci_sphere(n: int) -> np.ndarray:
    """[n, 3] nearly uniform unit vectors (golden-angle spiral, z from +1 to -1)."""
    i = np.arange(n, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * i / n
    rho = np.sqrt(1.0 - z * z)
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def candidate_views(n: int, radius: float, min_elevation: float, max_elevation: float,
                    density: int = 32) -> jax.Array:
    """Evenly spread camera positions on a spherical band around the origin.

    Farthest point sampling (starting at the band's first spiral point) over a Fibonacci sphere
    with `density * n` points over the whole sphere, keeping those with elevation in
    [min_elevation, max_elevation]. Deterministic: the same arguments give the same views.

    Args:
      n: number of views, a static int >= 1.
      radius: distance from the centroid, metres.
      min_elevation, max_elevation: radians above the horizontal plane, in [-pi/2, pi/2].
      density: dense points per requested view over the full sphere.

    Returns:
      [n, 3] float32 positions, ||p|| = radius.

    Raises:
      ValueError: n < 1, bad band, or a band too thin to hold n dense points.
    """
    n = _checks.check_positive_int("n", n)
    if not -math.pi / 2 <= min_elevation <= max_elevation <= math.pi / 2:
        raise ValueError(f"elevation band: need -pi/2 <= min <= max <= pi/2, got "
                         f"[{min_elevation}, {max_elevation}]")
    if not radius > 0:
        raise ValueError(f"radius: expected > 0, got {radius}")
    dense = _fibonacci_sphere(density * n)
    elevation = np.arcsin(np.clip(dense[:, 2], -1.0, 1.0))
    band = dense[(elevation >= min_elevation) & (elevation <= max_elevation)]
    if len(band) < n:
        raise ValueError(f"elevation band [{min_elevation}, {max_elevation}] holds only "
                         f"{len(band)} of {len(dense)} dense points; need {n} (raise density)")
    band = jnp.asarray(band, jnp.float32)
    idx = ops._farthest_point_sampling(band, n, jnp.ones((len(band),), bool))
    return radius * band[idx]


def safe_normalize(x: jax.Array, axis: int = -1) -> jax.Array:
    """x / ||x|| with 0 for a zero vector (and a finite gradient there)."""
    sq = jnp.sum(jnp.square(x), axis=axis, keepdims=True)
    safe = jnp.where(sq > 0, sq, 1.0)
    return jnp.where(sq > 0, x / jnp.sqrt(safe), 0.0)


def look_at_unchecked(position: jax.Array, target: jax.Array) -> jax.Array:
    """Unchecked, traceable kernel of `look_at`."""
    v = safe_normalize(target - position)
    rx = jnp.cross(v, jnp.array([0.0, 0.0, 1.0], v.dtype))
    # Top-down: v x z vanishes; use world x projected orthogonal to v instead.
    ex = jnp.array([1.0, 0.0, 0.0], v.dtype)
    fallback = ex - jnp.dot(ex, v) * v
    rx = jnp.where(jnp.linalg.norm(rx) < TOP_DOWN_TOLERANCE, fallback, rx)
    rx = safe_normalize(rx)
    ry = safe_normalize(jnp.cross(v, rx))
    return jnp.stack([rx, ry, v], axis=1)


def look_at(position, target) -> jax.Array:
    """Camera rotation looking from `position` at `target` (SPEC 7.2, OpenCV axes).

    `v = (target - p)/||target - p||`, `rx = v x [0,0,1]`, `R = [rx/|rx|, (v x rx)/|v x rx|, v]`:
    camera x is horizontal, camera y points down the image (towards -z in the world for a level
    camera). Top-down views (||rx|| < 1e-3) use `rx = [1,0,0]` projected orthogonal to v.

    Args:
      position: [3] float camera centre.
      target: [3] float point to look at.

    Returns:
      [3, 3] float32 rotation, columns camera x, y, z (world <- camera).
    """
    position = _checks.check_array("position", position, (3,))
    target = _checks.check_array("target", target, (3,))
    return look_at_unchecked(position, target)


def in_field_of_view(rotation, position, points, mask=None, width: int = 640, height: int = 480,
                     fx: float = 540.0, fy: float = 540.0) -> jax.Array:
    """Which points project inside the image of a pinhole camera (principal point at the centre).

    Args:
      rotation: [3, 3] world <- camera rotation (columns camera x, y, z).
      position: [3] camera centre.
      points: [N, 3] world points.
      mask: optional [N] bool.
      width, height, fx, fy: intrinsics in pixels.

    Returns:
      [N] bool: in front of the camera and inside the image (False for masked points).
    """
    cam = (points - position) @ rotation
    z = cam[:, 2]
    safe = jnp.where(z > 0, z, 1.0)
    u = fx * cam[:, 0] / safe + 0.5 * width
    v = fy * cam[:, 1] / safe + 0.5 * height
    inside = (z > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    return inside if mask is None else inside & mask
