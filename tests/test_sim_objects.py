"""Decomposition of the world's objects into labelled convex pieces, and their mass."""

import numpy as np
import pytest

pytest.importorskip("mujoco")

import trimesh  # noqa: E402

from jaxgrasp.sim import objects  # noqa: E402
from jaxgrasp.world import shapes  # noqa: E402
from jaxgrasp.world.shapes import PartMesh  # noqa: E402


def _part_mesh(mesh, name="box"):
    return PartMesh(mesh, np.zeros(len(mesh.faces), np.int32), ("body",), name)


def test_convex_box_is_one_piece_with_the_box_inertia():
    a, b, c = 0.04, 0.03, 0.05
    sim = objects.sim_object(_part_mesh(trimesh.creation.box([a, b, c])))
    assert sim.piece_method == ("convex",)
    mass = objects.DENSITY * a * b * c
    assert sim.mass == pytest.approx(mass)
    np.testing.assert_allclose(np.diag(sim.inertia),
                               mass / 12 * np.array([b * b + c * c, a * a + c * c, a * a + b * b]),
                               rtol=1e-9)
    assert abs(sim.volume_error) < 1e-9


def test_cup_lathe_is_cut_exactly_and_by_part():
    """The cup is one lathed solid labelled body / rim by height: exact revolved pieces, each on
    one side of the label's height."""
    obj, sim = objects.world_object("cup", 0)
    assert set(sim.piece_method) == {"lathe"}
    assert abs(sim.volume_error) < 0.01
    split = {p: np.array([v[:, 2].mean() for v, q in zip(sim.pieces, sim.piece_part) if q == p])
             for p in (0, 1)}
    assert len(split[0]) and len(split[1])
    assert split[0].max() < split[1].min()                               # body below the rim
    # Each piece's part is the part of the mesh faces around it.
    centres = np.array([v.mean(0) for v in sim.pieces])
    np.testing.assert_array_equal(obj.nearest_part(centres), sim.piece_part)


def test_coacd_pieces_are_cached_by_hash(tmp_path):
    pytest.importorskip("coacd")
    # An L of two boxes: neither convex nor a lathe.
    solid = shapes.union([shapes.box([0.06, 0.02, 0.02], [0.03, 0.0, 0.01]),
                          shapes.box([0.02, 0.02, 0.06], [0.01, 0.0, 0.03])],
                         [np.zeros(12, np.int32), np.zeros(12, np.int32)])[0]
    obj = _part_mesh(solid, "ell")
    first = objects.sim_object(obj, cache_dir=tmp_path)
    assert set(first.piece_method) == {"coacd"} and len(first.pieces) >= 2
    assert abs(first.volume_error) < 0.03
    assert len(list(tmp_path.glob("coacd-*.npz"))) == 1
    again = objects.sim_object(obj, cache_dir=tmp_path)
    for p, q in zip(first.pieces, again.pieces, strict=True):
        np.testing.assert_array_equal(p, q)
    other = objects.sim_object(obj, cache_dir=tmp_path,
                               settings=objects.Decomposition(coacd_threshold=0.05))
    assert other.pieces_volume > 0
    assert len(list(tmp_path.glob("coacd-*.npz"))) == 2                # settings are in the key


def test_open_mesh_and_bad_density_are_refused():
    box = trimesh.creation.box([0.02, 0.02, 0.02])
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-2])
    with pytest.raises(ValueError, match="obj: .*not watertight"):
        objects.sim_object(_part_mesh(open_box))
    with pytest.raises(ValueError, match="density: "):
        objects.sim_object(_part_mesh(box), density=-1.0)
    with pytest.raises(ValueError, match="obj: expected a PartMesh"):
        objects.sim_object(box)
