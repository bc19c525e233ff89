"""Procedural, part-labelled object meshes at real sizes (metres), resting on the table z = 0.

Each object is built from closed, watertight primitive solids (lathed profiles, tubes swept along
paths, boxes, prisms), each face labelled with a part, and merged by a boolean union
(manifold3d, trimesh's boolean engine) into one watertight solid whose faces keep the part label
of the primitive face they come from. So rays, surface samples, nearest-surface queries and
point-in-solid tests all use the one mesh, and no face is hidden inside another. Every instance's
proportions come from an explicit seed.
"""

from __future__ import annotations

import dataclasses

import manifold3d
import numpy as np
import trimesh

from jaxgrasp.world import catalog, nearest, render

__all__ = [
    "BUILDERS",
    "MAX_EDGE",
    "PartMesh",
    "labelled_component",
    "make_object",
    "solids",
    "union",
]


#: Ray directions of `PartMesh.contains`, tried in turn: trimesh's own first direction, then
#: fixed others.
INSIDE_DIRECTIONS = trimesh.util.unitize(np.array([
    [0.4395064455, 0.617598629942, 0.652231566745],
    [-0.5773502692, 0.2672612419, 0.7715167498],
    [0.2357022604, -0.9428090416, 0.2357022604],
]))


@dataclasses.dataclass(frozen=True, eq=False)
class PartMesh:
    """A part-labelled object.

    Attributes:
      mesh: one watertight solid, F faces, world or object frame (see `transformed`).
      face_part: [F] int32 index into `part_names`.
      part_names: the class's part names.
      class_name: catalog class name ('mug').
    """

    mesh: trimesh.Trimesh
    face_part: np.ndarray
    part_names: tuple
    class_name: str

    def contains(self, points: np.ndarray, use_embree: bool | None = None) -> np.ndarray:
        """[P, 3] -> [P] bool: inside the solid, by the parity of hits along a ray, both ways.

        trimesh's `contains` rule, made deterministic: where the two ways disagree and both hit
        (an open mesh, a ray out through the opening that meets another part), trimesh retries
        along a direction from an unseeded generator, so seeded grasps differed between
        processes; here the next of `INSIDE_DIRECTIONS` decides, and a point that no direction
        settles counts as outside.
        """
        points = np.asarray(points, np.float64).reshape(-1, 3)
        inside = np.zeros(len(points), bool)
        todo = np.flatnonzero(trimesh.bounds.contains(self.mesh.bounds, points))
        for d in INSIDE_DIRECTIONS:
            if not len(todo):
                break
            origins = np.concatenate([points[todo], points[todo]])
            dirs = np.concatenate([np.tile(d, (len(todo), 1)), np.tile(-d, (len(todo), 1))])
            hits = np.bincount(render.all_hits(self.mesh, origins, dirs, use_embree)[0],
                               minlength=2 * len(todo)).reshape(2, -1)
            odd = hits % 2 == 1
            agree = odd[0] == odd[1]
            inside[todo[agree]] = odd[0, agree]
            todo = todo[~agree & (hits > 0).all(0)]
        return inside

    def transformed(self, transform: np.ndarray) -> PartMesh:
        """The same object moved by a rigid 4x4 transform."""
        return dataclasses.replace(self, mesh=self.mesh.copy().apply_transform(transform))

    def sample_surface(self, count: int, rng: np.random.Generator):
        """Area-weighted points on the surface.

        Returns:
          points [count, 3], normals [count, 3] (outward), part [count] int32, face [count] int64.
        """
        area = self.mesh.area_faces
        face = rng.choice(len(area), size=count, p=area / area.sum())
        tri = self.mesh.triangles[face]
        u, v = rng.random((2, count))
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        pts = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) \
            + v[:, None] * (tri[:, 2] - tri[:, 0])
        return pts, self.mesh.face_normals[face], self.face_part[face], face

    def nearest_part(self, points: np.ndarray) -> np.ndarray:
        """[P, 3] -> [P] int32: part of the nearest surface point (trimesh's `closest_point`
        answer, by `nearest.SurfaceIndex`, built on first use)."""
        index = self.__dict__.get("_surface_index")
        if index is None:
            index = nearest.SurfaceIndex(self.mesh, self.face_part)
            self.__dict__["_surface_index"] = index
        return index.nearest_values(points)


#: Longest triangle edge after refinement (metres): face labels are decided per face.
MAX_EDGE = 0.03


# ---------------------------------------------------------------------------------------------
# Primitive solids (all closed and outward-oriented).


def lathe(profile, sections: int = 32) -> trimesh.Trimesh:
    """Solid of revolution about z of a closed (r, z) profile that starts and ends on the axis.

    The profile runs outward along the bottom and back along the top (counter-clockwise in the
    r-z plane), which gives outward normals.
    """
    return trimesh.creation.revolve(np.asarray(profile, np.float64), sections=sections)


def tube(path, radius: float, sections: int = 12) -> trimesh.Trimesh:
    """A capped tube of constant radius swept along a polyline path [K, 3]."""
    path = np.asarray(path, np.float64)
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    # Parallel-transport frames so the rings do not twist.
    ref = np.array([0.0, 0.0, 1.0]) if abs(tangent[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    normal = np.cross(tangent[0], ref)
    normal /= np.linalg.norm(normal)
    normals = []
    for t in tangent:
        normal = normal - t * (normal @ t)
        normal /= np.linalg.norm(normal)
        normals.append(normal)
    normals = np.array(normals)
    binormals = np.cross(tangent, normals)
    ang = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ring = (np.cos(ang)[None, :, None] * normals[:, None]
            + np.sin(ang)[None, :, None] * binormals[:, None])
    verts = (path[:, None] + radius * ring).reshape(-1, 3)
    k, s = len(path), sections
    i, j = np.meshgrid(np.arange(k - 1), np.arange(s), indexing="ij")
    a, b = i * s + j, i * s + (j + 1) % s
    c, d = a + s, b + s
    faces = [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    start, end = len(verts), len(verts) + 1
    verts = np.vstack([verts, path[0], path[-1]])
    jj = np.arange(s)
    faces.append(np.stack([np.full(s, start), (jj + 1) % s, jj], -1))
    faces.append(np.stack([np.full(s, end), (k - 1) * s + jj, (k - 1) * s + (jj + 1) % s], -1))
    mesh = trimesh.Trimesh(verts, np.vstack(faces), process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def arc(centre, radius_a: float, radius_b: float, theta0: float, theta1: float, plane="xz", n=16):
    """Points of an elliptical arc in the given plane (angle 0 along the first axis)."""
    t = np.linspace(theta0, theta1, n)
    pts = np.zeros((n, 3))
    ax = {"xz": (0, 2), "yz": (1, 2), "xy": (0, 1)}[plane]
    pts[:, ax[0]] = radius_a * np.cos(t)
    pts[:, ax[1]] = radius_b * np.sin(t)
    return pts + np.asarray(centre, np.float64)


def box(extents, centre) -> trimesh.Trimesh:
    move = trimesh.transformations.translation_matrix(centre)
    return trimesh.creation.box(extents=extents, transform=move)


def rod(p0, p1, radius: float, sections: int = 16) -> trimesh.Trimesh:
    """A capped cylinder from p0 to p1."""
    segment = np.array([p0, p1], np.float64)
    return trimesh.creation.cylinder(radius=radius, segment=segment, sections=sections)


def prism(polygon_xy, z0: float, z1: float) -> trimesh.Trimesh:
    """A convex polygon (counter-clockwise [K, 2]) extruded from z0 to z1."""
    poly = np.asarray(polygon_xy, np.float64)
    k = len(poly)
    verts = np.vstack([np.c_[poly, np.full(k, z0)], np.c_[poly, np.full(k, z1)]])
    j = np.arange(k)
    jn = (j + 1) % k
    side = np.vstack([np.stack([j, jn, jn + k], -1), np.stack([j, jn + k, j + k], -1)])
    fan = np.arange(1, k - 1)
    bottom = np.stack([np.zeros(k - 2, int), fan + 1, fan], -1)
    top = np.stack([np.full(k - 2, k), fan + k, fan + 1 + k], -1)
    mesh = trimesh.Trimesh(verts, np.vstack([side, bottom, top]), process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def ellipsoid(radii, centre, subdivisions: int = 2) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    mesh.apply_scale(radii)
    return mesh.apply_translation(centre)


def hollow_profile(radius: float, height: float, wall: float, splits=(), flare: float = 0.0):
    """Profile of an open-top vessel; `splits` adds wall vertices at those heights."""
    outer = [(radius + flare * z / height, z) for z in (0.0, *splits, height)]
    inner = [(r - wall, z) for r, z in outer[:0:-1]] + [(radius - wall, wall)]
    return [(0.0, 0.0), *outer, *inner, (0.0, wall)]


# ---------------------------------------------------------------------------------------------
# Object classes. Each builder returns [(component, part name or (z split, below, above))].


def _pan(r):
    radius, height, wall = r.uniform(0.08, 0.12), r.uniform(0.035, 0.06), 0.004
    body = lathe(hollow_profile(radius, height, wall, flare=r.uniform(0.0, 0.015)), 40)
    length, lift = r.uniform(0.14, 0.2), np.deg2rad(r.uniform(5, 25))
    rim = radius + 0.006
    z0 = height * 0.8
    path = np.array([[rim - 0.012 + t * length * np.cos(lift), 0, z0 + t * length * np.sin(lift)]
                     for t in np.linspace(0, 1, 8)])
    return [(body, "body"), (tube(path, r.uniform(0.01, 0.014)), "handle")]


def _mug(r):
    radius, height = r.uniform(0.035, 0.042), r.uniform(0.08, 0.11)
    body = lathe(hollow_profile(radius, height, 0.004), 32)
    a, b = r.uniform(0.025, 0.04), height * r.uniform(0.3, 0.4)
    zc = height * r.uniform(0.5, 0.6)
    path = arc([radius - 0.003, 0, zc], a, b, -np.pi / 2, np.pi / 2, n=14)
    path[:, 0] = radius - 0.003 + a * np.cos(np.linspace(-np.pi / 2, np.pi / 2, 14))
    return [(body, "body"), (tube(path, r.uniform(0.005, 0.008)), "handle")]


def _cup(r):
    radius, height = r.uniform(0.03, 0.036), r.uniform(0.08, 0.12)
    rim = r.uniform(0.2, 0.3) * height
    body = lathe(hollow_profile(radius, height, 0.003, splits=(height - rim,),
                                flare=r.uniform(0.0, 0.008)), 32)
    return [(body, (height - rim, "body", "rim"))]


def _brush(r):
    length, width = r.uniform(0.09, 0.13), r.uniform(0.045, 0.06)
    bristle_h, head_h = r.uniform(0.015, 0.025), r.uniform(0.015, 0.025)
    # The bristles reach 2 mm into the head: solids that only touch on a shared plane would stay
    # two shells after the union.
    bristles = box([length * 0.95, width * 0.9, bristle_h + 0.002], [0, 0, bristle_h / 2 + 0.001])
    head = box([length, width, head_h], [0, 0, bristle_h + head_h / 2])
    hl, tilt = r.uniform(0.1, 0.16), np.deg2rad(r.uniform(15, 35))
    start = np.array([length / 2 - 0.02, 0, bristle_h + head_h * 0.6])
    path = start + np.linspace(0, hl, 8)[:, None] * np.array([np.cos(tilt), 0, np.sin(tilt)])
    return [(bristles, "bristles"), (head, "head"), (tube(path, r.uniform(0.01, 0.013)), "handle")]


def _watering_can(r):
    radius, height = r.uniform(0.06, 0.08), r.uniform(0.14, 0.2)
    body = lathe(hollow_profile(radius, height, 0.004), 40)
    spout_len, ang = r.uniform(0.12, 0.2), np.deg2rad(r.uniform(35, 55))
    s0 = np.array([radius - 0.01, 0, 0.2 * height])
    spout = tube(s0 + np.linspace(0, spout_len, 8)[:, None] * [np.cos(ang), 0, np.sin(ang)],
                 r.uniform(0.008, 0.012))
    a, b = r.uniform(0.04, 0.06), height * 0.35
    t = np.linspace(-np.pi / 2, np.pi / 2, 14)
    path = np.c_[-(radius - 0.004) - a * np.cos(t), np.zeros_like(t), height * 0.55 + b * np.sin(t)]
    return [(body, "body"), (spout, "spout"), (tube(path, r.uniform(0.008, 0.011)), "handle")]


def _knife(r):
    hl, hw, hh = r.uniform(0.09, 0.12), r.uniform(0.018, 0.024), r.uniform(0.015, 0.02)
    bl, bw, bt = r.uniform(0.11, 0.17), r.uniform(0.022, 0.035), 0.003
    handle = box([hl, hw, hh], [-hl / 2, 0, hh / 2])
    z = hh / 2
    blade = prism([[-0.01, -bw / 2], [bl * 0.8, -bw / 2], [bl, 0.0], [bl * 0.8, bw / 2],
                   [-0.01, bw / 2]], z - bt / 2, z + bt / 2)
    return [(handle, "handle"), (blade, "blade")]


def _spatula(r):
    # Lying on its handle with the blade tilted up (an offset turner), so the blade is graspable.
    hl, hr = r.uniform(0.14, 0.2), r.uniform(0.009, 0.012)
    bl, bw, bt = r.uniform(0.07, 0.1), r.uniform(0.05, 0.07), 0.003
    lift = r.uniform(15, 25)
    handle = rod([-hl, 0, hr], [0.005, 0, hr], hr)
    blade = box([bl, bw, bt], [bl / 2, 0, 0]).apply_transform(
        trimesh.transformations.rotation_matrix(np.deg2rad(-lift), [0, 1, 0]))
    blade.apply_translation([0, 0, hr])
    return [(handle, "handle"), (blade, "blade")]


def _hammer(r):
    hl, hr = r.uniform(0.22, 0.3), r.uniform(0.011, 0.015)
    head_w, head_len = r.uniform(0.025, 0.035), r.uniform(0.09, 0.12)
    head_h = r.uniform(0.025, 0.035)
    zc = max(head_h / 2, hr)
    handle = rod([-hl, 0, zc], [0.0, 0, zc], hr)
    head = box([head_w, head_len, head_h], [head_w / 2 - 0.004, 0, zc])
    return [(handle, "handle"), (head, "head")]


def _bottle(r):
    radius, hb = r.uniform(0.028, 0.036), r.uniform(0.12, 0.18)
    rn, shoulder, neck = r.uniform(0.011, 0.015), r.uniform(0.025, 0.04), r.uniform(0.03, 0.05)
    body = lathe([(0, 0), (radius, 0), (radius, hb), (rn, hb + shoulder), (0, hb + shoulder)], 32)
    top = hb + shoulder + neck
    cap_h = r.uniform(0.015, 0.022)
    neck_m = rod([0, 0, hb + shoulder - 0.005], [0, 0, top], rn)
    cap = rod([0, 0, top - 0.003], [0, 0, top + cap_h], rn + 0.002)
    return [(body, "body"), (neck_m, "neck"), (cap, "cap")]


def _kettle(r):
    radius, height = r.uniform(0.065, 0.085), r.uniform(0.13, 0.18)
    top = radius * 0.55
    body = lathe([(0, 0), (radius, 0), (radius, height * 0.7), (top, height), (0, height)], 40)
    knob_top = height + r.uniform(0.015, 0.025)
    knob = rod([0, 0, height - 0.003], [0, 0, knob_top], r.uniform(0.01, 0.014))
    ang, sl = np.deg2rad(r.uniform(30, 50)), r.uniform(0.08, 0.12)
    s0 = np.array([radius - 0.012, 0, 0.35 * height])
    spout_path = s0 + np.linspace(0, sl, 8)[:, None] * [np.cos(ang), 0, np.sin(ang)]
    spout = tube(spout_path, r.uniform(0.009, 0.012))
    a, b = r.uniform(0.035, 0.05), height * 0.3
    t = np.linspace(-np.pi / 2, np.pi / 2, 14)
    path = np.c_[-(radius - 0.006) - a * np.cos(t), np.zeros_like(t), height * 0.5 + b * np.sin(t)]
    handle = tube(path, r.uniform(0.009, 0.012))
    return [(body, "body"), (knob, "lid"), (spout, "spout"), (handle, "handle")]


def _screwdriver(r):
    hl, hr = r.uniform(0.08, 0.11), r.uniform(0.013, 0.018)
    sl, sr = r.uniform(0.08, 0.13), r.uniform(0.003, 0.0045)
    handle = rod([-hl, 0, hr], [0, 0, hr], hr, sections=20)
    shaft = rod([-0.005, 0, hr], [sl, 0, hr], sr, sections=10)
    return [(handle, "handle"), (shaft, "shaft")]


def _spoon(r):
    hl, hr = r.uniform(0.1, 0.14), r.uniform(0.005, 0.007)
    bl, bw, bh = r.uniform(0.025, 0.035), r.uniform(0.018, 0.024), r.uniform(0.011, 0.014)
    bowl = ellipsoid([bl, bw, bh], [bl - 0.004, 0, bh])
    lift = np.deg2rad(r.uniform(8, 15))
    path = np.array([0.0, 0, bh]) \
        - np.linspace(0, hl, 8)[:, None] * [np.cos(lift), 0, -np.sin(lift)]
    return [(tube(path, hr, sections=10), "handle"), (bowl, "bowl")]


def _ladle(r):
    radius, depth = r.uniform(0.035, 0.045), r.uniform(0.03, 0.045)
    t = np.linspace(0, np.pi / 2, 6)
    outer = [(radius * np.sin(a), depth * (1 - np.cos(a))) for a in t]
    inner = [((radius - 0.003) * np.sin(a), 0.003 + (depth - 0.003) * (1 - np.cos(a)))
             for a in t[::-1]]
    bowl = lathe([*outer, *inner], 32)
    hl, lift = r.uniform(0.2, 0.28), np.deg2rad(r.uniform(25, 40))
    s0 = np.array([radius - 0.004, 0, depth * 0.9])
    handle_path = s0 + np.linspace(0, hl, 10)[:, None] * [np.cos(lift), 0, np.sin(lift)]
    handle = tube(handle_path, r.uniform(0.006, 0.008))
    return [(bowl, "bowl"), (handle, "handle")]


BUILDERS = {
    "pan": _pan, "mug": _mug, "cup": _cup, "brush": _brush, "watering_can": _watering_can,
    "knife": _knife, "spatula": _spatula, "hammer": _hammer, "bottle": _bottle, "kettle": _kettle,
    "screwdriver": _screwdriver, "spoon": _spoon, "ladle": _ladle,
}


def make_object(class_name: str, seed: int) -> PartMesh:
    """A new instance of `class_name` with proportions drawn from `seed`.

    The object rests on z = 0 with its bounding-box centre over the origin, z up.
    """
    cls = catalog.get_class(class_name)
    mesh, face_part = union(*solids(class_name, seed))
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    return PartMesh(mesh, face_part, cls.parts, class_name)


def solids(class_name: str, seed: int):
    """The primitive solids of an instance and their labels, before the union.

    Returns:
      (solids: list of watertight trimesh.Trimesh, face_part: list of [F_i] int32 part indices).
    """
    cls = catalog.get_class(class_name)
    comps, face_part = [], []
    for mesh, part in BUILDERS[class_name](np.random.default_rng(seed)):
        mesh, ids = labelled_component(mesh, part, cls.parts, class_name)
        comps.append(mesh)
        face_part.append(ids)
    return comps, face_part


def labelled_component(mesh: trimesh.Trimesh, part, part_names, class_name: str = "object"):
    """A builder's component refined (`MAX_EDGE`) and its faces labelled.

    Args:
      mesh: a closed, outward-oriented solid.
      part: a part name, or (z split, part below, part above) to label faces by height.
      part_names: the class's part names (labels index into them).

    Returns:
      (refined mesh, [F] int32 part indices).
    """
    mesh = _refine(mesh)
    if not mesh.is_watertight:
        raise AssertionError(f"{class_name}: component for {part} is not watertight")
    if isinstance(part, tuple):
        z_split, below, above = part
        z = mesh.triangles_center[:, 2]
        ids = np.where(z > z_split, part_names.index(above), part_names.index(below))
    else:
        ids = np.full(len(mesh.faces), part_names.index(part))
    return mesh, ids.astype(np.int32)


def union(comps, face_part):
    """Boolean union of watertight solids, each face labelled from the solid face it lies on.

    Args:
      comps: watertight trimesh.Trimesh solids.
      face_part: per solid, [F_i] int labels.

    Returns:
      (mesh: one watertight trimesh.Trimesh, labels [F] int32).
    """
    labels = np.concatenate(face_part).astype(np.int32)
    offsets = np.cumsum([0] + [len(c.faces) for c in comps])
    solids_ = []
    for comp, start in zip(comps, offsets[:-1]):
        # manifold3d carries each input triangle's face_id to every output triangle cut from it;
        # numbering the faces of all solids consecutively makes that id an index into `labels`.
        solid = manifold3d.Manifold(manifold3d.Mesh64(
            vert_properties=np.asarray(comp.vertices, np.float64),
            tri_verts=np.asarray(comp.faces, np.uint64),
            face_id=np.arange(start, start + len(comp.faces), dtype=np.uint64)))
        if solid.status() != manifold3d.Error.NoError:
            raise AssertionError(f"solid {len(solids_)} is not a manifold: {solid.status()}")
        solids_.append(solid)
    merged = manifold3d.Manifold.batch_boolean(solids_, manifold3d.OpType.Add)
    out = merged.to_mesh64()
    mesh = trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts),
                           process=False)
    return mesh, labels[np.asarray(out.face_id, np.int64)]


def _refine(mesh: trimesh.Trimesh, max_edge: float = MAX_EDGE) -> trimesh.Trimesh:
    """Splits long edges so per-face labels (part by height) are fine-grained."""
    if mesh.edges_unique_length.max() <= max_edge:
        return mesh
    verts, faces = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max_edge)
    return trimesh.Trimesh(verts, faces, process=True)
