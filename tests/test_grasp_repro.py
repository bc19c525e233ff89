"""Seeded grasp sampling gives the same grasps in every process, on open meshes too."""

import os
import subprocess
import sys

import numpy as np
import trimesh

from jaxgrasp.world import shapes

# An icosphere with a hole and a plate beyond it: from inside, a ray out through the hole meets the
# plate, so the two ways along one ray disagree on inside or outside and another direction must
# decide (trimesh's `contains` draws an unseeded random one); the hole faces trimesh's first ray.
# Several seeded calls in one process, so that a chance agreement of two processes is unlikely.
_SAMPLE = """
import hashlib
import numpy as np
import trimesh
from jaxgrasp.world.grasps import sample_grasps
from jaxgrasp.world.shapes import PartMesh

toward = trimesh.util.unitize([0.44, 0.62, 0.65])
shell = trimesh.creation.icosphere(subdivisions=2, radius=0.035)
shell.update_faces(shell.triangles_center @ toward < 0.02)
shell.remove_unreferenced_vertices()
plate = trimesh.creation.box([0.06, 0.06, 0.01])
plate.apply_translation(0.06 * toward)
mesh = trimesh.util.concatenate([shell, plate])
mesh.apply_translation([0.0, 0.0, -mesh.bounds[0, 2]])
assert not mesh.is_watertight
obj = PartMesh(mesh, np.zeros(len(mesh.faces), np.int32), ("body",), "open")
digest = hashlib.sha256()
for seed in range(4):
    digest.update(np.ascontiguousarray(sample_grasps(obj, 96, np.random.default_rng(seed)).poses))
print(digest.hexdigest())
"""


def test_sample_grasps_on_an_open_mesh_is_the_same_in_two_processes():
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    runs = [subprocess.Popen([sys.executable, "-c", _SAMPLE], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True) for _ in range(2)]
    hashes = []
    for run in runs:
        out, err = run.communicate(timeout=300)
        assert run.returncode == 0, err
        hashes.append(out.strip())
    assert hashes[0] == hashes[1]


def test_part_mesh_contains_matches_trimesh_on_a_closed_mesh():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    obj = shapes.PartMesh(mesh, np.zeros(len(mesh.faces), np.int32), ("body",), "sphere")
    points = np.random.default_rng(0).uniform(-0.04, 0.04, (500, 3))
    inside = obj.contains(points)
    np.testing.assert_array_equal(inside, mesh.contains(points))
    assert 0 < inside.sum() < len(points)
