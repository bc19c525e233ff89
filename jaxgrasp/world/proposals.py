"""Grasp candidates as a grasp network proposes them: each anchored at one observed contact.

A network such as ContactGraspNet (the paper's grasp sampler) proposes grasps at points it
observes and infers the rest of each grasp, the second finger's contact and the approach, from what
it has learnt of shapes. The benchmark (docs/spec.md#9) stands in for that inference with the mesh:

    pool = make_pool(scene.target, rng)                  # GraspSet, once per scene
    index = anchored(pool, cloud.points, 128, rng)      # [K] candidates of one observed cloud
    labels = grasps.task_labels(pool.take(index), scene.target.part_names, allowed)

The pool holds collision-free antipodal grasps sampled densely on the target's mesh
(`grasps.mesh_candidates`). A cloud's candidates are the pool's grasps with a contact within
`tolerance` of an observed point (with `both_contacts=True` both contacts must be observed, the
stricter rule of the benchmark's first version, kept for the record), spread over the observed
surface by farthest point sampling of their observed contacts. So a view that sees a little of the
task part already yields task-correct candidates, and the model's ranking of them, not their mere
existence, decides the view's AP.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from jaxgrasp.world import grasps
from jaxgrasp.world.shapes import PartMesh

__all__ = ["ANCHOR_TOLERANCE", "anchored", "make_pool", "observed_contacts"]

#: Observed points lie on the surface up to depth noise and the fusion voxel (3 mm).
ANCHOR_TOLERANCE = 0.004


def make_pool(obj: PartMesh, rng: np.random.Generator, *, contacts: int = 6000, angles: int = 4,
              table_z: float | None = 0.0, use_embree: bool | None = None,
              depth_range=grasps.DEPTH_RANGE) -> grasps.GraspSet:
    """The pool of `obj`: every collision-free grasp of `contacts` mesh contacts, `angles` approach
    directions each (`grasps.mesh_candidates`, contacts at `depth_range` along the approach), in
    the frame of `obj`, with contact parts and centre parts from the mesh (as
    `grasps.sample_grasps`).

    Raises:
      RuntimeError: no collision-free grasp at all.
    """
    pair_contacts, poses, pair, valid = grasps.mesh_candidates(
        obj, contacts, rng, angles, grasps.FRICTION, table_z, use_embree, depth_range)
    keep = np.flatnonzero(valid)
    if len(keep) == 0:
        raise RuntimeError(f"{obj.class_name}: no collision-free antipodal grasp among "
                           f"{len(poses)} candidates")
    con = pair_contacts[pair[keep]]
    return grasps.GraspSet(
        poses[keep].astype(np.float32), con.astype(np.float32),
        np.linalg.norm(con[:, 0] - con[:, 1], axis=-1).astype(np.float32),
        obj.nearest_part(con.reshape(-1, 3)).reshape(-1, 2).astype(np.int32),
        obj.nearest_part(poses[keep, :3, 3]).astype(np.int32))


def anchored(pool: grasps.GraspSet, points: np.ndarray, count: int, rng: np.random.Generator, *,
             tolerance: float = ANCHOR_TOLERANCE, both_contacts: bool = False) -> np.ndarray:
    """The candidates of an observed cloud: indices [K] into the pool, K = min(count, anchored).

    A grasp is anchored when one of its contacts (both with `both_contacts`) lies within
    `tolerance` of an observed point of `points` [N, 3]. The K are spread over the observed
    surface: farthest point sampling over each anchored grasp's observed contact (the nearer one),
    from a random start. Empty when nothing is anchored (or `points` is empty).
    """
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if count < 1:
        raise ValueError(f"count: expected >= 1 candidates, got {count}")
    if len(points) == 0:
        return np.zeros(0, np.int64)
    cloud = cKDTree(points)
    contacts = pool.contacts.reshape(-1, 3).astype(np.float64)
    distance = cloud.query(contacts, distance_upper_bound=tolerance)[0].reshape(-1, 2)
    seen = np.isfinite(distance)
    ok = seen.all(1) if both_contacts else seen.any(1)
    index = np.flatnonzero(ok)
    if len(index) <= count:
        return index
    nearer = np.argmin(np.where(seen[index], distance[index], np.inf), axis=1)
    anchors = pool.contacts[index, nearer]
    picked = grasps.spread(anchors, count, start=int(rng.integers(len(index))))
    return np.sort(index[picked])


def observed_contacts(contacts: np.ndarray, points: np.ndarray, *,
                      tolerance: float = ANCHOR_TOLERANCE) -> np.ndarray:
    """[K, 2] bool: which of the grasps' contacts `contacts` [K, 2, 3] lie within `tolerance` of an
    observed point of `points` [N, 3] (all False when `points` is empty)."""
    contacts = np.asarray(contacts, np.float64).reshape(-1, 2, 3)
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points) == 0 or len(contacts) == 0:
        return np.zeros((len(contacts), 2), bool)
    distance = cKDTree(points).query(contacts.reshape(-1, 3), distance_upper_bound=tolerance)[0]
    return np.isfinite(distance).reshape(-1, 2)
