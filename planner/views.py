"""Candidate camera positions and camera orientation (SPEC 7.2).

Positions are in the object frame (origin at the centroid c, z up); add c for another frame.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxgrasp import _checks
from jaxgrasp.geometry import band_directions
from jaxgrasp.geometry import look_at_rotation
from jaxgrasp.world.camera import Intrinsics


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
    if not radius > 0:
        raise ValueError(f"radius: expected > 0, got {radius}")
    return radius * band_directions(n, min_elevation, max_elevation, density * n)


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
    return look_at_rotation(position, target)


def in_field_of_view(rotation, position, points, mask=None,
                     intrinsics: Intrinsics = Intrinsics()) -> jax.Array:
    """Which points project inside the image of `intrinsics` (`world.camera.project`'s rule).

    Args:
      rotation: [3, 3] world <- camera rotation (columns camera x, y, z).
      position: [3] camera centre.
      points: [N, 3] world points.
      mask: optional [N] bool.
      intrinsics: the pinhole camera (principal point cx, cy; integer pixels are pixel centres).

    Returns:
      [N] bool: in front of the camera and inside the image (False for masked points).
    """
    cam = (points - position) @ rotation
    z = cam[:, 2]
    safe = jnp.where(z > 0, z, 1.0)
    u = intrinsics.fx * cam[:, 0] / safe + intrinsics.cx
    v = intrinsics.fy * cam[:, 1] / safe + intrinsics.cy
    inside = ((z > 0) & (u >= -0.5) & (u < intrinsics.width - 0.5)
              & (v >= -0.5) & (v < intrinsics.height - 0.5))
    return inside if mask is None else inside & mask
