"""Grasp execution: unit cases with known answers, determinism, bad input."""

import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("mujoco")

import trimesh  # noqa: E402

from jaxgrasp import sim  # noqa: E402
from jaxgrasp.world.shapes import PartMesh  # noqa: E402


def _scene(mesh, **physics):
    obj = PartMesh(mesh, np.zeros(len(mesh.faces), np.int32), ("body",), "test")
    return sim.build_scene(sim.sim_object(obj), sim.Physics(**physics))


def _box(size):
    box = trimesh.creation.box(size)
    box.apply_translation([0, 0, size[2] / 2])
    return box


def _top(height, dy=0.0, dz=0.0):
    """A top-down grasp: approach world -z, fingers along world y, its origin at `height`."""
    pose = np.eye(4)
    pose[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]
    pose[:3, 3] = [dz, dy, height]
    return pose


@pytest.fixture(scope="module")
def box_scene():
    return _scene(_box([0.04, 0.03, 0.05]))


def test_box_held_in_the_pads_and_dropped_beside_them(box_scene):
    # Pads span +-1 cm along the gripper's z (world x here); the box spans +-2 cm in x, so an
    # offset of 3.5 cm leaves nothing between the pads.
    out = sim.execute(box_scene, [_top(0.035), _top(0.035, dz=0.035)], allowed=("body",))
    assert out.outcome.tolist() == [sim.HELD, sim.DROPPED]
    assert out.success.tolist() == [True, False]
    assert out.task_success.tolist() == [True, False]
    assert out.finger_contact[0].all() and not out.finger_contact[1].any()
    assert out.touched_parts.tolist() == [1, 0]
    assert out.force[0] == pytest.approx(2 * sim.gripper.GRIP_FORCE, rel=0.05)
    assert out.slip[0] < 0.005 and out.slip_angle[0] < np.deg2rad(5)


@pytest.mark.parametrize("density", [100.0, 8000.0])
def test_light_and_heavy_boxes_held(density):
    """6 g and 480 g: the contacts' stiffness does not depend on the object's mass."""
    box = _box([0.04, 0.03, 0.05])
    obj = PartMesh(box, np.zeros(len(box.faces), np.int32), ("body",), "test")
    scene = sim.build_scene(sim.sim_object(obj, density=density))
    assert sim.execute(scene, [_top(0.035)]).outcome.tolist() == [sim.HELD]


def test_sphere_held():
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.025)
    ball.apply_translation([0, 0, 0.025])
    out = sim.execute(_scene(ball), _top(0.03))
    assert out.outcome.tolist() == [sim.HELD]
    assert not out.task_success.any()                    # no allowed parts given


def test_wider_than_the_opening_and_into_the_table_are_collisions():
    wide = _scene(_box([0.04, 0.10, 0.05]))               # 10 cm across the fingers
    out = sim.execute(wide, [_top(0.035)])
    assert out.outcome.tolist() == [sim.COLLISION]
    assert out.penetration[0] > 0.005 and np.isnan(out.slip[0])
    assert not out.collider_table[0] and out.collider[0] in (0, 1)     # a finger in the box
    small = _scene(_box([0.04, 0.03, 0.02]))
    out = sim.execute(small, [_top(0.015), _top(0.03)])   # fingertips 1.5 cm into the table
    assert out.outcome.tolist() == [sim.COLLISION, sim.HELD]
    assert out.penetration[0] == pytest.approx(0.015, abs=1e-4)
    assert out.collider_table.tolist() == [True, False]
    assert sim.execution.GRIPPER_BOXES[out.collider[0]].startswith("finger")


def test_flung_object_is_unstable(box_scene):
    out = sim.execute(box_scene, [_top(0.035)], protocol=sim.Protocol(tug_g=400.0))
    assert out.outcome.tolist() == [sim.UNSTABLE]
    assert not out.success.any()


def _grasps():
    rng = np.random.default_rng(0)
    poses = []
    for _ in range(6):
        poses.append(_top(rng.uniform(0.025, 0.045), rng.uniform(-0.01, 0.01),
                          rng.uniform(-0.03, 0.03)))
    return np.stack(poses)


def _flat(out):
    return np.concatenate([np.asarray(getattr(out, f), np.float64).reshape(len(out.outcome), -1)
                           for f in ("outcome", "penetration", "slip", "slip_angle", "force",
                                     "finger_contact", "touched_parts", "collider")], 1)


def test_outcomes_do_not_depend_on_threads_chunks_or_process(box_scene, tmp_path):
    one = _flat(sim.execute(box_scene, _grasps(), threads=1))
    two = _flat(sim.execute(box_scene, _grasps(), threads=2, chunk=4))
    np.testing.assert_array_equal(one, two)
    # A scene reuses its MjData from call to call: a different batch in between, then the first
    # again, on the reused data and on a fresh scene, is the same.
    sim.execute(box_scene, _grasps()[::-1] @ _top(0.0), threads=2)
    np.testing.assert_array_equal(_flat(sim.execute(box_scene, _grasps(), threads=2)), one)
    fresh = _scene(_box([0.04, 0.03, 0.05]))
    np.testing.assert_array_equal(_flat(sim.execute(fresh, _grasps(), threads=1)), one)
    script = (
        "import numpy as np, sys; sys.path.insert(0, %r)\n"
        "import test_sim_execute as t\n"
        "from jaxgrasp import sim\n"
        "scene = t._scene(t._box([0.04, 0.03, 0.05]))\n"
        "np.save(%r, t._flat(sim.execute(scene, t._grasps(), threads=3)))\n"
    ) % (os.path.dirname(__file__), str(tmp_path / "out.npy"))
    subprocess.run([sys.executable, "-c", script], check=True, timeout=120)
    np.testing.assert_array_equal(one, np.load(tmp_path / "out.npy"))


def test_bad_input_names_the_argument(box_scene):
    with pytest.raises(ValueError, match="poses: grasp 1 is not a rigid transform"):
        sim.execute(box_scene, [_top(0.03), _top(0.03) * 1.1])
    nan = _top(0.03)
    nan[0, 3] = np.nan
    with pytest.raises(ValueError, match="poses: grasp 0 has a NaN"):
        sim.execute(box_scene, [nan])
    with pytest.raises(ValueError, match="widths: .*0.085"):
        sim.execute(box_scene, [_top(0.03)], widths=[0.085])
    with pytest.raises(ValueError, match="allowed: unknown part 'handle'"):
        sim.execute(box_scene, [_top(0.03)], allowed=("handle",))
    with pytest.raises(ValueError, match="threads: "):
        sim.execute(box_scene, [_top(0.03)], threads=0)
    with pytest.raises(ValueError, match="physics.friction: "):
        sim.build_scene(box_scene.sim, sim.Physics(friction=float("nan")))
    with pytest.raises(ValueError, match="sim: expected a SimObject"):
        sim.build_scene(object())


def _cube(centre, half=0.005):
    """The 8 corners [8, 3] of a cube: a convex obstacle piece."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return np.asarray(centre, float) + half * corners


def test_an_obstacle_in_a_finger_is_a_collision_and_one_far_away_changes_nothing():
    box = _box([0.04, 0.03, 0.05])
    body = sim.sim_object(PartMesh(box, np.zeros(len(box.faces), np.int32), ("body",), "test"))
    grasp = _top(0.035)                   # the open +y finger spans y in [0.04, 0.05]
    alone = sim.execute(sim.build_scene(body), [grasp])
    blocked = sim.execute(sim.build_scene(body, obstacles=[_cube([0.0, 0.045, 0.035])]), [grasp])
    far = sim.execute(sim.build_scene(body, obstacles=[_cube([0.0, 0.3, 0.05])]), [grasp])
    assert alone.outcome.tolist() == [sim.HELD]
    assert blocked.outcome.tolist() == [sim.COLLISION]
    assert blocked.collider_obstacle.tolist() == [True] and not blocked.collider_table[0]
    assert sim.execution.GRIPPER_BOXES[blocked.collider[0]] == "finger_left"
    assert blocked.penetration[0] > 0.004
    for name in ("outcome", "slip", "slip_angle", "force", "touched_parts"):
        np.testing.assert_array_equal(getattr(far, name), getattr(alone, name))
    assert not far.collider_obstacle.any()


@pytest.mark.parametrize("piece, message", [
    (np.zeros((3, 3)), r"obstacles\[0\]: expected \[V >= 4, 3\]"),
    (np.full((8, 3), np.nan), r"obstacles\[0\]: expected \[V >= 4, 3\] finite"),
    (np.zeros((8, 2)), r"obstacles\[0\]: expected \[V >= 4, 3\]"),
])
def test_bad_obstacles_are_named(box_scene, piece, message):
    with pytest.raises(ValueError, match=message):
        sim.build_scene(box_scene.sim, obstacles=[piece])


def test_placed_pieces_stand_where_the_occluder_was_placed():
    from jaxgrasp.world import scene as world_scene
    from jaxgrasp.world import shapes

    rng = np.random.default_rng(2)
    alone = world_scene.make_scene(shapes.make_object("cup", 1), rng)
    sc = world_scene.add_occluders(alone, rng, 1, ("mug",), min_height=0.2)
    placed, occ = sc.occluders[0], sc.objects[1]
    pieces = sim.placed_pieces(placed)
    verts = np.concatenate(pieces)
    # Every piece vertex lies on or in the placed mesh (a hull of its solid's points), and the
    # pieces span the mesh's bounds.
    _, dist, _ = trimesh.proximity.closest_point(occ.mesh, verts)
    inside = occ.contains(verts)
    assert (inside | (dist < 2e-3)).all()
    np.testing.assert_allclose(verts.min(0), occ.mesh.bounds[0], atol=3e-3)
    np.testing.assert_allclose(verts.max(0), occ.mesh.bounds[1], atol=3e-3)
    # In another frame: the same pieces moved by it.
    frame = np.eye(4)
    frame[:3, 3] = [0.1, -0.2, 0.0]
    moved = sim.placed_pieces(placed, frame)
    np.testing.assert_allclose(np.concatenate(moved), verts + frame[:3, 3], atol=1e-12)
