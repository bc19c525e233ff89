"""Pinhole cameras, OpenCV convention: camera x right, y down, z along the optical axis.

A camera pose is the camera-to-world 4x4 `T` (columns of `T[:3, :3]` are the camera axes in the
world). Pixel (u, v) = (column, row) looks along camera direction ((u - cx) / fx, (v - cy) / fy, 1);
integer u, v are pixel centres. Depth is the z coordinate in the camera frame (not the range).
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: SPEC 7.2's "||rx|| ~ 0" (top-down view): below this, x is world x projected orthogonal to the
#: view direction. `planner.look_at` (the JAX twin used inside the jitted planner) uses it too.
TOP_DOWN_TOLERANCE = 1e-3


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


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world pose [4, 4] at `eye` looking at `target` with the image 'up' toward `up`.

    Matches SPEC section 7: z = v = (target - eye) / |.|, x = v x up (normalised), y = z x x. A view
    along `up` (top-down) uses x = [1, 0, 0] projected orthogonal to v.
    """
    eye, target, up = (np.asarray(a, np.float64) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < TOP_DOWN_TOLERANCE:
        x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, np.cross(z, x), z, eye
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
    cam = pixel_directions(intr)[flat] * depth.ravel()[flat, None]
    return cam @ pose[:3, :3].T + pose[:3, 3], flat
