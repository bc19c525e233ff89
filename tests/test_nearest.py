"""`nearest.SurfaceIndex` (behind `PartMesh.nearest_part`) gives trimesh's `closest_point` answer
on random, inner, far, duplicate and tied points (vertices and edges shared by two parts)."""

import numpy as np
import pytest
import trimesh

from jaxgrasp.world import nearest, shapes


def trimesh_parts(obj, points):
    return obj.face_part[trimesh.proximity.closest_point(obj.mesh, points)[2]]


@pytest.mark.parametrize("name, seed", [("mug", 3), ("watering_can", 1), ("spatula", 2)])
def test_nearest_part_is_trimeshs(name, seed):
    obj = shapes.make_object(name, seed)
    rng = np.random.default_rng(seed)
    surface = obj.sample_surface(500, rng)[0]
    lo, hi = obj.mesh.bounds
    # Shared edges and vertices between faces of two parts: distance ties broken by trimesh.
    faces = obj.mesh.faces
    across = np.ptp(obj.face_part[obj.mesh.face_adjacency], axis=1) > 0
    edges = obj.mesh.face_adjacency_edges[across]
    assert len(edges)
    on_edges = obj.mesh.vertices[edges].mean(1)
    verts = obj.mesh.vertices[np.unique(faces[np.isin(obj.face_part, [0])])][:200]
    points = np.concatenate([
        surface, surface + rng.normal(0.0, 0.01, surface.shape),       # on and about the surface
        rng.uniform(lo, hi, (500, 3)),                                # inside and between parts
        rng.uniform(lo - 0.3, hi + 0.3, (50, 3)),                     # far away
        on_edges, on_edges + rng.normal(0.0, 1e-5, on_edges.shape), verts,
        np.repeat(surface[:5], 3, 0)])                                # duplicates
    index = nearest.SurfaceIndex(obj.mesh, obj.face_part, chunk=97)
    np.testing.assert_array_equal(index.nearest_values(points), trimesh_parts(obj, points))
    np.testing.assert_array_equal(obj.nearest_part(points), trimesh_parts(obj, points))
    assert index.nearest_values(np.zeros((0, 3))).shape == (0,)


def test_nearest_part_brute_force_on_a_two_part_box():
    """Against a brute force over every face, on a box split into two parts at x = 0: points
    nearer one half's faces get that half, whatever the chunking."""
    halves = [trimesh.creation.box([0.05, 0.04, 0.03]).apply_translation([s * 0.025, 0, 0])
              for s in (-1, 1)]
    mesh, face_part = shapes.union(halves, [np.zeros(12, np.int32), np.ones(12, np.int32)])
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.08, 0.08, (400, 3))
    tri = np.asarray(mesh.triangles)
    close = trimesh.triangles.closest_point(np.repeat(tri, len(points), 0),
                                            np.tile(points, (len(tri), 1)))
    dist = np.linalg.norm(close - np.tile(points, (len(tri), 1)), axis=-1).reshape(len(tri), -1)
    best = dist.min(0)
    parts = [set(face_part[dist[:, i] <= best[i] + 1e-9]) for i in range(len(points))]
    got = nearest.SurfaceIndex(mesh, face_part, chunk=64).nearest_values(points)
    assert all(g in p for g, p in zip(got, parts))
    clear = np.array([len(p) == 1 for p in parts])
    assert clear.mean() > 0.9
    np.testing.assert_array_equal(got[clear], [min(p) for p, c in zip(parts, clear) if c])
