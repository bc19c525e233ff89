"""The synthetic world: catalog, shapes, rendering, grasps, scenes."""

import numpy as np
import pytest
import trimesh
from np_reference import np_fps
from scipy.spatial.transform import Rotation

from jaxgrasp import geometry
from jaxgrasp.world import camera, catalog, grasps, render, scene, shapes

SMALL = camera.Intrinsics().scaled(0.125)  # 80 x 60
EMBREE = [True, False] if render.HAS_EMBREE else [False]


def test_catalog_table_is_consistent_and_task_dependent():
    assert len(catalog.CLASSES) >= 12 and len(catalog.TASKS) >= 12
    assert "pick up" in catalog.TASKS
    for c in catalog.CLASSES:
        assert c.hypernym in catalog.HYPERNYMS
        for task, (label, parts) in c.tasks.items():
            assert task in catalog.TASKS and label in catalog.TASK1_LABELS
            assert set(parts) <= set(c.parts)
            assert bool(parts) == (label in catalog.TASK1_POSITIVE)
    # Handover grasps a different region than the class's main task.
    assert catalog.allowed_parts("knife", "handover") == ("blade",)
    assert catalog.allowed_parts("knife", "cut") == ("handle",)
    assert catalog.allowed_parts("mug", "handover") == ("body",)
    assert catalog.allowed_parts("mug", "drink") == ("handle",)
    affording = {t: sum(bool(catalog.allowed_parts(c.name, t)) for c in catalog.CLASSES)
                 for t in catalog.TASKS}
    assert sum(n >= 2 for n in affording.values()) >= 8
    assert catalog.task1_label("hammer", "drink") == "False"
    assert catalog.object_id(13, "mug") == "013_mug"


def test_world_imports_no_data_module():
    """The world and the data format share TaskGrasp's labels through `jaxgrasp.labels`; the
    data writer imports the world, so the world never imports `jaxgrasp.data` back."""
    import ast
    from pathlib import Path

    world = Path(catalog.__file__).parent
    for path in world.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [f"{node.module}.{a.name}" for a in node.names]
                     if isinstance(node, ast.ImportFrom) else [])
            assert not any(n.startswith("jaxgrasp.data") for n in names), (path.name, names)
    from jaxgrasp import labels
    from jaxgrasp.data import taskgrasp
    assert catalog.TASK1_POSITIVE is labels.TASK1_POSITIVE is taskgrasp.TASK1_POSITIVE


@pytest.mark.parametrize("name", [c.name for c in catalog.CLASSES])
def test_shapes_are_watertight_labelled_and_seeded(name):
    obj = shapes.make_object(name, 7)
    assert obj.mesh.is_watertight and obj.mesh.is_volume and obj.mesh.body_count == 1
    assert obj.face_part.shape == (len(obj.mesh.faces),)
    assert set(np.unique(obj.face_part)) == set(range(len(obj.part_names)))
    lo, hi = obj.mesh.bounds
    assert abs(lo[2]) < 1e-9 and 0.03 < (hi - lo).max() < 0.5
    assert len(obj.mesh.faces) < 8000
    again = shapes.make_object(name, 7)
    np.testing.assert_array_equal(obj.mesh.vertices, again.mesh.vertices)
    assert not np.allclose(obj.mesh.extents, shapes.make_object(name, 8).mesh.extents)


@pytest.mark.parametrize("name", ["kettle", "mug", "bottle", "brush"])
def test_union_is_the_outer_surface_of_the_solids_and_keeps_their_labels(name):
    # Independent of manifold3d's provenance: each face of the union lies on a solid's surface,
    # outside every other solid, and carries the label of the solid face nearest to it; the volume
    # is at most the solids' sum and at least their largest.
    comps, labels = shapes.solids(name, 4)
    mesh, part = shapes.union(comps, labels)
    centres = mesh.triangles_center
    dist = np.stack([trimesh.proximity.closest_point(c, centres)[1] for c in comps])
    owner = np.argmin(dist, axis=0)
    assert dist.min(0).max() < 1e-6
    probe = centres + 1e-4 * mesh.face_normals
    hidden = np.any([c.contains(probe) for c in comps], axis=0)
    assert hidden.mean() < 0.005  # only slivers along the seams, where the probe crosses it
    expected = np.empty(len(centres), np.int32)
    for i, c in enumerate(comps):
        on = owner == i
        expected[on] = labels[i][trimesh.proximity.closest_point(c, centres[on])[2]]
    # A face on the seam of two labelled faces of one solid may go either way.
    assert (expected == part).mean() > 0.995
    volumes = [c.volume for c in comps]
    assert max(volumes) - 1e-9 <= mesh.volume <= sum(volumes) + 1e-9


def test_look_at_is_opencv():
    for eye in ([0.5, 0.2, 0.4], [0.0, 0.0, 0.6]):
        pose = camera.look_at_pose(eye, [0, 0, 0])
        r = pose[:3, :3]
        # float32 rotation (one JAX implementation, jaxgrasp.geometry, shared with the planner)
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-6)
        assert np.isclose(np.linalg.det(r), 1.0)
        np.testing.assert_allclose(r[:, 2], -np.asarray(eye) / np.linalg.norm(eye), atol=1e-6)
        assert r[2, 1] <= 1e-7  # camera y (down) never points up


@pytest.mark.parametrize("use_embree", EMBREE)
def test_depth_matches_ray_plane(use_embree):
    # A box's top face and the analytic table: both are planes.
    eye = np.array([0.3, -0.2, 0.5])
    pose = camera.look_at_pose(eye, [0, 0, 0])
    top = 0.05
    box = trimesh.creation.box([0.2, 0.2, 2 * top])
    img = render.render_depth(box, pose, SMALL, table_z=0.0, use_embree=use_embree)
    dirs = camera.pixel_directions(SMALL) @ pose[:3, :3].T
    z_hit = np.where(img.object_index.ravel() == 0, top, 0.0)
    t = (z_hit - eye[2]) / dirs[:, 2]
    hit_pts = eye + t[:, None] * dirs
    on_top = (img.object_index.ravel() == 0) & (np.abs(hit_pts[:, :2]) < 0.099).all(1)
    on_table = img.object_index.ravel() == render.TABLE
    assert on_top.sum() > 50 and on_table.sum() > 50
    depth = img.depth.ravel()
    np.testing.assert_allclose(depth[on_top], t[on_top], atol=2e-5)
    np.testing.assert_allclose(depth[on_table], t[on_table], atol=2e-5)
    pts, flat = camera.backproject(img.depth, SMALL, pose)
    np.testing.assert_allclose(pts[on_table[flat], 2], 0.0, atol=2e-5)


@pytest.mark.parametrize("use_embree", EMBREE)
def test_depth_matches_ray_sphere(use_embree):
    radius, centre = 0.1, np.array([0.0, 0.0, 0.1])
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=radius).apply_translation(centre)
    eye = np.array([0.0, -0.45, 0.35])
    pose = camera.look_at_pose(eye, centre)
    img = render.render_depth(sphere, pose, SMALL, use_embree=use_embree)
    d = camera.pixel_directions(SMALL) @ pose[:3, :3].T  # camera z = 1: t is the depth
    oc = eye - centre
    a, b, c = np.sum(d * d, 1), 2 * d @ oc, oc @ oc - radius ** 2
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    normal = (eye + t[:, None] * d - centre) / radius
    facing = -np.sum(normal * d, 1) / np.sqrt(a) > 0.3  # away from grazing silhouettes
    hit = disc > 0
    assert ((img.depth.ravel() > 0) == hit)[facing | ~hit].all()
    sel = hit & facing
    assert sel.sum() > 200
    np.testing.assert_allclose(img.depth.ravel()[sel], t[sel], atol=3e-4)


def test_depth_noise_is_smooth_and_keeps_holes():
    depth = np.zeros((60, 80))
    depth[10:50, 10:70] = 0.6
    noisy = render.apply_depth_noise(depth, np.random.default_rng(0))
    assert (noisy[depth == 0] == 0).all()
    assert 0 < np.abs(noisy - depth)[depth > 0].mean() < 0.06


@pytest.fixture(scope="module")
def mug_grasps():
    obj = shapes.make_object("mug", 3)
    return obj, grasps.sample_grasps(obj, 25, np.random.default_rng(0), candidates=600)


def test_mesh_grasps_are_antipodal_and_collision_free(mug_grasps):
    obj, gs = mug_grasps
    assert len(gs) == 25
    assert (gs.widths <= grasps.MAX_OPENING + 1e-6).all()
    dist, tri = trimesh.proximity.closest_point(obj.mesh, gs.contacts.reshape(-1, 3))[1:]
    assert dist.max() < 1e-4
    normals = obj.mesh.face_normals[tri].reshape(-1, 2, 3)
    assert grasps.friction_cone_ok(gs.contacts.astype(np.float64), normals).all()
    assert not grasps.mesh_collisions(obj, gs.poses.astype(np.float64), gs.widths).any()
    # Independent check: dense points along every probe segment are outside the solid.
    poses = gs.poses.astype(np.float64)
    segs = (np.einsum("gij,gsej->gsei", poses[:, :3, :3], grasps.probe_segments(gs.widths))
            + poses[:, None, None, :3, 3])
    t = np.linspace(0, 1, 25)[:, None]
    pts = segs[:, :, None, 0] + t * (segs[:, :, None, 1] - segs[:, :, None, 0])
    assert not obj.contains(pts.reshape(-1, 3)).any()
    assert (segs[..., 2] >= 0).all()
    # The grasp centre is the pose origin, midway between the contacts along y.
    local = np.einsum("gji,gkj->gki", gs.poses[:, :3, :3], gs.contacts - gs.poses[:, None, :3, 3])
    np.testing.assert_allclose(local[:, 0, 1], gs.widths / 2, atol=1e-5)
    np.testing.assert_allclose(local[:, 1, 1], -gs.widths / 2, atol=1e-5)


def test_labels_follow_part_table(mug_grasps):
    obj, gs = mug_grasps
    cparts = obj.nearest_part(gs.contacts.reshape(-1, 3)).reshape(-1, 2)
    np.testing.assert_array_equal(cparts, gs.contact_parts)
    for task in catalog.TASKS:
        allowed = catalog.allowed_parts("mug", task)
        labels = grasps.task_labels(gs, obj.part_names, allowed)
        ids = [obj.part_names.index(p) for p in allowed]
        for y, c, m in zip(labels, gs.contact_parts, gs.centre_parts):
            on = np.isin([*c, m], ids)
            assert y == (1 if on.all() else 0 if on.any() else -1)
        if not allowed:
            assert (labels == -1).all()
    drink = grasps.task_labels(gs, obj.part_names, catalog.allowed_parts("mug", "drink"))
    handover = grasps.task_labels(gs, obj.part_names, catalog.allowed_parts("mug", "handover"))
    assert (drink == 1).any() and (handover == 1).any()
    assert not ((drink == 1) & (handover == 1)).any()


def test_scene_views_fusion_and_visibility():
    obj = shapes.make_object("mug", 1)
    sc = scene.make_scene(obj, np.random.default_rng(0), num_occluders=2)
    assert len(sc.objects) == 3
    poses = scene.candidate_poses(sc, 12)
    views = [scene.observe(sc, p, SMALL.scaled(4.0)) for p in poses[:4]]
    v = views[0]
    assert set(np.unique(v.object_index)) <= {render.TABLE, 0, 1, 2}
    assert ((v.part >= 0) == (v.object_index >= 0)).all()
    cloud = scene.fuse(views, voxel=0.004)
    assert render.TABLE not in cloud.object_index
    assert len(cloud.points) < sum(len(x.points) for x in views)
    cells = np.floor(cloud.points / 0.004)
    assert len(np.unique(cells, axis=0)) >= 0.9 * len(cells)
    # Target points carry the parts of the mesh surface they lie on.
    tgt = cloud.target()
    agree = sc.target.nearest_part(tgt.points) == tgt.part
    assert agree.mean() > 0.95
    region = scene.task_region_points(sc, "drink", count=200)
    big = SMALL.scaled(4.0)
    for pose in poses[::6]:
        seen = scene.visible_mask(sc, pose, region, big)
        assert scene.visible_fraction(sc, pose, region, big) == pytest.approx(seen.mean())
        one_by_one = [scene.visible_fraction(sc, pose, p[None], big) for p in region[:20]]
        np.testing.assert_array_equal(seen[:20], np.array(one_by_one) > 0)


def test_cloud_grasps_get_mesh_labels():
    obj = scene.place(shapes.make_object("hammer", 2), 0.3)
    sc = scene.Scene((obj,))
    poses = scene.candidate_poses(sc, 6)
    cloud = scene.fuse([scene.observe(sc, p, SMALL.scaled(4.0)) for p in poses]).target()
    gs = grasps.sample_grasps_on_cloud(cloud.points, cloud.viewpoints, 10, np.random.default_rng(0),
                                       obj=obj, candidates=800)
    assert len(gs) == 10 and (gs.widths <= grasps.MAX_OPENING).all()
    # Contacts are cloud points; parts come from the mesh.
    d = np.min(np.linalg.norm(gs.contacts.reshape(-1, 1, 3) - cloud.points[None], axis=-1), 1)
    assert d.max() < 1e-6
    assert (gs.contact_parts >= 0).all()
    labels = grasps.task_labels(gs, obj.part_names, ("handle",))
    assert set(labels.tolist()) <= {1, 0, -1}


@pytest.mark.parametrize("n, start", [(37, 0), (100, 17), (129, 128)])
def test_spread_is_fps_from_start(n, start):
    # Against the NumPy reference (which starts at index 0): move `start` to the front; random
    # points have no distance ties, so the reordering changes nothing else.
    pts = np.random.default_rng(n).normal(size=(n, 3)).astype(np.float32)
    order = np.r_[start, np.delete(np.arange(n), start)]
    expected = order[np_fps(pts[order], 12, np.ones(n, bool))]
    np.testing.assert_array_equal(grasps.spread(pts, 12, start), expected)


def test_band_directions_are_fps_over_the_band_and_shared_with_the_planner():
    import planner

    lo, hi = 20.0, 70.0
    got = np.asarray(geometry.band_directions(16, lo, hi, 600))
    # Independent: the golden-angle spiral by hand, the band by elevation, FPS in NumPy.
    i = np.arange(600) + 0.5
    z = 1 - 2 * i / 600
    phi = np.pi * (3 - np.sqrt(5)) * i
    sphere = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
    elevation = np.arcsin(sphere[:, 2])
    band = sphere[(elevation >= np.radians(lo)) & (elevation <= np.radians(hi))].astype(np.float32)
    np.testing.assert_allclose(got, band[np_fps(band, 16, np.ones(len(band), bool))], atol=1e-6)
    eyes = scene.candidate_eyes(np.array([0.1, 0.2, 0.3]), 16, 0.5, (lo, hi), dense=600)
    np.testing.assert_allclose(eyes, [0.1, 0.2, 0.3] + 0.5 * got, atol=1e-6)
    views = np.asarray(planner.candidate_views(16, 0.5, lo, hi, density=600 // 16))
    dense = np.asarray(geometry.band_directions(16, lo, hi, 16 * (600 // 16)))
    np.testing.assert_allclose(views, 0.5 * dense, atol=1e-6)
    with pytest.raises(ValueError, match="holds only"):
        geometry.band_directions(16, lo, lo + 1e-3, 600)


def test_planner_field_of_view_uses_the_intrinsics_principal_point():
    import planner

    intr = camera.Intrinsics(64, 48, 50.0, 55.0, 20.3, 30.7)   # principal point off centre
    eye, target = np.array([0.4, -0.3, 0.5]), np.zeros(3)
    pose = camera.look_at_pose(eye, target)
    pts = np.random.default_rng(5).uniform(-0.6, 0.6, (4000, 3))
    uv, z = camera.project(pts, intr, pose)
    expected = (z > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] < intr.width - 0.5) \
        & (uv[:, 1] >= -0.5) & (uv[:, 1] < intr.height - 0.5)
    got = np.asarray(planner.candidates.in_field_of_view(
        pose[:3, :3].astype(np.float32), eye.astype(np.float32), pts.astype(np.float32),
        intrinsics=intr))
    assert 0.05 < expected.mean() < 0.95
    # Points within float32 rounding of the image border may go either way.
    near_border = np.min(np.abs(np.c_[uv + 0.5, uv - [intr.width - 0.5, intr.height - 0.5]]),
                         1) < 1e-3
    assert (got == expected)[~near_border].all()


def test_foreign_shapes_are_watertight_labelled_and_outside_the_generator():
    """The generalisation probe's objects (experiments/foreign_shapes.py): valid part-labelled
    solids, with proportions the world's generator never draws (a mug wider than any generated)."""
    from experiments.foreign_shapes import FOREIGN, make_foreign
    for name in FOREIGN:
        obj = make_foreign(name, np.random.default_rng(0))
        assert obj.mesh.is_watertight and obj.mesh.is_volume and obj.mesh.body_count == 1, name
        assert set(np.unique(obj.face_part)) == set(range(len(obj.part_names))), name
        lo, hi = obj.mesh.bounds
        assert abs(lo[2]) < 1e-9 and abs(lo[0] + hi[0]) < 1e-9 and abs(lo[1] + hi[1]) < 1e-9, name
    body = lambda o: np.ptp(o.mesh.triangles[o.face_part == 0][..., 1])   # diameter, across handle
    generated = max(body(shapes.make_object("mug", s)) for s in range(4))
    assert body(make_foreign("mug", np.random.default_rng(1))) > generated
    with pytest.raises(ValueError, match="class_name"):
        make_foreign("kettle", np.random.default_rng(0))


@pytest.mark.parametrize("name", ["mug", "kettle", "spoon"])
def test_mesh_collisions_inside_by_face_orientation_is_inside_by_parity(name):
    """On a closed mesh a probe segment starts inside where its first hit is a back face; that
    rule gives the collisions of the parity rule (`PartMesh.contains`) on random grasps about
    the surface (most of them in collision)."""
    obj = shapes.make_object(name, 2)
    rng = np.random.default_rng(11)
    points = obj.sample_surface(600, rng)[0]
    poses = np.tile(np.eye(4), (600, 1, 1))
    poses[:, :3, :3] = Rotation.random(600, random_state=3).as_matrix()
    poses[:, :3, 3] = points + rng.normal(0.0, 0.02, (600, 3))
    widths = rng.uniform(0.005, grasps.MAX_OPENING, 600)
    segs = (np.einsum("gij,gsej->gsei", poses[:, :3, :3], grasps.probe_segments(widths))
            + poses[:, None, None, :3, 3])
    start, vec = segs[:, :, 0].reshape(-1, 3), (segs[:, :, 1] - segs[:, :, 0]).reshape(-1, 3)
    length = np.linalg.norm(vec, axis=-1)
    hit_t = render.first_hits(obj.mesh, start, vec / length[:, None])[0]
    parity = ((hit_t < length) | obj.contains(start)).reshape(600, -1).any(1)
    got = grasps.mesh_collisions(obj, poses, widths, table_z=None)
    assert 0.2 < parity.mean() < 0.97
    np.testing.assert_array_equal(got, parity)
    # An open mesh (one face removed) is asked by parity.
    open_mesh = obj.mesh.copy()
    open_mesh.update_faces(np.arange(1, len(open_mesh.faces)))
    holed = shapes.PartMesh(open_mesh, obj.face_part[1:], obj.part_names, obj.class_name)
    assert not open_mesh.is_watertight
    hit_t = render.first_hits(open_mesh, start, vec / length[:, None])[0]
    parity = ((hit_t < length) | holed.contains(start)).reshape(600, -1).any(1)
    np.testing.assert_array_equal(grasps.mesh_collisions(holed, poses, widths, None), parity)
