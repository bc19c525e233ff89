"""Scenes (a target object on a table, optional occluders), observation, fusion, candidate views.

Typical use (the planner demo and the view-planning benchmark):

    obj = shapes.make_object('pan', seed=3)
    scene = make_scene(obj, np.random.default_rng(0), num_occluders=2)
    poses = candidate_poses(scene, count=32)                 # the scene's recorded views
    region = task_region_points(scene, 'pour')               # ground truth of the task region
    seen = visible_fraction(scene, poses[0], region)         # share of the region in view
    view = observe(scene, poses[0])                          # partial cloud with parts and ids
    cloud = fuse([view, observe(scene, poses[7])])           # multi-view fusion, voxel grid

Frames: the world is the table frame (z up, table at z = 0, target near the origin). Clouds are
returned in the world frame; `Cloud.centred()` gives the object frame of docs/spec.md#1 (centred
on the mean of the
observed target points).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from jaxgrasp import geometry, validation
from jaxgrasp.world import camera, catalog, render, shapes
from jaxgrasp.world.render import TABLE

__all__ = [
    "Cloud",
    "Placed",
    "Scene",
    "View",
    "candidate_eyes",
    "candidate_poses",
    "fuse",
    "add_occluders",
    "make_scene",
    "observe",
    "place",
    "task_region_points",
    "visible_fraction",
    "visible_mask",
    "visible_masks",
]


@dataclasses.dataclass(frozen=True)
class Placed:
    """Where a world instance stands: `transform` [4, 4] (a yaw, a uniform scale, a translation)
    takes `shapes.make_object(class_name, shape_seed)` onto the placed mesh, so whatever is
    built from the instance (its simulated pieces, `jaxgrasp.sim`) can be placed alike."""

    class_name: str
    shape_seed: int
    transform: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """Objects in the world frame; `objects[0]` is the target.

    Attributes:
      objects: placed PartMeshes.
      table_z: table height (0).
      table_half_extent: the table is the square |x|, |y| <= this.
      occluders: a `Placed` for each of `objects[1:]` (those `add_occluders` placed; empty
        for a scene made otherwise).
    """

    objects: tuple
    table_z: float = 0.0
    table_half_extent: float = 0.5
    occluders: tuple = ()

    @property
    def target(self) -> shapes.PartMesh:
        return self.objects[0]

    @property
    def merged(self):
        """(mesh, face_object [F] int16, face_part [F] int16) of all objects, cached."""
        cached = self.__dict__.get("_merged")
        if cached is None:
            mesh = trimesh.util.concatenate([o.mesh for o in self.objects])
            face_object = np.concatenate(
                [np.full(len(o.mesh.faces), i, np.int16) for i, o in enumerate(self.objects)])
            face_part = np.concatenate([o.face_part for o in self.objects]).astype(np.int16)
            cached = (mesh, face_object, face_part)
            object.__setattr__(self, "_merged", cached)
        return cached

    @property
    def centre(self) -> np.ndarray:
        """[3] centre of the target's bounding box."""
        return self.target.mesh.bounds.mean(0)


def place(obj: shapes.PartMesh, yaw: float, xy=(0.0, 0.0)) -> shapes.PartMesh:
    """`obj` rotated by `yaw` about z and moved to `xy` on the table."""
    t = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
    t[:2, 3] = xy
    return obj.transformed(t)


def make_scene(target: shapes.PartMesh, rng: np.random.Generator, num_occluders: int = 0,
               occluder_classes=None, ring=(0.05, 0.12), table_half_extent: float = 0.5) -> Scene:
    """The target at the origin (random yaw) and `num_occluders` (0-4) random other objects
    (`add_occluders`)."""
    validation.check_range("num_occluders", num_occluders, 0, 4, integer=True)
    alone = Scene((place(target, rng.uniform(0, 2 * np.pi)),), 0.0, table_half_extent)
    return add_occluders(alone, rng, num_occluders, occluder_classes, ring)


def add_occluders(scene: Scene, rng: np.random.Generator, count: int, occluder_classes=None,
                  ring=(0.05, 0.12), toward=None, near=None,
                  spread: float = np.radians(30.0), min_height: float | None = None) -> Scene:
    """`scene` with `count` (0-4) random other objects standing on the table around its target.

    By default each stands at a random azimuth, its footprint circle `ring[0]` to `ring[1]` metres
    clear of the target's. With `toward` (a point [3], e.g. a camera centre) and `near` (a point
    [3] on the target, e.g. the task region's centre), each stands between the two instead: on a
    ray from `near` within `spread` radians of `toward`'s azimuth, at the first distance where it
    stands `ring[0]` clear of the objects already there (their vertices), plus up to `ring[1]` -
    `ring[0]`, so that it blocks that part of the target from there. Occluders never overlap one
    another. An occluder lower than `min_height` (m) is scaled up to it (by at most 2x), so that
    it can hide a raised part.
    """
    validation.check_range("count", count, 0, 4, integer=True)
    if (toward is None) != (near is None):
        raise ValueError("toward and near: give both (occluders between them) or neither")
    names = occluder_classes or [c.name for c in catalog.CLASSES]
    objs, placed = list(scene.objects), list(scene.occluders)
    # The target stands at the world origin (`make_scene`).
    target_r = _footprint(objs[0])
    circles = []
    for _ in range(count):
        for _ in range(8):
            name, seed = str(rng.choice(names)), int(rng.integers(1 << 31))
            occ = shapes.make_object(name, seed)
            height = occ.mesh.bounds[1, 2] - occ.mesh.bounds[0, 2]
            scale = np.eye(4)
            if min_height and height < min_height:
                scale = np.diag([*[min(min_height / height, 2.0)] * 3, 1.0])
                occ = occ.transformed(scale)
            yaw = rng.uniform(0, 2 * np.pi)
            occ = place(occ, yaw)
            r = _footprint(occ)
            if toward is None:
                ang = rng.uniform(0, 2 * np.pi, 25)
                spots = (target_r + r + rng.uniform(*ring, 25))[:, None] * _unit(ang)
                free = [xy for xy in spots
                        if all(np.linalg.norm(xy - c) > rc + r + 0.005 for c, rc in circles)]
            else:
                # Clear of the vertices of every object standing (itself a circle of radius r).
                standing = np.concatenate([o.mesh.vertices[:, :2] for o in objs])
                free = _spots_toward(rng, np.asarray(near)[:2], np.asarray(toward)[:2], r,
                                     standing, ring, spread)
            if len(free):
                circles.append((free[0], r))
                objs.append(place(occ, 0.0, free[0]))
                transform = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]) @ scale
                transform[:2, 3] = free[0]
                placed.append(Placed(name, seed, transform))
                break
        else:
            raise RuntimeError("could not place the occluders without overlap")
    return Scene(tuple(objs), scene.table_z, scene.table_half_extent, tuple(placed))


def _unit(angles) -> np.ndarray:
    return np.stack([np.cos(angles), np.sin(angles)], -1)


def _spots_toward(rng, near, toward, r: float, standing_xy, ring, spread: float,
                  tries: int = 12) -> np.ndarray:
    """[K <= tries, 2] positions of an occluder of footprint radius `r` between `near` and
    `toward`, clear of the objects standing there (their vertices `standing_xy` [V, 2]; see
    `add_occluders`)."""
    aim = np.arctan2(toward[1] - near[1], toward[0] - near[0])
    ang = aim + rng.uniform(-spread, spread, tries)
    steps = np.arange(0.0, 0.5, 0.005)
    line = near + steps[None, :, None] * _unit(ang)[:, None, :]                  # [T, S, 2]
    gap = cKDTree(standing_xy).query(line.reshape(-1, 2))[0].reshape(line.shape[:2])
    ok = gap > r + ring[0]
    first = np.argmax(ok, axis=1)
    found = ok[np.arange(tries), first]
    dist = steps[first] + rng.uniform(0.0, max(ring[1] - ring[0], 0.0), tries)
    return (near + dist[:, None] * _unit(ang))[found]


def _footprint(obj: shapes.PartMesh) -> float:
    v = obj.mesh.vertices
    return float(np.linalg.norm(v[:, :2] - v[:, :2].mean(0), axis=1).max())


def candidate_eyes(centre, count: int, radius: float = 0.6, elevation_deg=(15.0, 75.0),
                   dense: int = 4000) -> np.ndarray:
    """[count, 3] camera positions spread evenly over a spherical band around `centre`.

    `jaxgrasp.geometry.band_directions` (docs/spec.md#7, the planner's sampler) over `dense`
    spiral points, the band given in degrees above the table plane. Deterministic.
    """
    lo, hi = elevation_deg
    return np.asarray(centre) + radius * np.asarray(geometry.band_directions(count, lo, hi, dense),
                                                    np.float64)


def candidate_poses(scene: Scene, count: int = 32, radius: float = 0.6,
                    elevation_deg=(15.0, 75.0)) -> np.ndarray:
    """[count, 4, 4] look-at poses toward the target from `candidate_eyes`."""
    c = scene.centre
    eyes = candidate_eyes(c, count, radius, elevation_deg)
    return np.stack([camera.look_at_pose(e, c) for e in eyes])


@dataclasses.dataclass(frozen=True)
class View:
    """The back-projected points of one depth image (world frame), table and target included.

    Attributes:
      points: [N, 3] float32.
      object_index: [N] int16 (0 = target, TABLE = table).
      part: [N] int16 part index within its object (-1 on the table).
      viewpoint: [3] camera position.
      image: the DepthImage.
      surface: [N, 3] float32 where each point's pixel ray really met the surface (the points
        before sensor noise; `points` itself when the view has no noise).
    """

    points: np.ndarray
    object_index: np.ndarray
    part: np.ndarray
    viewpoint: np.ndarray
    image: render.DepthImage
    surface: np.ndarray | None = None

    def __post_init__(self):
        if self.surface is None:
            object.__setattr__(self, "surface", self.points)


def observe(scene: Scene, pose: np.ndarray, intr: camera.Intrinsics = camera.Intrinsics(), *,
            noise_rng: np.random.Generator | None = None, noise: float = 1.0,
            use_embree: bool | None = None) -> View:
    """Renders `scene` from camera `pose` and back-projects to labelled points; with `noise_rng`
    the depth carries `noise` times VGN's sensor noise (`render.apply_depth_noise`)."""
    mesh, face_object, face_part = scene.merged
    img = render.render_depth(mesh, pose, intr, face_object=face_object, face_part=face_part,
                              table_z=scene.table_z, table_half_extent=scene.table_half_extent,
                              use_embree=use_embree, noise_rng=noise_rng, noise=noise)
    pts, flat = camera.backproject(img.depth, intr, pose)
    surface = None
    if img.true_depth is not None:
        surface = camera.backproject_pixels(img.true_depth, flat, intr, pose).astype(np.float32)
    return View(pts.astype(np.float32), img.object_index.ravel()[flat], img.part.ravel()[flat],
                np.asarray(pose[:3, 3], np.float32), img, surface)


@dataclasses.dataclass(frozen=True)
class Cloud:
    """A fused cloud (world frame).

    Attributes:
      points: [N, 3] float32.
      object_index: [N] int16.
      part: [N] int16.
      viewpoints: [N, 3] float32 camera position of each point's first observation.
    """

    points: np.ndarray
    object_index: np.ndarray
    part: np.ndarray
    viewpoints: np.ndarray

    def select(self, mask) -> Cloud:
        return Cloud(self.points[mask], self.object_index[mask], self.part[mask],
                     self.viewpoints[mask])

    def target(self) -> Cloud:
        """Only the target object's points."""
        return self.select(self.object_index == 0)

    def centred(self):
        """(points [N, 3] minus the mean of the target's points, that mean [3])."""
        mean = self.points[self.object_index == 0].mean(0)
        return self.points - mean, mean


def fuse(views, voxel: float = 0.003, keep_table: bool = False) -> Cloud:
    """Concatenates views and keeps one point per `voxel`-sized cell (the cell's mean position and
    the labels of its first point). Table points are dropped unless `keep_table`."""
    pts = np.concatenate([v.points for v in views])
    obj = np.concatenate([v.object_index for v in views])
    part = np.concatenate([v.part for v in views])
    vp = np.concatenate([np.broadcast_to(v.viewpoint, v.points.shape) for v in views])
    if not keep_table:
        keep = obj != TABLE
        pts, obj, part, vp = pts[keep], obj[keep], part[keep], vp[keep]
    if len(pts) == 0:
        return Cloud(pts, obj, part, vp)
    cell = np.floor(pts / voxel).astype(np.int64)
    _, first, inverse, counts = np.unique(cell, axis=0, return_index=True, return_inverse=True,
                                          return_counts=True)
    inverse = inverse.ravel()
    mean = np.zeros((len(first), 3))
    np.add.at(mean, inverse, pts)
    mean /= counts[:, None]
    return Cloud(mean.astype(np.float32), obj[first], part[first], vp[first])


def task_region_points(scene: Scene, task: str, count: int = 500, seed: int = 0) -> np.ndarray:
    """[P, 3] exterior surface points of the target's parts that the task's grasps must touch.

    Raises ValueError when the target's class does not afford `task` (no region).
    """
    obj = scene.target
    parts = catalog.allowed_parts(obj.class_name, task)
    if not parts:
        raise ValueError(f"{obj.class_name} does not afford {task!r}: no task region")
    pts, _, part, _ = obj.sample_surface(count * 4, np.random.default_rng(seed))
    ids = [obj.part_names.index(p) for p in parts]
    return pts[np.isin(part, ids)][:count]


def visible_mask(scene: Scene, pose: np.ndarray, points: np.ndarray,
                 intr: camera.Intrinsics = camera.Intrinsics(), tol: float = 0.003,
                 use_embree: bool | None = None) -> np.ndarray:
    """[P] bool: each surface point [P, 3] is seen from `pose`: inside the image, in front of the
    camera, and first along its camera ray (within `tol`), the table and occluders blocking."""
    return visible_masks(scene, np.asarray(pose)[None], points, intr, tol, use_embree)[0]


def visible_masks(scene: Scene, poses: np.ndarray, points: np.ndarray,
                  intr: camera.Intrinsics = camera.Intrinsics(), tol: float = 0.003,
                  use_embree: bool | None = None) -> np.ndarray:
    """[V, P] bool: `visible_mask` of the points [P, 3] from each pose [V, 4, 4], in one ray
    cast."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    poses = np.stack([camera.check_pose(p) for p in np.asarray(poses)])
    inside = []
    for pose in poses:
        uv, z = camera.project(points, intr, pose)
        inside.append((z > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] < intr.width - 0.5) &
                      (uv[:, 1] >= -0.5) & (uv[:, 1] < intr.height - 0.5))
    eye = poses[:, None, :3, 3]                                          # [V, 1, 3]
    vec = points[None] - eye
    dist = np.linalg.norm(vec, axis=-1)
    d = vec / dist[..., None]
    t, _ = render.first_hits(scene.merged[0], np.broadcast_to(eye, vec.shape).reshape(-1, 3),
                             d.reshape(-1, 3), use_embree)
    with np.errstate(divide="ignore", invalid="ignore"):
        tt = (scene.table_z - eye[..., 2]) / d[..., 2]
    table_block = (tt > 0) & (tt < dist - tol)
    return np.stack(inside) & (t.reshape(dist.shape) >= dist - tol) & ~table_block


def visible_fraction(scene: Scene, pose: np.ndarray, points: np.ndarray,
                     intr: camera.Intrinsics = camera.Intrinsics(), tol: float = 0.003,
                     use_embree: bool | None = None) -> float:
    """Share of surface `points` [P, 3] seen from `pose` (see `visible_mask`); 0 for none."""
    seen = visible_mask(scene, pose, points, intr, tol, use_embree)
    return float(seen.mean()) if len(seen) else 0.0
