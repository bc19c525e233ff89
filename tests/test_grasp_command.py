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
