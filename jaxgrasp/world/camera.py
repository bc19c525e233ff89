"""Pinhole cameras, OpenCV convention: camera x right, y down, z along the optical axis.

A camera pose is the camera-to-world 4x4 `T` (columns of `T[:3, :3]` are the camera axes in the
world). Pixel (u, v) = (column, row) looks along camera direction ((u - cx) / fx, (v - cy) / fy, 1);
integer u, v are pixel centres. Depth is the z coordinate in the camera frame (not the range).
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from jaxgrasp import geometry

__all__ = [
    "Intrinsics",
    "backproject",
    "check_pose",
    "look_at_pose",
    "pixel_directions",
    "project",
]

_look_at_rotation = jax.jit(geometry.look_at_rotation)


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics; the default is the 640x480, fx = fy = 540 camera of the benchmark."""

    width: int = 640
    height: int = 480
    fx: float = 540.0
    fy: float = 540.0
    cx: float = 319.5
    cy: float = 239.5

    @property
    def matrix(self) -> np.ndarray:
        """[3, 3] K."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]])

    def scaled(self, factor: float) -> Intrinsics:
        """The same field of view at `factor` times the resolution (for quick tests)."""
        w, h = max(1, round(self.width * factor)), max(1, round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        return Intrinsics(w, h, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                          (self.cy + 0.5) * sy - 0.5)


def check_pose(pose, name: str = "pose") -> np.ndarray:
    """`pose` as a float64 [4, 4] rigid transform; ValueError naming `name` otherwise."""
    pose = np.asarray(pose, np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"{name}: expected shape [4, 4], got {list(pose.shape)}")
    r = pose[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or not np.isfinite(pose).all():
        raise ValueError(f"{name}: rotation part is not orthonormal")
    return pose


def look_at_pose(eye, target) -> np.ndarray:
    """Camera-to-world pose [4, 4] float64 at `eye` [3] looking at `target` [3], image 'up' toward
    world +z: docs/spec.md#7.2's rule, `jaxgrasp.geometry.look_at_rotation` (the planner's too)."""
    eye, target = (np.asarray(a, np.float32).reshape(3) for a in (eye, target))
    pose = np.eye(4)
    pose[:3, :3] = np.asarray(_look_at_rotation(eye, target))
    pose[:3, 3] = eye
    return pose


def pixel_directions(intr: Intrinsics) -> np.ndarray:
    """[H * W, 3] camera-frame ray directions with z = 1, row-major over (v, u)."""
    v, u = np.mgrid[0:intr.height, 0:intr.width]
    return np.stack([(u.ravel() - intr.cx) / intr.fx, (v.ravel() - intr.cy) / intr.fy,
                     np.ones(u.size)], -1)


def project(points: np.ndarray, intr: Intrinsics, pose: np.ndarray):
    """World points [N, 3] -> pixel coordinates [N, 2] (u, v) and camera depth [N]."""
    cam = (np.asarray(points) - pose[:3, 3]) @ pose[:3, :3]
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([intr.fx * cam[:, 0] / z + intr.cx, intr.fy * cam[:, 1] / z + intr.cy], -1)
    return uv, z


def backproject(depth: np.ndarray, intr: Intrinsics, pose: np.ndarray):
    """Depth image [H, W] (0 = no return) -> world points [N, 3] and flat pixel indices [N]."""
    flat = np.flatnonzero(depth.ravel() > 0)
    return backproject_pixels(depth, flat, intr, pose), flat


def backproject_pixels(depth: np.ndarray, flat: np.ndarray, intr: Intrinsics,
                       pose: np.ndarray) -> np.ndarray:
    """World points [N, 3] of the pixels `flat` [N] (flat indices) of a depth image [H, W]."""
    cam = pixel_directions(intr)[flat] * depth.ravel()[flat, None]
    return cam @ pose[:3, :3].T + pose[:3, 3]
