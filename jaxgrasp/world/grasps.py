"""Task-agnostic antipodal grasps for the docs/spec.md#3 parallel-jaw gripper, and task labels.

Gripper frame: approach +x, fingers along +-y, origin midway between palm and fingertips (the grasp
centre of `jaxgrasp.gripper.grasp_centres`). A sampled grasp closes on two contacts at gripper
coordinates (s, +-w/2, 0), with w the object width at the contacts (at most `MAX_OPENING`) and s a
small random depth offset along the approach axis.

Collision model (documented choice): the gripper is a set of probe segments, each finger's closing
sweep from the open position (y = +-(0.04 + finger thickness)) to 2 mm short of its contact, at the
fingers' front, middle and back and at z = +-1 cm; the palm across y at x = -0.035; and the wrist
from x = -0.10 to the palm. A grasp collides when a segment starts inside the object or a ray along
it hits the object before its end. On a point cloud a segment collides when one of its points comes
within `cloud_clearance` of a cloud point. The approach sweep from afar is not checked.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from scipy.spatial import cKDTree

from jaxgrasp import gripper, ops
from jaxgrasp.world import render
from jaxgrasp.world.shapes import PartMesh

__all__ = [
    "MAX_OPENING",
    "UNCLEAR",
    "GraspSet",
    "cloud_collisions",
    "estimate_normals",
    "exit_points",
    "friction_cone_ok",
    "mesh_candidates",
    "mesh_collisions",
    "part_labels",
    "poses_from_contacts",
    "probe_segments",
    "sample_grasps",
    "sample_grasps_on_cloud",
    "spread",
    "task_labels",
]

MAX_OPENING = float(gripper.MAX_OPENING)
FRICTION = 0.4
FINGER_THICKNESS = 0.01
FINGER_CLEARANCE = 0.002
#: Label of a grasp whose contacts/centre straddle allowed and other parts (TaskGrasp "unclear").
UNCLEAR = 0

_fps = jax.jit(ops.farthest_point_sampling_unchecked, static_argnums=1)


@dataclasses.dataclass(frozen=True)
class GraspSet:
    """G grasps.

    Attributes:
      poses: [G, 4, 4] float32 gripper-to-world poses.
      contacts: [G, 2, 3] float32 contact points (finger +y, finger -y).
      widths: [G] float32 distance between the contacts.
      contact_parts: [G, 2] int32 part index at each contact (-1 when unknown).
      centre_parts: [G] int32 part of the surface point nearest the grasp centre (-1 when unknown).
    """

    poses: np.ndarray
    contacts: np.ndarray
    widths: np.ndarray
    contact_parts: np.ndarray
    centre_parts: np.ndarray

    def __len__(self) -> int:
        return len(self.poses)

    def take(self, index) -> GraspSet:
        return GraspSet(*(getattr(self, f.name)[index] for f in dataclasses.fields(self)))


def friction_cone_ok(contacts: np.ndarray, normals: np.ndarray,
                     friction: float = FRICTION) -> np.ndarray:
    """Antipodal test: [G, 2, 3] contacts, [G, 2, 3] outward normals -> [G] bool.

    The closing line between the contacts must lie inside both friction cones (half-angle
    atan(friction)) around the inward normals.
    """
    axis = contacts[:, 1] - contacts[:, 0]
    axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
    cos = np.cos(np.arctan(friction))
    return (np.sum(-normals[:, 0] * axis, -1) >= cos) & (np.sum(normals[:, 1] * axis, -1) >= cos)


def probe_segments(widths: np.ndarray, clearance: float = FINGER_CLEARANCE) -> np.ndarray:
    """Gripper-frame probe segments for each opening: [G] -> [G, S, 2, 3] (start, end).

    The finger sweeps end `clearance` short of the contacts.
    """
    g = len(widths)
    outer = MAX_OPENING / 2 + FINGER_THICKNESS
    inner = widths / 2 + clearance
    segs = []
    for side in (1.0, -1.0):
        for x in (-0.03, 0.0, 0.03):
            for z in (-0.01, 0.01):
                a = np.tile([x, side * outer, z], (g, 1))
                b = np.stack([np.full(g, x), side * inner, np.full(g, z)], -1)
                segs.append(np.stack([a, b], 1))
    for z in (-0.01, 0.01):
        segs.append(np.tile([[-0.035, -outer, z], [-0.035, outer, z]], (g, 1, 1)))
    segs.append(np.tile([[-0.10, 0.0, 0.0], [-0.035, 0.0, 0.0]], (g, 1, 1)))
    return np.stack(segs, 1)


def _world_segments(poses, widths, clearance=FINGER_CLEARANCE):
    segs = probe_segments(widths, clearance)
    return np.einsum("gij,gsej->gsei", poses[:, :3, :3], segs) + poses[:, None, None, :3, 3]


def mesh_collisions(obj: PartMesh, poses: np.ndarray, widths: np.ndarray,
                    table_z: float | None = 0.0, use_embree: bool | None = None) -> np.ndarray:
    """[G] bool: the gripper's probe segments meet the object (or go below the table).

    Poses below the table are rejected first, so only the others are ray cast. A probe segment
    meets the object where it crosses the surface or starts inside the solid.
    """
    segs = _world_segments(poses, widths)
    bad = np.zeros(len(segs), bool)
    if table_z is not None:
        bad = (segs[..., 2] < table_z).any((1, 2))
    rest = np.flatnonzero(~bad)
    segs = segs[rest]
    g, s = segs.shape[:2]
    start, end = segs[:, :, 0].reshape(-1, 3), segs[:, :, 1].reshape(-1, 3)
    vec = end - start
    length = np.linalg.norm(vec, axis=-1)
    direction = vec / length[:, None]
    hit_t, face = render.first_hits(obj.mesh, start, direction, use_embree=use_embree)
    if obj.mesh.is_watertight:
        # A segment that starts inside a closed solid first meets a face from behind (the same
        # answer as `contains` on 480,000 probe segments of eight classes, at half the rays).
        inside = (face >= 0) & (np.einsum(
            "ij,ij->i", obj.mesh.face_normals[np.maximum(face, 0)], direction) > 0)
    else:
        inside = obj.contains(start, use_embree)
    meets = (hit_t < length) | inside
    bad[rest] = meets.reshape(g, s).any(1)
    return bad


def cloud_collisions(tree: cKDTree, poses, widths, table_z: float | None = 0.0,
                     clearance: float = 0.003, step: float = 0.004) -> np.ndarray:
    """[G] bool: a probe point comes within `clearance` of the cloud (or below the table).

    The finger sweeps stop 2 * clearance short of the contacts, whose own points would otherwise
    count as obstacles.
    """
    segs = _world_segments(poses, widths, 2 * clearance)
    g, s = segs.shape[:2]
    t = np.linspace(0, 1, int(np.ceil(0.1 / step)) + 1)
    pts = segs[:, :, :1] + t[None, None, :, None] * (segs[:, :, 1:] - segs[:, :, :1])
    dist, _ = tree.query(pts.reshape(-1, 3), k=1, distance_upper_bound=clearance)
    bad = np.isfinite(dist).reshape(g, -1).any(1)
    if table_z is not None:
        bad |= (segs[..., 2] < table_z).any((1, 2))
    return bad


#: Range of the contacts' position along the approach axis in the gripper frame: the fingers span
#: x in [-0.03, 0.03], so 0.025 is a fingertip grasp (what flat objects on a table allow).
DEPTH_RANGE = (-0.01, 0.027)


def poses_from_contacts(contacts: np.ndarray, rng: np.random.Generator, angles: int = 4,
                        depth_range=DEPTH_RANGE):
    """Gripper poses closing on contact pairs [C, 2, 3], `angles` approach directions each.

    Returns:
      poses [C * angles, 4, 4] and the contact-pair index of each pose [C * angles].
    """
    c = len(contacts)
    y = contacts[:, 0] - contacts[:, 1]
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    ref = np.where(np.abs(y[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(y, ref)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    v = np.cross(y, u)
    # One approach of each set points as far down as the closing axis allows (top-down grasps are
    # the ones a table leaves free); the others are spaced evenly around the closing axis.
    down = np.arctan2(-v[:, 2], -u[:, 2])
    step = 2 * np.pi / angles
    theta = (down + rng.normal(0.0, 0.2, c))[:, None] + np.arange(angles)[None] * step
    x = np.cos(theta)[..., None] * u[:, None] + np.sin(theta)[..., None] * v[:, None]
    x = x.reshape(-1, 3)
    y = np.repeat(y, angles, 0)
    centre = np.repeat(contacts.mean(1), angles, 0)
    depth = rng.uniform(*depth_range, len(x))
    poses = np.tile(np.eye(4), (len(x), 1, 1))
    poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2] = x, y, np.cross(x, y)
    poses[:, :3, 3] = centre - depth[:, None] * x
    return poses, np.repeat(np.arange(c), angles)


def spread(points: np.ndarray, count: int, start: int = 0) -> np.ndarray:
    """Farthest point sampling (`jaxgrasp.ops`' kernel) of `count` indices of points [P, 3],
    starting at `start`; int [count]."""
    n = len(points)
    # Padding to a power of two bounds the compiles to a handful over varying P.
    size = 1 << (n - 1).bit_length()
    padded = np.pad(np.asarray(points, np.float32), ((0, size - n), (0, 0)))
    return np.asarray(_fps(padded, count, np.arange(size) < n, start)).astype(np.int64)


def _finish(obj, contacts, poses, pair, valid, count, rng, parts_from_mesh=True) -> GraspSet:
    idx = np.flatnonzero(valid)
    if len(idx) < count:
        raise RuntimeError(f"found {len(idx)} collision-free antipodal grasps, {count} requested")
    idx = idx[spread(poses[idx, :3, 3], count, start=int(rng.integers(len(idx))))]
    con = contacts[pair[idx]]
    if parts_from_mesh and obj is not None:
        cparts = obj.nearest_part(con.reshape(-1, 3)).reshape(-1, 2)
        centre = obj.nearest_part(poses[idx, :3, 3])
    else:
        cparts, centre = np.full((len(idx), 2), -1), np.full(len(idx), -1)
    return GraspSet(poses[idx].astype(np.float32), con.astype(np.float32),
                    np.linalg.norm(con[:, 0] - con[:, 1], axis=-1).astype(np.float32),
                    cparts.astype(np.int32), centre.astype(np.int32))


def sample_grasps(obj: PartMesh, count: int, rng: np.random.Generator, *, candidates: int = 1000,
                  angles: int = 4, friction: float = FRICTION, table_z: float | None = 0.0,
                  pool: int = 4, rounds: int = 4, use_embree: bool | None = None) -> GraspSet:
    """`count` collision-free antipodal grasps on a mesh, spread over the object.

    A contact p1 is sampled on the exterior surface; the closing ray leaves it inside the friction
    cone around the inward normal and meets the far surface where it leaves the solid (p2). Pairs
    that pass the friction-cone test with width <= MAX_OPENING get `angles` approach directions.
    Rounds of `candidates` contacts (doubling each round, at most `rounds`) run until `pool * count`
    poses are collision-free; farthest point sampling of their centres then picks `count`.

    Args:
      obj: the object, in the frame the poses should be in (the table is z = `table_z`).
      count: grasps to return; RuntimeError when fewer are found.
      rng: numpy Generator (the only randomness).
      table_z: reject grasps reaching below this height; None disables the table.
    Returns:
      GraspSet with contact and centre parts from the mesh.
    """
    found = []
    for r in range(rounds):
        contacts, poses, pair, valid = mesh_candidates(
            obj, candidates << r, rng, angles, friction, table_z, use_embree)
        found.append((contacts[pair[valid]], poses[valid]))
        if sum(len(p) for _, p in found) >= pool * count:
            break
    contacts = np.concatenate([c for c, _ in found])
    poses = np.concatenate([p for _, p in found])
    every = np.arange(len(poses))
    return _finish(obj, contacts, poses, every, np.ones(len(poses), bool), count, rng)


def mesh_candidates(obj: PartMesh, n: int, rng: np.random.Generator, angles: int,
                    friction: float, table_z: float | None, use_embree: bool | None,
                    depth_range=DEPTH_RANGE):
    """Antipodal candidates of `n` surface contacts (see `sample_grasps`), collision-checked;
    the contacts lie at a depth of `depth_range` along the approach axis (`poses_from_contacts`).

    Returns:
      contacts [C, 2, 3] (the pairs that pass the friction test), poses [C * angles, 4, 4], the
      contact pair of each pose [C * angles] and whether it is collision-free [C * angles] bool.
    """
    p1, n1, _, _ = obj.sample_surface(n, rng)
    # Closing direction: a random direction inside 70% of the friction cone around -n1.
    half = 0.7 * np.arctan(friction)
    perp = rng.normal(size=p1.shape)
    perp -= n1 * np.sum(perp * n1, -1, keepdims=True)
    perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
    ang = half * np.sqrt(rng.random(len(p1)))[:, None]
    d = -np.cos(ang) * n1 + np.sin(ang) * perp
    (p2a, fa), (p2b, fb) = exit_points(obj, p1 - 1e-4 * n1, d, MAX_OPENING + 1e-4, use_embree)
    distinct = fb != fa
    p2 = np.concatenate([p2a, p2b[distinct]])
    face2 = np.concatenate([fa, fb[distinct]])
    p1, n1 = np.concatenate([p1, p1[distinct]]), np.concatenate([n1, n1[distinct]])
    ok = face2 >= 0
    contacts = np.stack([p1, p2], 1)[ok]
    normals = np.stack([n1, obj.mesh.face_normals[np.maximum(face2, 0)]], 1)[ok]
    width = np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=-1)
    good = friction_cone_ok(contacts, normals, friction) & (width > 1e-3) & (width <= MAX_OPENING)
    contacts = contacts[good]
    poses, pair = poses_from_contacts(contacts, rng, angles, depth_range)
    widths = np.linalg.norm(contacts[pair, 1] - contacts[pair, 0], axis=-1)
    valid = ~mesh_collisions(obj, poses, widths, table_z, use_embree)
    return contacts, poses, pair, valid


def exit_points(obj: PartMesh, origins, directions, max_t: float, use_embree=None):
    """Where rays from inside the solid leave it, within `max_t`.

    Returns:
      (first exit points [R, 3], face [R]) and (last exit points [R, 3], face [R]); face -1 where
      the ray does not leave the solid within max_t. The first exit gives a pinch across one wall,
      the last one a grasp around everything the closing line crosses.
    """
    index_ray, index_tri, loc = render.all_hits(obj.mesh, origins, directions, use_embree)
    t = np.sum((loc - origins[index_ray]) * directions[index_ray], -1)
    keep = t <= max_t
    index_ray, index_tri, loc, t = index_ray[keep], index_tri[keep], loc[keep], t[keep]
    outside = ~obj.contains(loc + 2e-4 * directions[index_ray], use_embree)
    sel = np.flatnonzero(outside)
    out = []
    for sign in (1.0, -1.0):
        # The face breaks ties (a ray through an edge), so the order the tracer reports hits in
        # does not decide which one is kept.
        order = sel[np.lexsort((index_tri[sel], sign * t[sel], index_ray[sel]))]
        first = order[np.unique(index_ray[order], return_index=True)[1]]
        face = np.full(len(origins), -1)
        pts = np.zeros((len(origins), 3))
        face[index_ray[first]] = index_tri[first]
        pts[index_ray[first]] = loc[first]
        out.append((pts, face))
    return out[0], out[1]


def estimate_normals(points: np.ndarray, viewpoints: np.ndarray, k: int = 16) -> np.ndarray:
    """PCA normals of a cloud [N, 3], each flipped to face its viewpoint ([N, 3] or [3])."""
    tree = cKDTree(points)
    _, nb = tree.query(points, k=min(k, len(points)))
    local = points[nb] - points[nb].mean(1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))
    normals = vecs[:, :, 0]
    flip = np.sum(normals * (np.broadcast_to(viewpoints, points.shape) - points), -1) < 0
    normals[flip] *= -1
    return normals


def sample_grasps_on_cloud(points: np.ndarray, viewpoints: np.ndarray, count: int,
                           rng: np.random.Generator, *, obj: PartMesh | None = None,
                           normals: np.ndarray | None = None, candidates: int = 1500,
                           angles: int = 4, friction: float = FRICTION,
                           table_z: float | None = 0.0) -> GraspSet:
    """Antipodal grasps on an observed (partial, fused) cloud, as ContactGraspNet does per view.

    Normals are estimated from the cloud (oriented toward `viewpoints`, the camera position of each
    point or one position) unless given. From a contact p1 the closing line along -n1 is marched in
    1.5 mm steps; p2 is the first cloud point within 3 mm of the line whose normal passes the
    friction-cone test. Collisions are checked against the cloud. Parts (hence task labels) come
    from the ground-truth mesh `obj` when given.

    Args:
      points: [N, 3] cloud in the frame of the poses.
      viewpoints: [N, 3] or [3] camera positions used to orient the normals.
    Returns:
      GraspSet; RuntimeError when fewer than `count` grasps are found.
    """
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 16:
        raise ValueError(f"points: expected shape [N >= 16, 3], got {list(points.shape)}")
    if normals is None:
        normals = estimate_normals(points, np.asarray(viewpoints, np.float64))
    tree = cKDTree(points)
    i1 = rng.choice(len(points), size=min(candidates, len(points)), replace=False)
    p1, n1 = points[i1], normals[i1]
    ts = np.arange(0.003, MAX_OPENING, 0.0015)
    line = p1[:, None] - ts[None, :, None] * n1[:, None]
    dist, j = tree.query(line.reshape(-1, 3), k=1, distance_upper_bound=0.003)
    j = j.reshape(len(p1), len(ts))
    hit = np.isfinite(dist).reshape(j.shape)
    jj = np.where(hit, j, 0)
    p2, n2 = points[jj], normals[jj]
    cand = np.stack([np.broadcast_to(p1[:, None], p2.shape), p2], 2).reshape(-1, 2, 3)
    nrm = np.stack([np.broadcast_to(n1[:, None], n2.shape), n2], 2).reshape(-1, 2, 3)
    width = np.linalg.norm(cand[:, 1] - cand[:, 0], axis=-1)
    ok = hit.reshape(-1) & friction_cone_ok(cand, nrm, friction) & (width <= MAX_OPENING)
    ok = ok.reshape(j.shape)
    has = ok.any(1)
    first = np.argmax(ok, 1)
    contacts = cand.reshape(len(p1), len(ts), 2, 3)[np.flatnonzero(has), first[has]]
    poses, pair = poses_from_contacts(contacts, rng, angles)
    widths = np.linalg.norm(contacts[pair, 1] - contacts[pair, 0], axis=-1)
    valid = ~cloud_collisions(tree, poses, widths, table_z)
    return _finish(obj, contacts, poses, pair, valid, count, rng, parts_from_mesh=obj is not None)


def task_labels(grasps: GraspSet, part_names, allowed) -> np.ndarray:
    """TaskGrasp grasp labels for one task: [G] int32 in {1, 0, -1}.

    1 when both contacts and the centre lie on allowed parts, -1 when none does, 0 (unclear) when
    they straddle allowed and other parts. An empty `allowed` (the class does not afford the task)
    makes every grasp -1.
    """
    return part_labels(grasps.contact_parts, grasps.centre_parts, part_names, allowed)


def part_labels(contact_parts, centre_parts, part_names, allowed) -> np.ndarray:
    """`task_labels`' rule on the parts alone: contact parts [G, 2] and centre parts [G] int ->
    [G] int32 in {1, 0, -1}."""
    ids = np.array([part_names.index(p) for p in allowed], np.int32)
    parts = np.concatenate([np.asarray(contact_parts).reshape(-1, 2),
                            np.asarray(centre_parts).reshape(-1, 1)], 1)
    on = np.isin(parts, ids)
    return np.where(on.all(1), 1, np.where(on.any(1), UNCLEAR, -1)).astype(np.int32)
