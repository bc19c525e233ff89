"""The proposal network's labels and losses against NumPy brute force, its world data (the
visibility rule, damaged files rebuilt) and its training run (exact resume, export, load)."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp import gripper
from jaxgrasp.models.proposing import load_proposal_model
from train import proposal_data
from train.config import load_config
from train.proposal_losses import GraspLabels, control_distances, point_labels
from train.proposal_train import ProposalExperiment, export, train


def _labels(seed, g=12):
    rng = np.random.default_rng(seed)
    contacts = rng.normal(size=(g, 2, 3)) * 0.03
    poses = np.tile(np.eye(4), (g, 1, 1))
    for i in range(g):
        y = contacts[i, 0] - contacts[i, 1]
        y /= np.linalg.norm(y)
        x = np.cross(y, rng.normal(size=3))
        x /= np.linalg.norm(x)
        poses[i, :3, :3] = np.stack([x, y, np.cross(x, y)], 1)
        poses[i, :3, 3] = contacts[i].mean(0) - 0.02 * x
    visible = rng.random((g, 2)) < 0.7
    mask = np.arange(g) < g - 2
    widths = np.linalg.norm(contacts[:, 0] - contacts[:, 1], axis=-1)
    arrays = (poses, contacts, widths, visible, mask)
    return GraspLabels(*(jnp.asarray(a, jnp.float32) if a.dtype != bool else jnp.asarray(a)
                         for a in arrays)), arrays


def test_point_labels_are_the_nearest_seen_contact_within_the_radius():
    labels, (poses, contacts, widths, visible, mask) = _labels(0)
    rng = np.random.default_rng(1)
    # points near some contacts (inside and outside the radius), a duplicate, random others
    pts = np.concatenate([contacts[:6, 0] + rng.normal(size=(6, 3)) * 0.003, contacts[:1, 1],
                          contacts[:1, 1], rng.normal(size=(9, 3)) * 0.03]).astype(np.float32)
    pmask = np.ones(len(pts), bool)
    pmask[-1] = False
    got = point_labels(jnp.asarray(pts), jnp.asarray(pmask), labels, 0.005)
    for i, p in enumerate(pts):
        best, ref = np.inf, None
        for g in range(len(contacts)):
            for f in range(2):
                if not (visible[g, f] and mask[g]):
                    continue
                d = np.sum((p - contacts[g, f]) ** 2)
                if d < best:
                    other = contacts[g, 1 - f]
                    baseline = (other - contacts[g, f]) / np.linalg.norm(other - contacts[g, f])
                    best, ref = d, (baseline, poses[g, :3, 0], widths[g])
        positive = pmask[i] and best <= 0.005**2
        assert bool(got.positive[i]) == positive
        if positive:
            np.testing.assert_allclose(np.asarray(got.baseline[i]), ref[0], atol=1e-5)
            np.testing.assert_allclose(np.asarray(got.approach[i]), ref[1], atol=1e-5)
            assert float(got.width[i]) == pytest.approx(ref[2], abs=1e-6)


def test_control_distances_are_the_nearest_grasp_either_finger_order():
    labels, (poses, contacts, widths, visible, mask) = _labels(2)
    rng = np.random.default_rng(3)
    s = 10
    pts = (contacts[:s, 0] + rng.normal(size=(s, 3)) * 0.002).astype(np.float32)
    base = contacts[:s, 1] - contacts[:s, 0]
    base /= np.linalg.norm(base, axis=-1, keepdims=True)
    appr = poses[:s, :3, 0]
    centre = np.array([0.01, -0.02, 0.03], np.float32)
    got = np.asarray(control_distances(jnp.asarray(pts), jnp.asarray(base, jnp.float32),
                                       jnp.asarray(appr, jnp.float32),
                                       jnp.asarray(widths[:s], jnp.float32), labels,
                                       jnp.asarray(centre)))
    from jaxgrasp.models.proposer import CONTACT_DEPTH
    cp = gripper.CONTROL_POINTS.astype(np.float64)
    swap = [0, 1, 4, 5, 2, 3]
    for i in range(s):
        pose = np.eye(4)
        pose[:3, 0], pose[:3, 1] = appr[i], -base[i]
        pose[:3, 2] = np.cross(appr[i], -base[i])
        pose[:3, 3] = pts[i] + widths[i] / 2 * base[i] - CONTACT_DEPTH * appr[i]
        pred = cp @ pose[:3, :3].T + pose[:3, 3]
        best = np.inf
        for g in range(len(poses)):
            if not (mask[g] and visible[g].any()):
                continue
            truth = cp @ poses[g, :3, :3].T + poses[g, :3, 3]
            for t in (truth, truth[swap]):
                best = min(best, np.sqrt(np.sum((pred - t) ** 2)))
        assert got[i] == pytest.approx(best, abs=2e-4)


def test_seen_contacts_need_a_near_point_facing_its_camera():
    contacts = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.002]], [[1.0, 0.0, 0.0], [1.0, 0.0, 0.1]]])
    normals = np.array([[[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]], [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]])
    points = np.array([[0.0, 0.0, 0.001], [1.0, 0.0, 0.0049]])
    viewpoints = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    got = proposal_data.seen_contacts(contacts, normals, points, viewpoints, 0.005)
    # a thin wall seen from above: its top contact is seen, the bottom one (facing away) is not;
    # the far contact of the second grasp has no point within 5 mm
    np.testing.assert_array_equal(got, [[False, True], [True, False]])
    assert not proposal_data.seen_contacts(contacts, normals, points[:0], viewpoints[:0],
                                           0.005).any()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("proposal_data")
    e = load_config("configs/proposals.py:tiny", ProposalExperiment)
    e = dataclasses.replace(e, data=dataclasses.replace(e.data, root=str(root)),
                            train=dataclasses.replace(e.train, steps=6, eval_every=4,
                                                      checkpoint_every=2))
    return e, tmp_path_factory.mktemp("runs")


def test_training_resumes_exactly_and_exports(tiny):
    e, runs = tiny
    straight = train(e, runs / "a", progress=False)
    train(e, runs / "b", progress=False, stop_after=3)
    resumed = train(e, runs / "b", progress=False)
    assert straight["step"] == resumed["step"] == 6
    jax.tree.map(np.testing.assert_array_equal, straight["state"].params, resumed["state"].params)
    steps = [json.loads(line)["step"]
             for line in (runs / "b" / "metrics.jsonl").read_text().splitlines()
             if "event" not in json.loads(line)]
    assert steps == sorted(set(steps))             # no record repeated by the resume
    folder = export(runs / "b", runs / "model")
    net, variables, config = load_proposal_model(folder)
    assert config == e.model
    best = straight["best_step"]
    assert best in (4, 6)


def test_a_damaged_data_file_is_made_again(tiny):
    e, _ = tiny
    paths = proposal_data.build(e.data, progress=False)
    before = proposal_data.read_instance(paths[0])
    paths[0].write_bytes(b"not a zip")
    assert proposal_data.read_instance(paths[0]) is None
    proposal_data.build(e.data, progress=False)
    after = proposal_data.read_instance(paths[0])
    for k in proposal_data.KEYS:
        np.testing.assert_array_equal(before[k], after[k])


def test_a_resume_with_another_config_is_refused_naming_the_field(tiny, tmp_path):
    from train.checkpoint import ConfigChangedError
    from train.proposal_train import check_resume

    e, _ = tiny
    (tmp_path / "config.json").write_text(e.to_json())
    longer = dataclasses.replace(e, train=dataclasses.replace(e.train, steps=e.train.steps + 10))
    check_resume(tmp_path, longer, allow_change=False)            # more steps: a resume
    faster = dataclasses.replace(e, train=dataclasses.replace(e.train, lr=e.train.lr * 2))
    with pytest.raises(ConfigChangedError, match=r"train\.lr: checkpoint"):
        check_resume(tmp_path, faster, allow_change=False)
    check_resume(tmp_path, faster, allow_change=True)
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="config.json"):
        check_resume(tmp_path, e, allow_change=False)


def test_a_data_root_made_with_other_settings_is_refused_naming_them(tiny, tmp_path):
    e, _ = tiny
    proposal_data.build(e.data, progress=False)
    raw = dataclasses.replace(e.data, calibrate=False)
    with pytest.raises(ValueError, match=r"data.root .*calibrate: True there, False now"):
        proposal_data.build(raw, progress=False)
    # More instances or classes grow the root: their files depend on the same settings.
    proposal_data.check_root(dataclasses.replace(e.data, instances_per_class=5,
                                                 classes=("mug", "knife", "cup")))
    # Files without the record of their settings are not taken for these settings either.
    old = tmp_path / "old"
    old.mkdir()
    (old / "mug-000.npz").write_bytes(b"")
    with pytest.raises(ValueError, match=r"data.root .*old: holds instance files but no "
                                         r"data.json"):
        proposal_data.build(dataclasses.replace(e.data, root=str(old)), progress=False)


def test_calibrated_training_views_lie_on_the_object_and_raw_ones_do_not():
    from jaxgrasp.world import scene as world_scene
    from jaxgrasp.world import shapes

    e = load_config("configs/proposals.py:tiny", ProposalExperiment)
    data = dataclasses.replace(e.data, occluder_share=0.0, fused_views=0, single_views=2)
    seed = proposal_data.shape_seed("mug", 0)
    target = world_scene.make_scene(shapes.make_object("mug", seed),
                                    np.random.default_rng([data.seed, seed])).target
    gaps = {}
    for calibrate in (True, False):
        arrays = proposal_data.make_instance("mug", 0, dataclasses.replace(data,
                                                                           calibrate=calibrate))
        points = np.concatenate([c[:n] for c, n in zip(arrays["clouds"], arrays["counts"])])
        gaps[calibrate] = np.median(target.mesh.nearest.on_surface(points)[1])
    # The same draws: the raw views carry the per-image depth scale (centimetres off), the
    # calibrated ones only the smooth noise (millimetres).
    assert gaps[True] < 0.004 < gaps[False]
