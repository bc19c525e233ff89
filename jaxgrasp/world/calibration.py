"""A view's depth scale, recovered from the table it sees.

The world's sensor noise (`render.apply_depth_noise`, VGN's) multiplies each image's depth by one
Gamma(1000, 1/1000) factor (std 3.2 %: about 2 cm at 0.6 m), so a whole view, and the object in it,
lies a few centimetres nearer or farther than it is, and two fused views disagree by as much. A
robot that knows its table's height can undo most of that: a point of the table observed at
`p` from the camera at `c` lies at `c + g (q - c)` for its true point `q` with `q_z = table_z`, so
`g = (p_z - c_z) / (table_z - c_z)` on every table pixel (the median, against the smooth field).

    view = calibration.rescale_view(world_scene.observe(scene, pose, noise_rng=rng))
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgrasp.world.render import TABLE

__all__ = ["MIN_TABLE_POINTS", "depth_scale", "rescale_view"]

#: Fewer table points than this leave a view as it is (no estimate).
MIN_TABLE_POINTS = 50


def depth_scale(points: np.ndarray, viewpoint: np.ndarray, table_z: float = 0.0) -> float:
    """The depth factor g of one view from its table points [T, 3] seen from `viewpoint` [3]:
    the median of `(p_z - c_z) / (table_z - c_z)`; 1.0 when fewer than `MIN_TABLE_POINTS`.

    Raises:
      ValueError: the camera is not above the table (`viewpoint[2] <= table_z`).
    """
    c = np.asarray(viewpoint, np.float64)
    if c[2] <= table_z:
        raise ValueError(f"viewpoint: the camera at height {c[2]:.3f} m is not above the table "
                         f"(z = {table_z})")
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points) < MIN_TABLE_POINTS:
        return 1.0
    return float(np.median((points[:, 2] - c[2]) / (table_z - c[2])))


def rescale_view(view, table_z: float = 0.0):
    """`view` (a `world.scene.View`) with every point moved to `c + (p - c) / g`, g its
    `depth_scale` from its table points, and its depth image divided by g (so an occupancy grid
    integrated from the image agrees with the points)."""
    c = np.asarray(view.viewpoint, np.float64)
    g = depth_scale(view.points[view.object_index == TABLE], c, table_z)
    points = (c + (view.points.astype(np.float64) - c) / g).astype(np.float32)
    image = dataclasses.replace(view.image, depth=(view.image.depth / g).astype(np.float32))
    return dataclasses.replace(view, points=points, image=image)
