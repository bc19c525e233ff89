"""Checkpoints: best + latest kept, config mismatch named, abstract restore, export / load_model,
and the shipped model scoring a rendered scene."""

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.models import DEFAULT_MODEL_DIR, CheckpointMismatchError, load_model
from train import loop
from train.checkpoint import CHECKPOINTS, Checkpoints, CorruptCheckpointError, export_model, load_run
from train.config import apply_overrides


@pytest.fixture
def run(tiny_run):
    """The shared tiny run (tests/conftest.py), read-only."""
    return tiny_run


def test_best_and_latest_are_kept(tmp_path):
    ckpts = Checkpoints(tmp_path)
    state = {"step": jnp.asarray(0), "w": jnp.arange(3.0)}
    for step, val in [(1, 0.9), (2, 0.5), (3, None), (4, None)]:
        ckpts.save(step, {**state, "step": jnp.asarray(step)}, val_map=val)
    assert sorted(ckpts.manager.all_steps()) == [1, 4]
    assert ckpts.best_step() == 1 and ckpts.latest_step() == 4
    assert int(ckpts.restore(state, 1)["step"]) == 1
    ckpts.close()


def test_restore_against_a_different_state_fails_clearly(run):
    _, _, cfg, workdir, _ = run
    ckpts = Checkpoints(workdir)
    with pytest.raises(CheckpointMismatchError, match="does not match"):
        ckpts.restore({"step": jnp.asarray(0), "params": {"w": jnp.zeros(2)}})
    ckpts.close()


def test_resuming_with_another_model_config_names_the_difference(run, tiny_workdir):
    data, graph, cfg, _, _ = run
    other = apply_overrides(cfg, ["model.contact_k=2"])
    with pytest.raises(CheckpointMismatchError, match="model.contact_k: checkpoint 4 vs config 2"):
        loop.train(other, tiny_workdir, data=data, graph=graph, progress=False)


def test_export_and_load_model_round_trip(run, tmp_path):
    _, graph, cfg, workdir, result = run
    out = export_model(workdir, tmp_path / "model")
    assert {p.name for p in out.iterdir()} >= {"config.json", "graph.json", "variables"}
    _, variables, config, graph2 = load_model(out)
    assert config == cfg.model and graph2.names == graph.names
    assert load_run(out)[2].to_dict() == cfg.to_dict()
    for a, b in zip(jax.tree.leaves(variables["params"]), jax.tree.leaves(result["state"].params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    _, variables_w, _, _ = load_model(workdir)  # a workdir loads too (its latest checkpoint here)
    for a, b in zip(jax.tree.leaves(variables_w), jax.tree.leaves(variables)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.skipif(not (DEFAULT_MODEL_DIR / "config.json").is_file(), reason="no shipped model")
def test_shipped_model_loads_and_scores_a_scene():
    from jaxgrasp.models import ModelInput
    from jaxgrasp.world import camera, catalog, grasps, scene, shapes

    model, variables, config, graph = load_model()
    cls = catalog.get_class("mug")
    mesh = shapes.make_object(cls.name, 3)
    sc = scene.Scene((mesh,))
    view = scene.observe(sc, camera.look_at_pose(sc.centre + np.array([0.4, 0.2, 0.35]), sc.centre))
    pts = view.points[view.object_index == 0]
    mean = pts.mean(0)
    assert config.arch == "v2"  # the shipped config.json names it train.model (written before model.arch)
    n = config.num_points
    idx = np.random.default_rng(0).choice(len(pts), n, replace=len(pts) < n)
    poses = grasps.sample_grasps(mesh, 6, np.random.default_rng(0)).poses.copy()
    poses[:, :3, 3] -= mean
    batch = ModelInput(
        points=jnp.asarray(pts[idx] - mean)[None], point_mask=jnp.ones((1, n), bool),
        class_index=jnp.asarray([graph.index(cls.synset)]), task_index=jnp.asarray([graph.index("drink")]),
        grasp_poses=jnp.asarray(poses)[None], grasp_mask=jnp.ones((1, 6), bool),
        adjacency=jnp.asarray(graph.adjacency()),
    )
    out = jax.jit(lambda v, b: model.apply(v, b, train=False))(variables, batch)
    assert out.logits.shape == (1, 6) and bool(jnp.all(jnp.isfinite(out.logits)))
    assert out.affordance is not None and float(out.affordance.sum()) == pytest.approx(1.0, abs=1e-4)


@pytest.mark.usefixtures("failed_restores")
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize("damage", ["deleted ocdbt.process_0", "truncated data"])
def test_a_damaged_step_is_a_corrupt_checkpoint_not_a_tensorstore_dump(tmp_path, damage):
    ckpts = Checkpoints(tmp_path)
    state = {"step": jnp.asarray(0), "w": jnp.asarray(np.random.default_rng(0).normal(size=2000))}
    ckpts.save(1, state)  # random: arrays that compress to under 1 KB would be inlined in the manifest
    ckpts.close()
    step = tmp_path / CHECKPOINTS / "1" / "default"
    if damage == "deleted ocdbt.process_0":
        shutil.rmtree(step / "ocdbt.process_0")
    else:
        for p in (step / "ocdbt.process_0" / "d").iterdir():
            p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    ckpts = Checkpoints(tmp_path)
    with pytest.raises(CorruptCheckpointError, match=f"{tmp_path}/{CHECKPOINTS}/1 is unreadable"):
        ckpts.restore(state)
    ckpts.close()
