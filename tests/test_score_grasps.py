"""`jaxgrasp.models.score_grasps` / `score_batch` against `model.apply` on hand-padded inputs:
clouds under, at and over the model's N points, grasp sets empty, under and over the grasp block,
holes in the masks, names per cloud, v1 and v2 (evaluation scores both), and one compile for any
number of clouds and grasps. Every call shares one block shape, so each model compiles once."""

import dataclasses
import functools

import jax
import numpy as np
import pytest

from jaxgrasp.graph import KnowledgeGraph
from jaxgrasp.models import (
    ModelInput,
    build_model,
    init_variables,
    score_batch,
    score_grasps,
    tiny_config,
)

GRAPH = KnowledgeGraph(("mug.n.01", "entity.n.01", "pour", "cut"),
                       ("class", "root", "task", "task"), [[0, 1], [0, 2], [0, 3]])
N = tiny_config().num_points
WIDTH = 12  # grasp slots of the reference inputs (every set fits)
BLOCKS = dict(cloud_chunk=2, grasp_chunk=4)  # one block shape for every call: one compile


class _Counted:
    """A model whose `apply` counts the times it runs in Python: under `jit` that is once per
    trace, so the count is the number of compiles of the jitted call around it."""

    def __init__(self, model):
        self.model, self.config, self.traces = model, model.config, 0

    def apply(self, *args, **kwargs):
        self.traces += 1
        return self.model.apply(*args, **kwargs)


@functools.lru_cache(maxsize=2)
def _model(arch: str):
    """(model, variables) of `arch`, the model counting its traces (one counter per process)."""
    model = build_model(dataclasses.replace(tiny_config(), arch=arch), GRAPH.num_nodes)
    return _Counted(model), init_variables(model, jax.random.PRNGKey(0))


@functools.lru_cache(maxsize=2)
def _reference_apply(arch: str):
    model, variables = _model(arch)
    return jax.jit(lambda batch: model.model.apply(variables, batch, train=False))


def _reference(arch, points, mask, poses, task):
    """model.apply on one cloud padded by hand to [1, N] and its grasps to [1, WIDTH]."""
    padded = np.tile(np.eye(4, dtype=np.float32), (1, WIDTH, 1, 1))
    padded[0, :len(poses)] = poses
    grasp_mask = (np.arange(WIDTH) < len(poses))[None]
    out = _reference_apply(arch)(ModelInput(
        points[None], mask[None], np.array([GRAPH.index("mug.n.01")], np.int32),
        np.array([GRAPH.index(task)], np.int32), padded, grasp_mask, GRAPH.adjacency()))
    return jax.tree.map(lambda x: np.asarray(x)[0], out)


def _scene(rng, sizes, counts):
    clouds = [rng.normal(size=(p, 3)).astype(np.float32) * 0.05 for p in sizes]
    sets = []
    for g in counts:
        poses = np.tile(np.eye(4, dtype=np.float32), (g, 1, 1))
        poses[:, :3, 3] = rng.normal(size=(g, 3)) * 0.05
        sets.append(poses)
    return clouds, sets


def test_score_grasps_matches_model_apply_per_cloud():
    model, variables = _model("v2")
    # Clouds under, at and over N points; grasp sets empty, within and over the block of 4.
    clouds, sets = _scene(np.random.default_rng(0), (50, N, 300), (0, 3, 9))
    tasks = ["pour", "cut", "pour"]
    got = score_grasps(model, variables, GRAPH, clouds, sets, "mug.n.01", tasks, seed=5, **BLOCKS)
    for c, (cloud, poses, task, scored) in enumerate(zip(clouds, sets, tasks, got)):
        # The subsample, written out: a permutation from the generator (seed, c), cut to N.
        idx = np.random.default_rng((5, c)).permutation(len(cloud))[:N]
        points = np.zeros((N, 3), np.float32)
        points[:len(idx)] = cloud[idx]
        want = _reference("v2", points, np.arange(N) < len(idx), poses, task)
        assert scored.logits.shape == (len(poses),)
        np.testing.assert_allclose(scored.logits, want.logits[:len(poses)], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(scored.affordance, want.affordance, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(scored.affordance_points, want.affordance_points, atol=1e-6)
    # The task matters: the same cloud and grasps score otherwise for another task.
    cut = score_grasps(model, variables, GRAPH, clouds[2:], sets[2:], "mug.n.01", "cut", seed=5,
                       **BLOCKS)
    assert not np.allclose(cut[0].logits, got[2].logits)


def test_seed_none_keeps_the_first_points_in_order():
    model, variables = _model("v2")
    clouds, sets = _scene(np.random.default_rng(1), (40, 2 * N), (5, 2))
    got = score_grasps(model, variables, GRAPH, clouds, sets, "mug.n.01", "pour", seed=None,
                       **BLOCKS)
    for cloud, poses, scored in zip(clouds, sets, got):
        points = np.zeros((N, 3), np.float32)
        points[:min(len(cloud), N)] = cloud[:N]
        want = _reference("v2", points, np.arange(N) < len(cloud), poses, "pour")
        np.testing.assert_allclose(scored.logits, want.logits[:len(poses)], rtol=1e-5, atol=1e-5)


def test_score_batch_honours_holes_in_the_masks_and_scores_v1():
    rng = np.random.default_rng(2)
    clouds, sets = _scene(rng, (N, N), (7, 7))
    points = np.stack(clouds)
    point_mask = rng.random((2, N)) < 0.8
    poses = np.stack(sets)
    grasp_mask = np.array([[1, 0, 1, 1, 0, 0, 1], [0, 0, 0, 0, 0, 1, 0]], bool)
    for arch in ("v2", "v1"):
        model, variables = _model(arch)
        batch = ModelInput(points, point_mask, np.zeros(2, np.int32),
                           np.full(2, GRAPH.index("pour"), np.int32), poses, grasp_mask,
                           GRAPH.adjacency())
        got = score_batch(model, variables, batch, **BLOCKS)
        assert got.logits.shape == (2, 7) and np.all(got.logits[~grasp_mask] == 0)
        assert (got.affordance is None) == (arch == "v1")
        for c in range(2):
            # The reference sees only the valid points and grasps, compacted.
            kept = np.zeros((N, 3), np.float32)
            kept[:point_mask[c].sum()] = points[c][point_mask[c]]
            want = _reference(arch, kept, np.arange(N) < point_mask[c].sum(),
                              poses[c][grasp_mask[c]], "pour")
            np.testing.assert_allclose(got.logits[c][grasp_mask[c]],
                                       want.logits[:grasp_mask[c].sum()], rtol=1e-4, atol=1e-5)


def test_one_compile_for_any_number_of_clouds_and_grasps():
    model, variables = _model("v2")
    rng = np.random.default_rng(3)
    score_grasps(model, variables, GRAPH, *_scene(rng, (70,), (2,)), "mug.n.01", "pour", **BLOCKS)
    # The counter sees the compile of the block shape (here or in an earlier test of this file:
    # every call of the file shares it) ...
    assert model.traces == 1
    for sizes, counts in (((30, 90, 200), (4, 0, 11)), ((N,) * 5, (1, 2, 3, 5, 8))):
        score_grasps(model, variables, GRAPH, *_scene(rng, sizes, counts), "mug.n.01", "cut",
                     **BLOCKS)
    # ... and no other, whatever the number and size of the clouds and grasp sets.
    assert model.traces == 1


@pytest.mark.parametrize("kwargs, message", [
    (dict(class_name="teapot.n.01"), "class_name: node 'teapot.n.01' is not in the knowledge"),
    (dict(task=["pour"]), "task: expected one node name or 2, got 1"),
    (dict(clouds=[np.zeros((0, 3), np.float32)] * 2), r"clouds\[0\]: expected at least one point"),
    (dict(grasps=[np.eye(4, dtype=np.float32)[None]]), "one grasp set per cloud"),
    (dict(clouds=[np.full((5, 3), np.nan, np.float32)] * 2), r"clouds\[0\]: contains NaN"),
])
def test_bad_inputs_are_named(kwargs, message):
    model, variables = _model("v2")
    clouds, sets = _scene(np.random.default_rng(4), (20, 20), (1, 1))
    args = {**dict(clouds=clouds, grasps=sets, class_name="mug.n.01", task="pour"), **kwargs}
    with pytest.raises(ValueError, match=message):
        score_grasps(model, variables, GRAPH, args["clouds"], args["grasps"], args["class_name"],
                     args["task"])
