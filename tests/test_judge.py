"""The mesh judge (`jaxgrasp.world.judge`) against a brute-force definition on analytic boxes and
spheres, on adversarial cases, and against today's mesh pool."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from jaxgrasp.world import catalog, grasps, proposals, render, shapes
from jaxgrasp.world.judge import PAD_X, judge_grasps, judge_task_labels, task_labels_judged

COS = np.cos(np.arctan(grasps.FRICTION))
TRACERS = [None] + ([False] if render.HAS_EMBREE else [])


def two_part_box(extents, centre=(0.0, 0.0, 0.0)) -> shapes.PartMesh:
    """A box split at x = centre x into parts 'left' (x < centre) and 'right' (the union's faces
    keep the label of the half they come from)."""
    ex, ey, ez = extents
    halves = [trimesh.creation.box([ex / 2, ey, ez]).apply_translation([s * ex / 4, 0, 0])
              for s in (-1, 1)]
    mesh, face_part = shapes.union(halves, [np.zeros(12, np.int32), np.ones(12, np.int32)])
    mesh.apply_translation(centre)
    return shapes.PartMesh(mesh, face_part, ("left", "right"), "box")


def frame(rotation, origin) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, origin
    return pose


# ---------------------------------------------------------------------------------------------
# Brute force: the definition evaluated on an analytic axis-aligned box.


def brute_force_box(lo, hi, poses, widths, table_z=None):
    """(collision, antipodal) [G] by analytic geometry of the box [lo, hi] (world frame), and the
    smallest |margin| of each grasp to a decision boundary (where sampling may decide it)."""
    g = len(poses)
    rot, trans = poses[:, :3, :3], poses[:, :3, 3]
    # Collision: points every 0.25 mm along the probe segments, inside the open box or below z.
    segs = grasps.probe_segments(widths)
    s = np.linspace(0, 1, 401)
    pts = segs[:, :, :1] + s[None, None, :, None] * (segs[:, :, 1:] - segs[:, :, :1])
    pts = np.einsum("gij,gspj->gspi", rot, pts) + trans[:, None, None]
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    depth = (half - np.abs(pts - centre)).min(-1).max((1, 2))  # deepest probe point, > 0 inside
    collision = depth > 0
    margin = np.abs(depth)
    if table_z is not None:
        collision |= (pts[..., 2] < table_z).any((1, 2))
    # Closing lines: slab intersection of each finger's ray with the box. A line's ambiguity is
    # how near one of its quantities lies to the threshold that decides it.
    start = widths / 2 + grasps.FINGER_CLEARANCE
    antipodal = np.zeros(g, bool)
    for i in range(g):
        ok, amb = [], []
        for x in PAD_X:
            con, nrm, near_edge = [], [], np.inf
            for side in (1.0, -1.0):
                o = rot[i] @ [x, side * start[i], 0.0] + trans[i]
                d = -side * rot[i][:, 1]
                with np.errstate(divide="ignore", invalid="ignore"):
                    t1, t2 = (lo - o) / d, (hi - o) / d
                near = np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2))
                far = np.where(np.isnan(t1), np.inf, np.maximum(t1, t2))
                t_in, axis, t_out = near.max(), near.argmax(), far.min()
                near_edge = min(near_edge, abs(t_in - t_out), abs(t_in), abs(t_in - 2 * start[i]))
                if not (0 <= t_in <= 2 * start[i] and t_in < t_out):
                    break
                n = np.zeros(3)
                n[axis] = -np.sign(d[axis])
                con.append(o + t_in * d)
                nrm.append(n)
            if len(con) < 2:
                ok.append(False)
                amb.append(near_edge)
                continue
            a = con[1] - con[0]
            a /= np.linalg.norm(a)
            c0, c1 = -nrm[0] @ a, nrm[1] @ a
            ok.append(bool(c0 >= COS and c1 >= COS))
            amb.append(min(near_edge, abs(c0 - COS), abs(c1 - COS)))
        ok, amb = np.array(ok), np.array(amb)
        antipodal[i] = ok.any()
        # The verdict could flip only if every antipodal line is ambiguous (or, with none, any).
        margin[i] = min(margin[i], amb[ok].max() if ok.any() else amb.min())
    return collision, antipodal, margin


def random_grasps(rng, n, lo, hi):
    """Poses around the box, half of them with the closing axis near a box axis (to reach valid
    grasps often), and widths over the whole opening."""
    rot = Rotation.random(n, random_state=rng.integers(1 << 31)).as_matrix()
    aligned = Rotation.from_rotvec(rng.normal(0, 0.2, (n // 2, 3))).as_matrix()
    perms = np.stack([np.eye(3)[list(p)] * np.array([1, 1, np.linalg.det(np.eye(3)[list(p)])])
                      for p in rng.permutation([[0, 1, 2], [1, 2, 0], [2, 0, 1]])])
    rot[: n // 2] = aligned @ perms[rng.integers(0, 3, n // 2)]
    # The box centre at gripper (x, y, z) between the fingers, toward the fingertips.
    local = rng.uniform([0.0, -0.01, -0.01], [0.04, 0.01, 0.01], (n, 3))
    origin = (lo + hi) / 2 - np.einsum("gij,gj->gi", rot, local)
    poses = np.stack([frame(r, o) for r, o in zip(rot, origin)])
    return poses, rng.uniform(0.005, grasps.MAX_OPENING, n)


@pytest.mark.parametrize("use_embree", TRACERS)
def test_judge_matches_brute_force_on_random_box_grasps(use_embree):
    obj = two_part_box((0.03, 0.05, 0.04), (0.0, 0.0, 0.03))
    lo, hi = obj.mesh.bounds
    poses, widths = random_grasps(np.random.default_rng(0), 400, lo, hi)
    j = judge_grasps(obj, poses, widths, table_z=None, use_embree=use_embree)
    collision, antipodal, margin = brute_force_box(lo, hi, poses, widths)
    # Away from every decision boundary (a line clipping a corner, a normal at the cone's edge)
    # the verdicts must agree; next to one, a float's rounding may decide, and nearly all agree.
    clear = margin > 1e-4
    assert clear.mean() > 0.7
    assert (j.valid == (~collision & antipodal)).mean() > 0.98
    assert (j.collision == collision)[clear].all()
    assert (j.antipodal == antipodal)[clear].all()
    valid = ~collision & antipodal
    assert (j.valid == valid)[clear].all() and 0.05 < valid.mean() < 0.95
    # Contacts of valid grasps lie on the box's surface, on the part of their side of x = 0.
    con = j.contacts[j.valid].reshape(-1, 3).astype(np.float64)
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    np.testing.assert_allclose((half - np.abs(con - centre)).min(-1), 0.0, atol=1e-5)
    side = np.abs(con[:, 0]) > 1e-5
    assert (j.contact_parts[j.valid].reshape(-1)[side] == (con[side, 0] > 0)).all()
    assert (j.centre_parts == obj.nearest_part(poses[:, :3, 3])).all()


def test_a_sphere_grazed_by_the_pads_is_not_antipodal():
    """Pads at z = 0 on a sphere centred at gripper z = zc meet normals tilted by asin(zc / r)
    from the closing axis on the best line (x = 0): inside the 21.8 degree cone at 10 degrees,
    outside it at 35, at the tangent (grazing) line, and no contact just above it."""
    r = 0.02
    obj = shapes.PartMesh(trimesh.creation.icosphere(4, r), np.zeros(5120, np.int32),
                          ("ball",), "ball")
    zc = r * np.array([np.sin(np.radians(10)), np.sin(np.radians(35)), 1 - 1e-6, 1 + 1e-3])
    poses = np.stack([frame(np.eye(3), [0, 0, -z]) for z in zc])
    j = judge_grasps(obj, poses, np.full(4, 0.05), table_z=None)
    assert (~j.collision).all()
    assert j.closes.tolist() == [True, True, j.closes[2], False]
    assert j.valid.tolist() == [True, False, False, False]
    assert np.isnan(j.contacts[3]).all() and (j.contact_parts[3] == -1).all()
    np.testing.assert_allclose(np.linalg.norm(j.contacts[0], axis=-1), r, atol=1e-4)


def test_fingertips_grazing_a_box_face():
    """A box in front of the gripper, its near face at x = 0.03 -+ 0.1 mm: the fingertip line
    x = 0.03 touches it (a valid fingertip grasp) or nothing does."""
    ext = np.array([0.04, 0.03, 0.04])
    poses = np.eye(4)[None]
    result = []
    for gap in (-1e-4, 1e-4):
        obj = two_part_box(ext, (0.03 + gap + ext[0] / 2, 0.0, 0.0))
        result.append(judge_grasps(obj, poses, [0.04], table_z=None))
    touch, miss = result
    assert touch.valid[0] and touch.closes[0] and not touch.collision[0]
    np.testing.assert_allclose(touch.contacts[0], [[0.03, 0.015, 0], [0.03, -0.015, 0]], atol=1e-6)
    assert not miss.closes[0] and not miss.valid[0] and not miss.collision[0]


@pytest.mark.parametrize("use_embree", TRACERS)
def test_ties_through_an_edge_and_a_vertex(use_embree):
    """Closing rays through a face diagonal (the box's two triangles tie), an edge (two faces at
    45 degrees) and a vertex: deterministic, the same by either tracer, right contacts."""
    box = trimesh.creation.box([0.04, 0.03, 0.04])
    obj = shapes.PartMesh(box, np.zeros(12, np.int32), ("box",), "box")
    # Through the face diagonals (they cross z = 0 at x = 0, a closing line): valid.
    j = judge_grasps(obj, np.eye(4)[None], [0.04], table_z=None, use_embree=use_embree)
    assert j.valid[0]
    np.testing.assert_allclose(j.contacts[0], [[0, 0.015, 0], [0, -0.015, 0]], atol=1e-6)
    # Box turned 45 degrees about z: the fingers meet vertical edges; the faces' normals lie 45
    # degrees off the closing axis, whichever of them the tracer reports.
    edge = frame(Rotation.from_euler("z", 45, degrees=True).as_matrix(), [0, 0, 0])
    # Then tilted so that a vertex faces each finger.
    vertex = frame(Rotation.from_euler("zx", [45, np.degrees(np.arctan(1 / np.sqrt(2)))],
                                       degrees=True).as_matrix(), [0, 0, 0])
    cube = shapes.PartMesh(trimesh.creation.box([0.03] * 3), np.zeros(12, np.int32), ("c",), "c")
    j = judge_grasps(cube, np.stack([np.linalg.inv(edge), np.linalg.inv(vertex)]), [0.08, 0.08],
                     table_z=None, use_embree=use_embree)
    assert j.closes.all() and not j.antipodal.any() and not j.valid.any()


def test_palm_inside_the_table_collides():
    obj = two_part_box((0.03, 0.03, 0.05), (0, 0, 0.025))
    down = frame(Rotation.from_euler("y", 90, degrees=True).as_matrix(), [0, 0, 0.04])  # +x = -z
    up = frame(Rotation.from_euler("y", -90, degrees=True).as_matrix(), [0, 0, 0.02])   # palm below
    j = judge_grasps(obj, np.stack([down, up]), [0.035, 0.035])
    assert j.valid.tolist() == [True, False] and j.collision.tolist() == [False, True]
    assert judge_grasps(obj, up[None], [0.035], table_z=None).valid[0]


def test_fingers_straddling_two_parts_are_unclear():
    obj = two_part_box((0.04, 0.03, 0.04), (0, 0, 0.03))
    across = frame(Rotation.from_euler("z", -90, degrees=True).as_matrix(), [0, 0, 0.03])  # y = +x
    # Top-down (+x = -z) at x = 0.01: every closing line on the right half.
    within = frame(Rotation.from_euler("y", 90, degrees=True).as_matrix(), [0.01, 0, 0.05])
    j = judge_grasps(obj, np.stack([across, within]), [0.045, 0.035])
    assert j.valid.all()
    assert j.contact_parts.tolist() == [[1, 0], [1, 1]]
    labels = {a: task_labels_judged(j, obj.part_names, a).tolist()
              for a in [("left",), ("right",), ("left", "right"), ()]}
    assert labels[("left",)][0] == 0 and labels[("right",)][0] == 0
    assert labels[("left", "right")] == [1, 1] and labels[()] == [-1, -1]
    assert labels[("right",)][1] == 1 and labels[("left",)][1] == -1


def test_an_object_wider_than_the_opening_neither_closes_nor_fits():
    obj = two_part_box((0.04, 0.06, 0.04), (0, 0, 0.03))
    pose = frame(np.eye(3), [0, 0, 0.03])[None]
    j = judge_grasps(obj, pose, [0.04])
    assert j.collision[0] and not j.closes[0] and not j.valid[0]
    assert task_labels_judged(j, obj.part_names, ("left",)).tolist() == [-1]
    assert judge_grasps(obj, pose, [0.065]).valid[0]


def test_bad_input_names_the_argument():
    obj = two_part_box((0.03, 0.03, 0.03))
    pose = np.eye(4)[None]
    assert judge_grasps(obj, pose, [grasps.MAX_OPENING + 5e-7]).closes.shape == (1,)
    for widths in ([grasps.MAX_OPENING + 1e-4], [0.0], [-0.01], [np.nan], [0.02, 0.02]):
        with pytest.raises(ValueError, match="widths"):
            judge_grasps(obj, pose, widths)
    scaled, flipped, sheared = (np.diag([2.0, 1, 1, 1]), np.diag([1.0, 1, -1, 1]),
                                np.eye(4) + np.eye(4, k=1) * 0.1)
    slightly = np.eye(4) + np.eye(4, k=1) * 2e-3            # 2e-3 off orthonormal: refused
    bad_poses = (scaled[None], flipped[None], sheared[None], slightly[None], np.eye(4),
                 np.full((1, 4, 4), np.nan))
    for poses in bad_poses:
        with pytest.raises(ValueError, match="poses"):
            judge_grasps(obj, poses, [0.02])
    # A float32 rotation 1.3e-4 off orthonormal (a network's near-parallel heads) is judged.
    near = np.eye(4)
    near[:3, :3] += np.array([[0, 1.3e-4, 0], [0, 0, 0], [0, 0, 0]])
    assert judge_grasps(obj, near[None], [0.02]).closes.shape == (1,)
    empty = judge_grasps(obj, np.zeros((0, 4, 4)), np.zeros(0))
    assert len(empty) == 0 and empty.contacts.shape == (0, 2, 3)


# ---------------------------------------------------------------------------------------------
# Today's mesh pool.


def test_the_pool_agrees_with_the_judge():
    """Every pool grasp, judged at its own width (the contact distance: the opening its collision
    check used, and what a network learns to predict), is valid, and its parts and labels agree.

    Where they disagree (a few in a thousand): the pool's contact line lies at a depth s between
    two of the judge's lines 1 mm apart and a thin or curved part is antipodal only on it; or the
    judge reports the middle antipodal line, whose contact is on another part than the pool's near
    a part boundary (a label of 1 or -1 becomes 0 or back)."""
    valid, parts, labels = [], [], []
    for name, seed in [("mug", 3), ("bottle", 2), ("screwdriver", 2)]:
        obj = shapes.make_object(name, seed)
        pool = proposals.make_pool(obj, np.random.default_rng(seed), contacts=800)
        j = judge_grasps(obj, pool.poses, pool.widths)
        valid.append(j.valid)
        parts.append((j.contact_parts == pool.contact_parts).all(1)
                     & (j.centre_parts == pool.centre_parts))
        for task in catalog.TASKS:
            allowed = catalog.allowed_parts(name, task)
            if allowed:
                labels.append(grasps.task_labels(pool, obj.part_names, allowed)
                              == task_labels_judged(j, obj.part_names, allowed))
        print(f"{name}: {len(pool)} pool grasps, {int((~j.valid).sum())} invalid, "
              f"{int((~parts[-1]).sum())} with other parts")
    valid, parts, labels = map(np.concatenate, (valid, parts, labels))
    print(f"valid {valid.mean():.4f}, parts agree {parts.mean():.4f}, labels {labels.mean():.4f}")
    assert len(valid) > 500
    assert valid.mean() >= 0.99 and parts.mean() >= 0.99 and labels.mean() >= 0.99


def test_task_labels_alone_are_the_full_verdicts():
    """`judge_task_labels` (collision first, lines and centre parts only where they matter) gives
    the full verdict's labels and validity: pool grasps (valid), jittered ones (colliding, not
    closing, on other parts), every class task, and no grasps at all."""
    obj = shapes.make_object("mug", 3)
    rng = np.random.default_rng(7)
    pool = proposals.make_pool(obj, rng, contacts=300)
    poses = np.concatenate([pool.poses, pool.poses]).astype(np.float64)
    poses[len(pool):, :3, 3] += rng.normal(0.0, 0.01, (len(pool), 3))
    widths = np.concatenate([pool.widths, rng.uniform(0.01, grasps.MAX_OPENING, len(pool))])
    j = judge_grasps(obj, poses, widths)
    assert 0.1 < j.valid.mean() < 0.9 and j.collision.any() and (~j.collision & ~j.closes).any()
    for task in catalog.TASKS:
        allowed = catalog.allowed_parts("mug", task)
        labels, valid = judge_task_labels(obj, poses, widths, allowed)
        np.testing.assert_array_equal(valid, j.valid)
        np.testing.assert_array_equal(labels, task_labels_judged(j, obj.part_names, allowed))
    labels, valid = judge_task_labels(obj, np.zeros((0, 4, 4)), np.zeros(0), ("body",))
    assert labels.shape == valid.shape == (0,)
    with pytest.raises(ValueError, match="widths"):
        judge_task_labels(obj, poses[:1], [0.5], ("body",))
