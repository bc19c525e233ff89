"""The part of a mesh's surface point nearest each query point: trimesh's answer, faster.

`trimesh.proximity.closest_point` bounds each query by its nearest vertex (far, where triangles
are large, as on a cup's walls) and sorts each query's candidate faces in a Python loop. Here the
bound is the nearest of ten surface samples a face, the candidates are the faces whose bounding
sphere, plane and bounding box all come within it (about ten a query inside a cup), their exact
distances come from `trimesh.triangles.closest_point`, and each query's nearest face is a grouped
minimum. A query whose nearest faces of two different parts lie within trimesh's tie tolerance
(its closest point on an edge between parts) is asked of trimesh itself, which breaks such ties
by the faces' normals. So the part is trimesh's (tested on points on, about, inside and far from
three classes' meshes, and on the edges between their parts); what it saves a build is in
docs/speed.md.
"""

from __future__ import annotations

import itertools

import numpy as np
import trimesh
from scipy.spatial import cKDTree

__all__ = ["SurfaceIndex"]

#: Squared distances closer than this are a tie (trimesh's `tol.merge`, which its own tie rule uses,
#: with a margin).
_TIE = 1e-7
#: Surface samples per face for the upper bound (the vertices, the centroid and points between).
_BARY = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [4, 1, 1], [1, 4, 1], [1, 1, 4],
                  [1, 1, 0], [0, 1, 1], [1, 0, 1]], np.float64)
_BARY /= _BARY.sum(1, keepdims=True)


class SurfaceIndex:
    """A mesh's faces, indexed for nearest-face queries. Build once per mesh (the mesh must not
    change after).

    Args:
      mesh: the triangle mesh, F faces.
      face_value: [F] a value per face (a part index) to report of the nearest face.
      chunk: queries per block.
    """

    def __init__(self, mesh: trimesh.Trimesh, face_value, chunk: int = 512):
        self.mesh = mesh
        self.face_value = np.asarray(face_value)
        self.triangles = np.asarray(mesh.triangles, np.float64)
        self.centres = self.triangles.mean(1)
        self.radii = np.linalg.norm(self.triangles - self.centres[:, None], axis=-1).max(1)
        self.normals = np.asarray(mesh.face_normals, np.float64)
        # Each face's bounding box, relative to its centre.
        self.low = self.triangles.min(1) - self.centres
        self.high = self.triangles.max(1) - self.centres
        self.centre_tree = cKDTree(self.centres)
        self.samples = cKDTree(np.einsum("sk,fkd->fsd", _BARY, self.triangles).reshape(-1, 3))
        self.chunk = chunk

    def nearest_values(self, points) -> np.ndarray:
        """[P, 3] -> [P] `face_value` of the face nearest each point (trimesh's choice on ties)."""
        points = np.asarray(points, np.float64).reshape(-1, 3)
        out = np.empty(len(points), self.face_value.dtype)
        ask = [np.zeros(0, np.int64)]
        for start in range(0, len(points), self.chunk):
            block = np.arange(start, min(start + self.chunk, len(points)))
            values, tied = self._block(points[block])
            out[block] = values
            ask.append(block[tied])
        ask = np.concatenate(ask)
        if len(ask):
            _, _, face = trimesh.proximity.closest_point(self.mesh, points[ask])
            out[ask] = self.face_value[face]
        return out

    def _block(self, query):
        """[Q, 3] -> the nearest face's value [Q] and [Q] bool: tied with another value's face."""
        bound = self.samples.query(query)[0] + 1e-6
        # Candidates: faces whose lower bounds on the distance reach within the bound: the
        # bounding sphere's (the faces' centres in a k-d tree), then the plane's and the bounding
        # box's. Differences are taken from each face's centre, so small distances are not
        # computed from far away.
        near = self.centre_tree.query_ball_point(query, bound + self.radii.max())
        row = np.repeat(np.arange(len(query)), [len(f) for f in near])
        face = np.fromiter(itertools.chain.from_iterable(near), np.int64, len(row))
        offset = query[row] - self.centres[face]
        keep = np.linalg.norm(offset, axis=-1) - self.radii[face] <= bound[row]
        row, face, offset = row[keep], face[keep], offset[keep]
        plane = np.abs(np.einsum("ij,ij->i", offset, self.normals[face]))
        outside = np.maximum(0.0, np.maximum(self.low[face] - offset, offset - self.high[face]))
        keep = np.maximum(plane, np.linalg.norm(outside, axis=-1)) <= bound[row]
        row, face = row[keep], face[keep]
        close = trimesh.triangles.closest_point(self.triangles[face], query[row])
        dist2 = np.einsum("ij,ij->i", query[row] - close, query[row] - close)
        # Sort by (query, distance): each query's first pair is its nearest face.
        order = np.lexsort((face, dist2, row))
        row, face, dist2 = row[order], face[order], dist2[order]
        first = np.flatnonzero(np.r_[True, row[1:] != row[:-1]])
        if len(first) != len(query):  # the face of each query's nearest sample always passes
            raise RuntimeError(f"nearest: {len(query) - len(first)} of {len(query)} queries kept "
                               "no candidate face (a degenerate mesh?)")
        best_value, best = self.face_value[face[first]], dist2[first]
        counts = np.diff(np.r_[first, len(row)])
        other = self.face_value[face] != np.repeat(best_value, counts)
        rival = np.minimum.reduceat(np.where(other, dist2, np.inf), first)
        return best_value, rival - best <= _TIE
