"""Point cloud -> task grasps: `planner.grasps_for_task` against its parts called one by one,
and `jaxgrasp grasp` on every file format and every bad input (a tiny random proposal model, the
shipped GCNGrasp-v2)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp import cli
from jaxgrasp.models import load_model, score_grasps
from jaxgrasp.models.proposer import ProposalNet, proposal_tiny_config
from jaxgrasp.models.proposing import load_proposal_model, propose_grasps, save_proposal_model
from planner.config import PlannerConfig
from planner.task_grasps import grasps_for_task


def box_cloud(n=600, seed=0):
    """Points on the faces of a 6 x 4 x 10 cm box standing on z = 0 (metres)."""
    rng = np.random.default_rng(seed)
    half = np.array([0.03, 0.02, 0.05])
    pts = rng.uniform(-1, 1, (n, 3)) * half
    axis = rng.integers(0, 3, n)
    pts[np.arange(n), axis] = np.sign(rng.normal(size=n)) * half[axis]
    return (pts + [0.0, 0.0, 0.05]).astype(np.float32)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    config = proposal_tiny_config()
    net = ProposalNet(config)
    n = config.num_points
    # Eager, as train/proposal_train.py initialises this model: the ops it compiles one by one
    # are cached for the proposal training tests that follow.
    variables = net.init(jax.random.PRNGKey(1), jnp.zeros((1, n, 3)), jnp.ones((1, n), bool))
    folder = save_proposal_model(tmp_path_factory.mktemp("models") / "proposals", config, variables)
    model, model_vars, _, graph = load_model()
    return folder, load_proposal_model(folder)[:2], (model, model_vars, graph)


def test_grasps_for_task_ranks_the_proposals_by_the_task_model(models):
    _, proposal, grasp = models
    cloud = box_cloud()
    result = grasps_for_task(cloud, "mug", "drink", top=5, count=16, seed=2,
                             proposal_model=proposal, grasp_model=grasp)
    props = propose_grasps(*proposal, cloud, count=16, key=jax.random.PRNGKey(2))
    poses = np.asarray(props.poses)[np.asarray(props.mask)]
    centre = cloud.mean(0)
    shifted = poses.copy()
    shifted[:, :3, 3] -= centre
    logits = np.asarray(score_grasps(*grasp[:2], grasp[2], [cloud - centre], [shifted], "mug.n.04",
                                     "drink", seed=2)[0].logits, np.float64)
    task = 1 / (1 + np.exp(-logits))
    free = np.asarray(props.scores)[np.asarray(props.mask)] > 0
    expected = np.concatenate([np.sort(task[free])[::-1], np.sort(task[~free])[::-1]])[:5]
    np.testing.assert_allclose(result.task_scores, expected, rtol=1e-5)
    assert np.all(np.diff((result.proposal_scores > 0).astype(int)) <= 0)   # ruled out: last
    for pose in result.poses:   # every returned grasp is one of the proposals
        assert np.min(np.abs(poses - pose).reshape(len(poses), -1).max(1)) < 1e-6
    assert result.next_view is None


def _write_ply(path, pts):
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(pts)}\n"
            "property float x\nproperty float y\nproperty float z\nend_header\n")
    path.write_bytes(head.encode() + pts.astype("<f4").tobytes())


def _write_pcd(path, pts):
    head = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
            f"WIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\nDATA ascii\n")
    path.write_text(head + "\n".join(" ".join(f"{v:.6f}" for v in p) for p in pts) + "\n")


def _write_depth(tmp_path):
    from PIL import Image

    depth = np.zeros((48, 64), np.uint16)
    yy, xx = np.mgrid[:48, :64]
    box = (abs(yy - 24) < 12) & (abs(xx - 32) < 16)
    depth[box] = 400 + xx[box]
    Image.fromarray(depth).save(tmp_path / "d.png")
    (tmp_path / "k.json").write_text(json.dumps({"fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5}))
    return tmp_path / "d.png", ["--intrinsics", str(tmp_path / "k.json")]


@pytest.mark.parametrize("fmt", ["npy", "npz", "ply", "pcd", "png", "json-out"])
def test_grasp_command_reads_each_format(models, tmp_path, fmt, capsys):
    folder = models[0]
    pts, extra = box_cloud(), []
    path = tmp_path / f"cloud.{fmt if fmt != 'json-out' else 'npy'}"
    if fmt in ("npy", "json-out"):
        np.save(path, pts)
    elif fmt == "npz":
        np.savez(path, points=pts)
    elif fmt == "ply":
        _write_ply(path, pts)
    elif fmt == "pcd":
        _write_pcd(path, pts)
    else:
        path, extra = _write_depth(tmp_path)
    out = tmp_path / ("g.json" if fmt == "json-out" else "g.npz")
    rc = cli.main(["grasp", "--cloud", str(path), "--class", "mug", "--task", "drink", "--top", "3",
                   "--count", "8", "--proposal-model", str(folder), "--out", str(out), *extra])
    assert rc == 0, capsys.readouterr().err
    if fmt == "json-out":
        saved = {k: np.asarray(v) for k, v in json.loads(out.read_text()).items()}
    else:
        saved = dict(np.load(out))
    assert saved["poses"].shape == (3, 4, 4)
    free = saved["proposal_scores"] > 0
    assert np.all(np.diff(free.astype(int)) <= 0)           # ruled-out proposals last
    for group in (free, ~free):
        assert np.all(np.diff(saved["task_scores"][group]) <= 0)
    assert "rank" in capsys.readouterr().out


def test_grasp_command_next_view_and_html(models, tmp_path, capsys):
    np.save(tmp_path / "c.npy", box_cloud())
    rc = cli.main(["grasp", "--cloud", str(tmp_path / "c.npy"), "--class", "mug", "--task", "drink",
                   "--count", "8", "--proposal-model", str(models[0]), "--next-view", "--views",
                   "8", "--html", str(tmp_path / "v.html"), "--out", str(tmp_path / "g.npz")])
    assert rc == 0, capsys.readouterr().err
    assert "next view: camera at" in capsys.readouterr().out
    page = (tmp_path / "v.html").read_text()
    assert "Plotly.newPlot" in page and '"view": [' in page
    saved = np.load(tmp_path / "g.npz")
    radius = PlannerConfig().view_radius
    assert np.linalg.norm(saved["next_view_position"] - box_cloud().mean(0)) == pytest.approx(
        radius, abs=1e-3)


def _bad(tmp_path, kind):
    args = ["--class", "mug", "--task", "drink"]
    if kind == "empty":
        np.save(tmp_path / "c.npy", np.zeros((0, 3), np.float32))
    elif kind == "nan":
        pts = box_cloud()
        pts[:5] = np.nan
        np.save(tmp_path / "c.npy", pts)
    elif kind == "millimetres":
        np.save(tmp_path / "c.npy", box_cloud() * 1000)
    elif kind == "sparse":
        np.save(tmp_path / "c.npy", box_cloud(20))
    else:
        np.save(tmp_path / "c.npy", box_cloud())
        if kind == "class":
            args[1] = "teapot"
        if kind == "task":
            args[3] = "juggle"
    return ["grasp", "--cloud", str(tmp_path / "c.npy"), *args]


@pytest.mark.parametrize("kind, message", [
    ("empty", "--cloud .*empty"), ("nan", "--cloud .*5 of 600 points are NaN"),
    ("millimetres", "--cloud .*millimetres"), ("sparse", "--cloud .*too sparse"),
    ("class", "--class: unknown class 'teapot'"), ("task", "--task: unknown task 'juggle'"),
])
def test_grasp_command_bad_input_names_the_argument(models, tmp_path, kind, message, capsys):
    rc = cli.main(_bad(tmp_path, kind) + ["--proposal-model", str(models[0])])
    assert rc == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    import re
    assert re.search(message, err), err


def test_grasp_command_never_writes_over_a_file_unasked(models, tmp_path, capsys):
    np.save(tmp_path / "c.npy", box_cloud())
    for name in ("g.npz", "v.html"):
        (tmp_path / name).write_bytes(b"mine")
    base = ["grasp", "--cloud", str(tmp_path / "c.npy"), "--class", "mug", "--task", "drink",
            "--count", "8", "--proposal-model", str(models[0])]
    assert cli.main(base + ["--out", str(tmp_path / "g.npz")]) == 1
    assert "--out" in capsys.readouterr().err and (tmp_path / "g.npz").read_bytes() == b"mine"
    assert cli.main(base + ["--html", str(tmp_path / "v.html")]) == 1
    assert "--html" in capsys.readouterr().err and (tmp_path / "v.html").read_bytes() == b"mine"
    assert cli.main(base + ["--out", str(tmp_path / "g.txt")]) == 1
    assert ".npz or .json" in capsys.readouterr().err
    assert cli.main(base + ["--out", str(tmp_path / "g.npz"), "--overwrite"]) == 0
    assert np.load(tmp_path / "g.npz")["poses"].shape[1:] == (4, 4)


# ---------------------------------------------------------------------------------------------
# The scene's other points (`obstacles`).


def np_obstacle_collisions(poses, points, mask):
    """The definition, in NumPy: a masked point within 3 mm of a finger, the palm or the wrist at
    the 8 cm opening, or between the fingers, rules the grasp out."""
    from jaxgrasp.models.proposing import CLOUD_CLEARANCE as c
    out = []
    for pose, pts, m in zip(poses.astype(np.float64), points.astype(np.float64), mask):
        x, y, z = ((pts - pose[:3, 3]) @ pose[:3, :3]).T
        ay, az = np.abs(y), np.abs(z)
        finger = (abs(x) <= 0.03 + c) & (az <= 0.01 + c) & (ay >= 0.04 - c) & (ay <= 0.05 + c)
        palm = (x >= -0.04 - c) & (x <= -0.03 + c) & (ay <= 0.05 + c) & (az <= 0.01 + c)
        wrist = (x >= -0.10) & (x < -0.04) & (ay <= 0.01 + c) & (az <= 0.01 + c)
        between = (abs(x) <= 0.03) & (az <= 0.01) & (ay < 0.04 - c)
        out.append(bool(((finger | palm | wrist | between) & m).any()))
    return np.array(out)


def random_poses(rng, k, spread=0.05):
    from scipy.spatial.transform import Rotation

    poses = np.tile(np.eye(4, dtype=np.float32), (k, 1, 1))
    poses[:, :3, :3] = Rotation.random(k, random_state=int(rng.integers(1 << 30))).as_matrix()
    poses[:, :3, 3] = rng.normal(0.0, spread, (k, 3))
    return poses


def test_obstacle_collisions_match_the_definition_and_the_neighbourhood_cut():
    from jaxgrasp.models.proposing import obstacle_collisions
    from planner.task_grasps import obstacle_ruled_out

    rng = np.random.default_rng(3)
    poses = random_poses(rng, 64)
    points = rng.normal(0.0, 0.06, (64, 300, 3)).astype(np.float32)
    # Points on the boxes' faces (0.5 mm inside and outside the clearance), in the grasp frames.
    faces = np.array([[0.0, 0.04 - 0.0025, 0.0], [0.0, 0.04 - 0.0035, 0.0], [0.0335, 0.045, 0.0],
                      [0.0325, 0.045, 0.0], [-0.07, 0.0, 0.0125], [-0.07, 0.0, 0.0135]])
    for k in range(0, 64, 4):
        points[k, :6] = faces @ poses[k, :3, :3].T + poses[k, :3, 3]
    mask = rng.random((64, 300)) < 0.1
    mask[:, :6] |= np.arange(64)[:, None] % 8 == 0
    mask[5] = False                                         # an empty neighbourhood
    got = np.asarray(obstacle_collisions(poses, points, mask))
    want = np_obstacle_collisions(poses, points, mask)
    np.testing.assert_array_equal(got, want)
    assert 0.2 < want.mean() < 0.9 and not got[5]
    # The cut to each grasp's points within GRIPPER_REACH changes nothing.
    scene = points[mask]
    full = np.asarray(obstacle_collisions(poses, np.broadcast_to(scene, (64,) + scene.shape),
                                          np.ones((64, len(scene)), bool)))
    np.testing.assert_array_equal(obstacle_ruled_out(poses, scene), full)
    assert not obstacle_ruled_out(poses, np.zeros((0, 3), np.float32)).any()


def test_grasps_for_task_rules_out_grasps_into_the_obstacles(models):
    """With the shipped proposal model (the tiny random one rules out nearly all it proposes)."""
    _, _, grasp = models
    proposal = load_proposal_model()[:2]
    cloud = box_cloud()
    plain = grasps_for_task(cloud, "mug", "drink", top=16, count=16, seed=2,
                            proposal_model=proposal, grasp_model=grasp)
    # Far away: nothing changes.
    far = grasps_for_task(cloud, "mug", "drink", top=16, count=16, seed=2,
                          obstacles=np.full((50, 3), 2.0, np.float32),
                          proposal_model=proposal, grasp_model=grasp)
    for a, b in zip(plain[:5], far[:5]):
        np.testing.assert_array_equal(a, b)
    # A point between the fingers of the three best free grasps, and one in a finger's box of
    # the next: those four are ruled out (proposal score 0) and move behind every free grasp.
    free = np.flatnonzero(plain.proposal_scores > 0)
    assert len(free) >= 5
    hit = plain.poses[free[:4]]
    inside = np.array([[0.0, 0.0, 0.0]] * 3 + [[0.0, 0.045, 0.0]])
    wall = np.einsum("kij,kj->ki", hit[:, :3, :3], inside) + hit[:, :3, 3]
    got = grasps_for_task(cloud, "mug", "drink", top=16, count=16, seed=2,
                          obstacles=wall.astype(np.float32),
                          proposal_model=proposal, grasp_model=grasp)
    ruled = np_obstacle_collisions(got.poses, np.broadcast_to(wall, (16, 4, 3)),
                                   np.ones((16, 4), bool))
    np.testing.assert_array_equal(got.proposal_scores[ruled], 0.0)
    assert ruled.sum() >= 4
    assert np.all(np.diff((got.proposal_scores > 0).astype(int)) <= 0)
    for pose in hit:
        k = np.argmin(np.abs(got.poses - pose).reshape(16, -1).max(1))
        assert np.abs(got.poses[k] - pose).max() < 1e-6 and got.proposal_scores[k] == 0


@pytest.mark.parametrize("bad, message", [
    (np.zeros((4, 2)), r"obstacles: expected shape \[N, 3\]|obstacles.*\[.*3\]"),
    (np.array([[0.0, 0.0, np.nan]] * 3), "obstacles: 3 of 3 points are NaN"),
    (np.array([[0.0, 0.0, 0.0], [2000.0, 0.0, 0.0]]), "obstacles: .*millimetres"),
])
def test_bad_obstacles_name_the_argument(models, bad, message):
    _, proposal, grasp = models
    with pytest.raises(ValueError, match=message):
        grasps_for_task(box_cloud(), "mug", "drink", count=8, obstacles=bad,
                        proposal_model=proposal, grasp_model=grasp)


def test_grasp_command_reads_obstacles_and_plans_around_them(models, tmp_path, capsys):
    np.save(tmp_path / "c.npy", box_cloud())
    rng = np.random.default_rng(0)
    wall = (rng.uniform(-1, 1, (400, 3)) * [0.005, 0.08, 0.08] + [0.12, 0.0, 0.08])
    np.save(tmp_path / "o.npy", wall.astype(np.float32))
    base = ["grasp", "--cloud", str(tmp_path / "c.npy"), "--class", "mug", "--task", "drink",
            "--count", "8", "--proposal-model", str(models[0]), "--next-view", "--views", "8"]
    assert cli.main(base + ["--out", str(tmp_path / "plain.npz")]) == 0
    rc = cli.main(base + ["--obstacles", str(tmp_path / "o.npy"), "--out", str(tmp_path / "o.npz")])
    assert rc == 0, capsys.readouterr().err
    assert "400 other points in the scene" in capsys.readouterr().out
    # The wall stands between the object and the +x views: their occlusion term grows.
    from planner.task_grasps import grasps_for_task as call
    _, proposal, grasp = models
    kwargs = dict(count=8, next_view=True, num_views=8, proposal_model=proposal, grasp_model=grasp)
    plain = call(box_cloud(), "mug", "drink", **kwargs).next_view
    walled = call(box_cloud(), "mug", "drink", obstacles=wall, **kwargs).next_view
    facing = plain.candidates[:, 0] > box_cloud().mean(0)[0] + 0.1
    assert facing.any()
    assert np.all(walled.losses[facing] >= plain.losses[facing] - 1e-6)
    assert np.any(walled.losses[facing] > plain.losses[facing] + 1e-3)
    np.save(tmp_path / "mm.npy", (wall * 1000).astype(np.float32))
    assert cli.main(base + ["--obstacles", str(tmp_path / "mm.npy")]) == 1
    assert "--obstacles" in capsys.readouterr().err
