"""The world's part-labelled objects as MuJoCo bodies: convex pieces, each with one part.

A `PartMesh` is one watertight union, but the world builds it from primitive solids
(`jaxgrasp.world.shapes.solids`), and those are decomposed one by one, so every piece carries the
part of the solid it comes from and a contact names its part:

- a convex solid (box, rod, prism, ellipsoid, a straight tube) is one piece, as it is;
- a solid of revolution about z (the lathed vessels, bottles, kettles, ladle bowls) is cut along
  its own profile: its (r, z) profile, read from a section through the axis, is split into
  trapezoids between the profile's vertex heights (merged upward while their union stays
  convex); a trapezoid on the axis revolves into one convex piece, any other into `sectors`
  angular pieces;
- anything else (the tubes swept along curves) goes to CoACD (`coacd` on PyPI), whose pieces are
  cached on disk by the solid's hash and the settings.

A solid labelled with two parts by height (the cup's body and rim) is first cut at the label's
height. CoACD rather than V-HACD: its concavity measure is the distance between a piece and its
hull, so thin curved walls keep their shape, and it takes a seed, so its output is reproducible.

Mass and inertia come from the watertight union at `DENSITY` (1000 kg/m^3, water; the world's
solids are solid, so a mug weighs about 120 g and a kettle about 2 kg). `SimObject.pieces_volume`
is the volume of the union of the pieces' hulls, to compare with the mesh's (`volume`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib
import subprocess
import sys
import tempfile

import manifold3d
import numpy as np
import trimesh

from jaxgrasp.sim.gripper import _vec as vec  # the MJCF number format, one for every model
from jaxgrasp.world import shapes

__all__ = [
    "DENSITY",
    "Decomposition",
    "SimObject",
    "obstacle_xml",
    "object_xml",
    "placed_pieces",
    "sim_object",
    "world_object",
]

DENSITY = 1000.0


@dataclasses.dataclass(frozen=True)
class Decomposition:
    """Settings of the decomposition (all part of the CoACD cache key).

    Attributes:
      sectors: angular pieces of a revolved trapezoid off the axis; with 32 a chord lies within
        r (1 - cos(pi / 32)) = 0.5 mm of the circle at r = 10 cm.
      coacd_threshold: CoACD's concavity threshold (fraction of the bounding-box diagonal).
      seed: CoACD's seed.
      lathe_tolerance: largest relative volume error for a solid to count as a lathe, beyond
        what the chords of `sectors` lose.
    """

    sectors: int = 32
    coacd_threshold: float = 0.03
    seed: int = 0
    lathe_tolerance: float = 0.01


@dataclasses.dataclass(frozen=True, eq=False)
class SimObject:
    """An object as the simulator sees it, in the frame of its `PartMesh` (table at z = 0).

    Attributes:
      pieces: K convex vertex sets, each [V_k, 3] float64 (the hull's vertices).
      piece_part: [K] int32 index into `part_names`.
      piece_method: K strings, 'convex', 'lathe' or 'coacd'.
      part_names: the class's part names.
      class_name: the object's class.
      mass: kg, at the density it was built with.
      com: [3] centre of mass.
      inertia: [3, 3] inertia tensor about `com`, object axes (kg m^2).
      volume: the watertight mesh's volume (m^3).
      pieces_volume: the volume of the union of the pieces' hulls (m^3).
    """

    pieces: tuple
    piece_part: np.ndarray
    piece_method: tuple
    part_names: tuple
    class_name: str
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    volume: float
    pieces_volume: float

    @property
    def volume_error(self) -> float:
        """Relative volume error of the decomposition, pieces_volume / volume - 1."""
        return self.pieces_volume / self.volume - 1.0


def world_object(class_name: str, seed: int, **kwargs):
    """The world's instance (`shapes.make_object(class_name, seed)`) and its `SimObject`.

    Returns:
      (PartMesh, SimObject); keyword arguments go to `sim_object`.
    """
    obj = shapes.make_object(class_name, seed)
    comps, labels = shapes.solids(class_name, seed)
    # make_object moves the union onto the table; the union's bounds are its solids' bounds.
    low = np.min([c.bounds[0] for c in comps], axis=0)
    return obj, sim_object(obj, (comps, labels), offset=obj.mesh.bounds[0] - low, **kwargs)


def sim_object(obj: shapes.PartMesh, components=None, *, offset=(0.0, 0.0, 0.0),
               density: float = DENSITY, settings: Decomposition = Decomposition(),
               cache_dir=None) -> SimObject:
    """Decomposes `obj` into labelled convex pieces and computes its mass properties.

    Args:
      obj: a watertight part-labelled mesh.
      components: (solids, face_part) as `shapes.solids` returns them, in a frame that `offset`
        translates into the frame of `obj`; None decomposes `obj.mesh` itself (each piece then
        takes the part most of its hull's vertices lie nearest to).
      offset: [3] translation of `components` into the frame of `obj`.
      density: kg/m^3.
      settings: `Decomposition`.
      cache_dir: CoACD cache folder; default $JAXGRASP_SIM_CACHE or ~/.cache/jaxgrasp/sim.

    Raises:
      ValueError: `obj` is not watertight, or `density` is not positive.
    """
    if not isinstance(obj, shapes.PartMesh):
        raise ValueError(f"obj: expected a PartMesh, got {type(obj).__name__}")
    if not obj.mesh.is_watertight:
        raise ValueError(f"obj: the {obj.class_name} mesh is not watertight; mass, inertia and "
                         "the decomposition need a closed solid")
    if not (np.isfinite(density) and density > 0):
        raise ValueError(f"density: expected a positive kg/m^3, got {density}")
    offset = np.asarray(offset, np.float64).reshape(3)
    pieces, parts, methods = [], [], []
    if components is None:
        for verts, method in _decompose(obj.mesh, settings, cache_dir):
            pieces.append(verts)
            parts.append(np.bincount(obj.nearest_part(verts)).argmax())
            methods.append(method)
    else:
        for solid, labels in zip(*components):
            for sub, part in _split_by_label(solid, np.asarray(labels)):
                for verts, method in _decompose(sub, settings, cache_dir):
                    pieces.append(verts + offset)
                    parts.append(part)
                    methods.append(method)
    mesh = obj.mesh.copy()
    mesh.density = density
    return SimObject(
        tuple(pieces), np.asarray(parts, np.int32), tuple(methods), tuple(obj.part_names),
        obj.class_name, float(mesh.mass), np.asarray(mesh.center_mass, np.float64),
        np.asarray(mesh.moment_inertia, np.float64), float(obj.mesh.volume),
        float(_union_volume(pieces)))


def _hull(points: np.ndarray) -> manifold3d.Manifold:
    return manifold3d.Manifold.hull_points(np.asarray(points, np.float64))


def _hull_vertices(points: np.ndarray) -> np.ndarray:
    return np.asarray(_hull(points).to_mesh64().vert_properties, np.float64)[:, :3]


def _union_volume(pieces) -> float:
    return manifold3d.Manifold.batch_boolean([_hull(p) for p in pieces],
                                             manifold3d.OpType.Add).volume()


def _manifold(mesh: trimesh.Trimesh) -> manifold3d.Manifold:
    return manifold3d.Manifold(manifold3d.Mesh64(
        vert_properties=np.asarray(mesh.vertices, np.float64),
        tri_verts=np.asarray(mesh.faces, np.uint64)))


def _trimesh(man: manifold3d.Manifold) -> trimesh.Trimesh:
    out = man.to_mesh64()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts))


def _split_by_label(solid: trimesh.Trimesh, labels: np.ndarray):
    """[(sub-solid, part)]: a solid labelled by height (`shapes.labelled_component`'s split) cut
    at the heights where its label changes."""
    parts = np.unique(labels)
    if len(parts) == 1:
        return [(solid, int(parts[0]))]
    z = solid.triangles_center[:, 2]
    order = parts[np.argsort([z[labels == p].mean() for p in parts])]
    out, rest = [], _manifold(solid)
    for below, above in zip(order[:-1], order[1:]):
        lo, hi = z[labels == below].max(), z[labels == above].min()
        if lo >= hi:
            raise ValueError(f"components: a solid's labels {parts.tolist()} are not split by "
                             "height, so its pieces cannot be labelled")
        vz = solid.vertices[:, 2]
        ring = np.round(vz[(vz >= lo) & (vz <= hi)], 7)
        values, counts = np.unique(ring, return_counts=True)
        cut = float(values[np.argmax(counts)]) if len(values) else (lo + hi) / 2
        upper, lower = rest.split_by_plane((0.0, 0.0, 1.0), cut)
        out.append((_trimesh(lower), int(below)))
        rest = upper
    out.append((_trimesh(rest), int(order[-1])))
    return out


def _decompose(solid: trimesh.Trimesh, settings: Decomposition, cache_dir):
    """[(hull vertices [V, 3], method)] of one single-part solid."""
    if solid.volume >= 0.999 * solid.convex_hull.volume:
        return [(_hull_vertices(solid.vertices), "convex")]
    lathe = _lathe_pieces(solid, settings)
    if lathe is not None:
        return [(p, "lathe") for p in lathe]
    return [(p, "coacd") for p in _coacd_pieces(solid, settings, cache_dir)]


def _lathe_pieces(solid: trimesh.Trimesh, settings: Decomposition):
    """Exact convex pieces of a solid of revolution about the z axis; None if it is not one."""
    lo, hi = solid.bounds
    scale = float(np.max(hi - lo))
    if np.max(np.abs(lo[:2] + hi[:2])) > 1e-4 * scale or abs((hi[0] - lo[0]) - (hi[1] - lo[1])) \
            > 0.02 * scale:
        return None
    # (x, y, z) -> (x, z, -y) is a rotation, so the slice at height 0 is the x-z section.
    rot = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    section = _manifold(trimesh.Trimesh(solid.vertices @ rot.T, solid.faces, process=False)) \
        .slice(0.0)
    height = hi[2] - lo[2]
    half = manifold3d.CrossSection.square((2 * hi[0] + 1.0, 2 * height + 1.0)) \
        .translate((0.0, lo[2] - height - 0.5))
    profile = section ^ half
    if profile.is_empty():
        return None
    heights = np.unique(np.round(np.concatenate(
        [p[:, 1] for p in profile.to_polygons()]), 9))
    merged = []                                     # [(cross-section, top z, on axis)]
    for z0, z1 in zip(heights[:-1], heights[1:]):
        band = profile ^ manifold3d.CrossSection.square((hi[0] + 1.0, z1 - z0)).translate(
            (0.0, z0))
        for trap in band.decompose():
            if trap.area() < 1e-12:
                continue
            axis = trap.bounds()[0] < 1e-9
            for i, (prev, top, prev_axis) in enumerate(merged):
                if top != z0 or prev_axis != axis:
                    continue
                joined = prev + trap
                if joined.num_contour() == 1 and \
                        joined.hull().area() - joined.area() <= 1e-6 * joined.area():
                    merged[i] = (joined, z1, axis)
                    break
            else:
                merged.append((trap, z1, axis))
    angles = 2 * np.pi * np.arange(settings.sectors + 1) / settings.sectors
    pieces = []
    for cs, _, axis in merged:
        poly = np.concatenate(cs.to_polygons())
        ring = np.stack([poly[:, 0, None] * np.cos(angles), poly[:, 0, None] * np.sin(angles),
                         np.broadcast_to(poly[:, 1, None], (len(poly), len(angles)))], -1)
        if axis:
            pieces.append(_hull_vertices(ring.reshape(-1, 3)))
        else:
            pieces.extend(_hull_vertices(ring[:, k:k + 2].reshape(-1, 3))
                          for k in range(settings.sectors))
    volume = sum(_hull(p).volume() for p in pieces)
    # The chords lose up to 1 - sin(2 pi / n) n / (2 pi) of a circle's area.
    chords = 1 - np.sin(2 * np.pi / settings.sectors) * settings.sectors / (2 * np.pi)
    if abs(volume / solid.volume - 1) > settings.lathe_tolerance + chords:
        return None
    return pieces


def default_cache_dir() -> pathlib.Path:
    return pathlib.Path(os.environ.get("JAXGRASP_SIM_CACHE",
                                       pathlib.Path.home() / ".cache" / "jaxgrasp" / "sim"))


def _coacd_pieces(solid: trimesh.Trimesh, settings: Decomposition, cache_dir):
    try:
        import coacd
    except ImportError as err:
        raise ImportError("a non-convex solid needs CoACD: pip install 'jaxgrasp[sim]'") from err
    verts = np.ascontiguousarray(solid.vertices, np.float64)
    faces = np.ascontiguousarray(solid.faces, np.int64)
    key = hashlib.sha256()
    key.update(np.round(verts, 9).tobytes())
    key.update(faces.tobytes())
    key.update(json.dumps([dataclasses.asdict(settings), getattr(coacd, "__version__", "")],
                          sort_keys=True).encode())
    folder = pathlib.Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = folder / f"coacd-{key.hexdigest()[:32]}.npz"
    if path.exists():
        with np.load(path) as f:
            return np.split(f["vertices"], np.cumsum(f["counts"])[:-1])
    folder.mkdir(parents=True, exist_ok=True)
    parts = _run_coacd(verts, faces, settings, folder)
    pieces = [_hull_vertices(v) for v in parts if _hull(v).volume() > 1e-10]
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez(tmp, vertices=np.concatenate(pieces), counts=[len(p) for p in pieces])
    os.replace(tmp, path)
    return pieces


_COACD_CHILD = """
import sys, numpy as np, coacd
src, dst, threshold, seed = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
with np.load(src) as f:
    mesh = coacd.Mesh(f["vertices"], f["faces"])
coacd.set_log_level("error")
parts = coacd.run_coacd(mesh, threshold=threshold, max_convex_hull=-1, seed=seed)
np.savez(dst, vertices=np.concatenate([np.asarray(v) for v, _ in parts]),
         counts=[len(v) for v, _ in parts])
"""


def _run_coacd(verts, faces, settings: Decomposition, folder: pathlib.Path):
    """CoACD's hull vertex sets of one solid, computed in a child process: CoACD aborts the
    process on some inputs (a failed assertion in its triangle intersection test)."""
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        src, dst = pathlib.Path(tmp, "in.npz"), pathlib.Path(tmp, "out.npz")
        np.savez(src, vertices=verts, faces=faces)
        run = subprocess.run([sys.executable, "-c", _COACD_CHILD, str(src), str(dst),
                              repr(settings.coacd_threshold), str(settings.seed)],
                             capture_output=True, text=True)
        if run.returncode != 0 or not dst.exists():
            raise RuntimeError(f"CoACD failed on a solid of {len(faces)} faces (settings "
                               f"{settings}): exit {run.returncode}; {run.stderr.strip()[-400:]}")
        with np.load(dst) as f:
            return np.split(f["vertices"], np.cumsum(f["counts"])[:-1])


def object_xml(sim: SimObject, friction: float, torsional: float) -> tuple[str, str]:
    """MJCF of the object: (<mesh> assets, the free body `object` with one geom per piece).

    Geom k (named `piece{k}`) is piece k, part `sim.piece_part[k]`; contype 1 / conaffinity 1.
    The inertial is explicit, so the pieces' overlaps do not count twice.
    """
    assets = "".join(f'<mesh name="piece{k}" vertex="{vec(p)}"/>'
                     for k, p in enumerate(sim.pieces))
    i = sim.inertia
    geoms = "".join(
        f'<geom name="piece{k}" type="mesh" mesh="piece{k}" contype="1" conaffinity="1" '
        f'condim="4" friction="{friction:g} {torsional:g} 0.0001"/>'
        for k in range(len(sim.pieces)))
    body = (f'<body name="object"><freejoint name="object"/>'
            f'<inertial pos="{vec(sim.com)}" mass="{sim.mass:.9g}" fullinertia="'
            f'{vec([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]])}"/>{geoms}</body>')
    return assets, body


def placed_pieces(placed, to_frame=None) -> tuple:
    """The convex pieces of a placed world instance (a `jaxgrasp.world.scene.Placed`: an
    occluder), in the frame `to_frame` [4, 4] takes the world to (None: the world frame).

    The pieces are those of `world_object(placed.class_name, placed.shape_seed)` moved by the
    placement (a yaw, a uniform scale and a translation keep a piece convex).
    """
    transform = np.asarray(placed.transform, np.float64)
    if to_frame is not None:
        transform = np.asarray(to_frame, np.float64) @ transform
    _, body = world_object(placed.class_name, placed.shape_seed)
    return tuple(p @ transform[:3, :3].T + transform[:3, 3] for p in body.pieces)


def obstacle_xml(pieces, friction: float, torsional: float) -> tuple[str, str]:
    """MJCF of static obstacles: (<mesh> assets, geoms `obstacle{k}` of the world body).

    Each piece [V, 3] (V >= 4, the frame of the scene) is one convex mesh geom fixed to the
    table, contype 1 / conaffinity 1: the hand and the object collide with it; it does not move
    (a pushed occluder is not modelled).

    Raises:
      ValueError: naming `obstacles[k]`, a piece that is not [V >= 4, 3] finite points.
    """
    assets, geoms = [], []
    for k, piece in enumerate(pieces):
        piece = np.asarray(piece, np.float64)
        if piece.ndim != 2 or piece.shape[1] != 3 or len(piece) < 4 \
                or not np.isfinite(piece).all():
            raise ValueError(f"obstacles[{k}]: expected [V >= 4, 3] finite vertices of a convex "
                             f"piece, got shape {list(piece.shape)}")
        assets.append(f'<mesh name="obstacle{k}" vertex="{vec(piece)}"/>')
        geoms.append(f'<geom name="obstacle{k}" type="mesh" mesh="obstacle{k}" contype="1" '
                     f'conaffinity="1" condim="4" friction="{friction:g} {torsional:g} 0.0001"/>')
    return "".join(assets), "".join(geoms)
