"""Depth rendering by ray casting, optional VGN-style depth noise, and ray helpers.

Rays go through trimesh: Intel Embree (embreex) when installed, else trimesh's native NumPy/rtree
tracer; `use_embree=False` forces the native one, `True` requires Embree (None picks). The table is
intersected analytically (a square in the plane z = table_z), so its depth is exact.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh
from scipy import ndimage

from jaxgrasp.world import camera

__all__ = [
    "HAS_EMBREE",
    "TABLE",
    "DepthImage",
    "all_hits",
    "apply_depth_noise",
    "first_hits",
    "intersector",
    "render_depth",
]

HAS_EMBREE = bool(trimesh.ray.has_embree)
if HAS_EMBREE:
    from trimesh.ray import ray_pyembree

#: object_index of pixels/points on the table, and of rays that hit nothing.
TABLE, EMPTY = -2, -1


def intersector(mesh: trimesh.Trimesh, use_embree: bool | None = None):
    """A trimesh RayMeshIntersector for `mesh` (cached on the mesh)."""
    embree = HAS_EMBREE if use_embree is None else use_embree
    if embree and not HAS_EMBREE:
        raise RuntimeError("use_embree=True but embreex is not installed")
    key = "_jaxgrasp_embree" if embree else "_jaxgrasp_native"
    cached = mesh.__dict__.get(key)
    if cached is None:
        if embree:
            cached = ray_pyembree.RayMeshIntersector(mesh)
        else:
            cached = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
        mesh.__dict__[key] = cached
    return cached


def first_hits(mesh, origins, directions, use_embree=None):
    """First intersection along each ray (directions need not be unit).

    Returns:
      t [R] (hit = origin + t * direction; inf where none) and face [R] int64 (-1 where none).
    """
    origins = np.asarray(origins, np.float64)
    directions = np.asarray(directions, np.float64)
    t = np.full(len(origins), np.inf)
    face = np.full(len(origins), -1, np.int64)
    if len(origins) == 0:
        return t, face
    tri, ray, loc = intersector(mesh, use_embree).intersects_id(
        origins, directions, multiple_hits=False, return_locations=True)
    if len(ray):
        d = directions[ray]
        hit_t = np.sum((loc - origins[ray]) * d, -1) / np.sum(d * d, -1)
        # The native tracer may return several hits per ray even when asked for one: keep the first.
        order = np.lexsort((hit_t, ray))
        ray, tri, hit_t = ray[order], tri[order], hit_t[order]
        keep = np.r_[True, ray[1:] != ray[:-1]]
        t[ray[keep]], face[ray[keep]] = hit_t[keep], tri[keep]
    return t, face


def all_hits(mesh, origins, directions, use_embree=None):
    """Every intersection: (ray index [K], face [K], location [K, 3])."""
    tri, ray, loc = intersector(mesh, use_embree).intersects_id(
        np.asarray(origins, np.float64), np.asarray(directions, np.float64),
        multiple_hits=True, return_locations=True)
    return ray, tri, loc


@dataclasses.dataclass(frozen=True)
class DepthImage:
    """One rendered view.

    Attributes:
      depth: [H, W] float32 camera z in metres, 0 where nothing was hit.
      object_index: [H, W] int16 scene object hit (0 = target), TABLE or EMPTY.
      part: [H, W] int16 part index within that object, -1 off objects.
      pose: [4, 4] camera-to-world pose.
      intrinsics: the camera.
      true_depth: [H, W] float32 the depth before sensor noise, or None when no noise was added
        (then `depth` is the true one).
    """

    depth: np.ndarray
    object_index: np.ndarray
    part: np.ndarray
    pose: np.ndarray
    intrinsics: camera.Intrinsics
    true_depth: np.ndarray | None = None


def render_depth(mesh: trimesh.Trimesh | None, pose: np.ndarray,
                 intr: camera.Intrinsics = camera.Intrinsics(), *,
                 face_object: np.ndarray | None = None, face_part: np.ndarray | None = None,
                 table_z: float | None = None, table_half_extent: float = 0.5,
                 use_embree: bool | None = None, noise_rng: np.random.Generator | None = None,
                 noise: float = 1.0, max_depth: float = 3.0) -> DepthImage:
    """Ray-casts a depth image of `mesh` (and optionally the table) from camera `pose`.

    Args:
      mesh: world-frame triangles, or None for the table alone.
      face_object, face_part: per-face labels copied to the hit pixels (default 0 / -1).
      table_z: height of the table plane (a square of half side `table_half_extent` around the
        world origin); None for no table.
      noise_rng: when given, VGN-style depth noise (`apply_depth_noise`) is added, `noise` times
        its default strength (0: none), and the noise-free depth is kept as `true_depth`.
      max_depth: returns beyond this are dropped (depth 0).
    """
    pose = camera.check_pose(pose)
    dirs_cam = camera.pixel_directions(intr)
    dirs = dirs_cam @ pose[:3, :3].T
    origins = np.broadcast_to(pose[:3, 3], dirs.shape)
    t = np.full(len(dirs), np.inf)
    obj = np.full(len(dirs), EMPTY, np.int16)
    part = np.full(len(dirs), -1, np.int16)
    if mesh is not None and len(mesh.faces):
        rays = _rays_in_box(mesh.bounds, pose, intr)
        t_in, face_in = first_hits(mesh, origins[rays], dirs[rays], use_embree)
        t[rays] = t_in
        face = np.full(len(dirs), -1, np.int64)
        face[rays] = face_in
        hit = face >= 0
        obj[hit] = 0 if face_object is None else face_object[face[hit]]
        if face_part is not None:
            part[hit] = face_part[face[hit]]
    if table_z is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            tt = (table_z - pose[2, 3]) / dirs[:, 2]
        xy = pose[:2, 3] + tt[:, None] * dirs[:, :2]
        on = (tt > 0) & (np.abs(xy) <= table_half_extent).all(1) & (tt < t)
        t[on], obj[on], part[on] = tt[on], TABLE, -1
    # dirs_cam has z = 1, so the ray parameter is the camera depth.
    depth = np.where(np.isfinite(t) & (t <= max_depth), t, 0.0).reshape(intr.height, intr.width)
    far = depth.ravel() == 0
    obj[far], part[far] = EMPTY, -1
    shape = (intr.height, intr.width)
    true_depth = None
    if noise_rng is not None and noise > 0:
        true_depth = depth.astype(np.float32)
        depth = apply_depth_noise(depth, noise_rng, strength=noise)
    return DepthImage(depth.astype(np.float32), obj.reshape(shape), part.reshape(shape), pose, intr,
                      true_depth)


def _rays_in_box(bounds, pose, intr) -> np.ndarray:
    """Flat indices of the pixels inside the image of the mesh's bounding box: the only rays that
    can hit it (all of them when the camera is inside or beside the box's depth range)."""
    corners = np.stack(np.meshgrid(*bounds.T, indexing="ij"), -1).reshape(-1, 3)
    uv, z = camera.project(corners, intr, pose)
    if (z <= 1e-6).any():
        return np.arange(intr.width * intr.height)
    u0, v0 = np.floor(uv.min(0)).astype(int) - 1
    u1, v1 = np.ceil(uv.max(0)).astype(int) + 1
    u0, u1 = max(u0, 0), min(u1, intr.width - 1)
    v0, v1 = max(v0, 0), min(v1, intr.height - 1)
    if u0 > u1 or v0 > v1:
        return np.zeros(0, np.int64)
    v, u = np.mgrid[v0:v1 + 1, u0:u1 + 1]
    return (v * intr.width + u).ravel()


def apply_depth_noise(depth: np.ndarray, rng: np.random.Generator, gamma_shape: float = 1000.0,
                      gp_sigma: float = 0.005, gp_rescale: int = 4,
                      strength: float = 1.0) -> np.ndarray:
    """VGN's 'dex' noise: a per-image multiplicative Gamma(k, 1/k) factor plus a smooth Gaussian
    field (sigma `gp_sigma` m on a 1/`gp_rescale` grid, bilinearly upsampled) on valid pixels.

    `strength` scales both standard deviations (the factor's is 1/sqrt(k)): k becomes
    gamma_shape / strength^2 and sigma gp_sigma * strength; 1 is VGN's model."""
    if strength <= 0:
        raise ValueError(f"strength: expected > 0 (leave the noise out for none), got {strength}")
    h, w = depth.shape
    shape = gamma_shape / strength ** 2
    out = depth * rng.gamma(shape, 1.0 / shape)
    small = rng.normal(0.0, gp_sigma * strength, (max(1, h // gp_rescale), max(1, w // gp_rescale)))
    field = ndimage.zoom(small, (h / small.shape[0], w / small.shape[1]), order=1)[:h, :w]
    valid = depth > 0
    out[valid] += field[valid]
    return np.where(valid & (out > 0), out, 0.0)
