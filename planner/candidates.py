"""Candidate camera positions and the field-of-view test (docs/spec.md#7.2).

Positions are in the object frame (origin at the centroid c, z up); add c for another frame.
Camera orientation is `jaxgrasp.geometry.look_at_rotation`, the rule the world's cameras share.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxgrasp import validation
from jaxgrasp.geometry import band_directions
from jaxgrasp.world.camera import Intrinsics

#: Views `candidate_views` spreads at most: the farthest point sampling costs n x density * n
#: (quadratic in n: 32768 views took 102 s; 4096 take 4 s, compile included, on the 2-core
#: machine under load).
MAX_VIEWS = 4096


def candidate_views(n: int, radius: float, min_elevation_deg: float, max_elevation_deg: float,
                    density: int = 32) -> jax.Array:
    """Evenly spread camera positions on a spherical band around the origin.

    Farthest point sampling (starting at the band's first spiral point) over a Fibonacci sphere
    with `density * n` points over the whole sphere, keeping those with elevation in
    [min_elevation_deg, max_elevation_deg]. Deterministic: the same arguments give the same views.

    Args:
      n: number of views, a static int >= 1.
      radius: distance from the centroid, metres.
      min_elevation_deg, max_elevation_deg: degrees above the horizontal plane, in [-90, 90]
        (`PlannerConfig`'s band).
      density: dense points per requested view over the full sphere.

    Returns:
      [n, 3] float32 positions, ||p|| = radius.

    Raises:
      ValueError: n < 1 or above `MAX_VIEWS`, bad band, or a band too thin to hold n dense
        points.
    """
    n = validation.check_positive_int("n", n)
    validation.check_range("n", n, 1, MAX_VIEWS, integer=True)
    validation.check_range("radius", radius, 0.0, low_open=True)
    return radius * band_directions(n, min_elevation_deg, max_elevation_deg, density * n)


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
