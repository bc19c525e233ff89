"""Checkpoints: best + latest kept, config mismatch named, abstract restore, export / load_model,
the shipped model scoring a rendered scene, and a resume that meets another config, a damaged
checkpoint or an export over a folder that is not a model folder (nothing on disk is lost)."""

import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.models import DEFAULT_MODEL_DIR, CheckpointMismatchError, load_model
from train import checkpoint, loop
from train.checkpoint import (
    CHECKPOINTS,
    Checkpoints,
    ConfigChangedError,
    CorruptCheckpointError,
    check_export_target,
    export_model,
    load_run,
)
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


def _train(run, workdir, cfg=None, **kw):
    return loop.train(cfg or run.config, workdir, data=run.data, graph=run.graph, progress=False,
                      **kw)


@pytest.mark.parametrize("override, message", [
    ("model.contact_k=2", "model.contact_k: checkpoint 4 vs config 2"),
    ("model.arch=v1", "model.arch: checkpoint 'v2' vs config 'v1'"),
])
def test_resuming_with_another_model_config_names_the_difference_and_keeps_config_json(
        run, tiny_workdir, override, message):
    recorded = (tiny_workdir / "config.json").read_bytes()
    with pytest.raises(CheckpointMismatchError, match=message):
        _train(run, tiny_workdir, apply_overrides(run.config, [override]))
    assert (tiny_workdir / "config.json").read_bytes() == recorded
    assert load_model(tiny_workdir)[2] == run.config.model  # still loadable


def test_a_changed_train_section_is_refused_unless_allowed(run, tiny_workdir):
    recorded = (tiny_workdir / "config.json").read_bytes()
    other = apply_overrides(run.config, ["train.lr=0.5", "augment.translate=0.05"])
    with pytest.raises(ConfigChangedError,
                       match=r"train\.lr: checkpoint 0.003 vs config 0.5(.|\n)*"
                             r"--allow-config-change"):
        _train(run, tiny_workdir, other)
    assert (tiny_workdir / "config.json").read_bytes() == recorded
    only_augment = apply_overrides(run.config, ["augment.translate=0.05"])
    # No new steps: stopped where the run was.
    result = _train(run, tiny_workdir, only_augment, stop_after=20, allow_config_change=True)
    assert result["step"] == 20
    assert json.loads((tiny_workdir / "config.json").read_text())["augment"]["translate"] == 0.05


def test_a_config_json_written_before_model_arch_is_read(run, tiny_workdir):
    d = json.loads((tiny_workdir / "config.json").read_text())
    d["train"]["model"] = d["model"].pop("arch")
    (tiny_workdir / "config.json").write_text(json.dumps(d))
    assert checkpoint.read_config(tiny_workdir) == run.config
    assert load_model(tiny_workdir)[2].arch == "v2"


def _truncate(paths):
    for p in paths:
        with open(p, "r+b") as f:
            f.truncate(max(p.stat().st_size // 2, 1))


@pytest.mark.usefixtures("failed_restores")
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize("damage", ["data", "metadata"])
def test_a_corrupt_latest_checkpoint_falls_back_to_the_newest_intact_one(run, tiny_workdir,
                                                                         damage):
    step20 = tiny_workdir / CHECKPOINTS / "20" / "default"
    if damage == "data":
        files = [p for p in step20.rglob("*") if p.is_file() and p.parent.name == "d"]
    else:
        files = [step20 / "_METADATA"]
    assert files
    _truncate(files)
    with pytest.warns(UserWarning, match="checkpoint step 20 is unreadable.*resuming from step 10"):
        resumed = _train(run, tiny_workdir, stop_after=20)
    assert (tiny_workdir / "corrupt_checkpoints" / "20").is_dir()  # set aside, not deleted
    # And the resume is still exact.
    for a, b in zip(jax.tree.leaves(resumed["state"]), jax.tree.leaves(run.result["state"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_truncated_metadata_without_an_intact_step_is_not_called_a_config_mismatch(
        run, tiny_workdir):
    shutil.rmtree(tiny_workdir / CHECKPOINTS / "10")
    _truncate([tiny_workdir / CHECKPOINTS / "20" / "default" / "_METADATA"])
    with pytest.raises(CorruptCheckpointError, match="20 is unreadable") as err:
        _train(run, tiny_workdir)
    assert not isinstance(err.value, CheckpointMismatchError)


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


def test_export_refuses_a_folder_that_is_not_a_model_folder(run, tmp_path):
    target = tmp_path / "mine"
    target.mkdir()
    (target / "notes.txt").write_text("keep me")
    with pytest.raises(ValueError, match="not a model folder"):
        export_model(run.workdir, target)
    with pytest.raises(ValueError, match="is a file"):
        check_export_target(target / "notes.txt")
    assert (target / "notes.txt").read_text() == "keep me"


def test_export_replaces_a_model_folder_and_a_failed_export_keeps_the_old_one(run, tmp_path,
                                                                             monkeypatch):
    out = export_model(run.workdir, tmp_path / "model")
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def broken_save(self, *args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(checkpoint.ocp.StandardCheckpointer, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        export_model(run.workdir, out)
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    monkeypatch.undo()
    export_model(run.workdir, out)  # a model folder is replaced
    assert load_model(out)[2] == run.config.model
    assert [p.name for p in tmp_path.iterdir()] == ["model"]  # nothing left beside it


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
    # The shipped config.json names it train.model (written before model.arch).
    assert config.arch == "v2"
    n = config.num_points
    idx = np.random.default_rng(0).choice(len(pts), n, replace=len(pts) < n)
    poses = grasps.sample_grasps(mesh, 6, np.random.default_rng(0)).poses.copy()
    poses[:, :3, 3] -= mean
    batch = ModelInput(
        points=jnp.asarray(pts[idx] - mean)[None], point_mask=jnp.ones((1, n), bool),
        class_index=jnp.asarray([graph.index(cls.synset)]),
        task_index=jnp.asarray([graph.index("drink")]),
        grasp_poses=jnp.asarray(poses)[None], grasp_mask=jnp.ones((1, 6), bool),
        adjacency=jnp.asarray(graph.adjacency()),
    )
    out = jax.jit(lambda v, b: model.apply(v, b, train=False))(variables, batch)
    assert out.logits.shape == (1, 6) and bool(jnp.all(jnp.isfinite(out.logits)))
    assert out.affordance is not None
    assert float(out.affordance.sum()) == pytest.approx(1.0, abs=1e-4)


@pytest.mark.usefixtures("failed_restores")
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize("damage", ["deleted ocdbt.process_0", "truncated data"])
def test_a_damaged_step_is_a_corrupt_checkpoint_not_a_tensorstore_dump(tmp_path, damage):
    ckpts = Checkpoints(tmp_path)
    state = {"step": jnp.asarray(0), "w": jnp.asarray(np.random.default_rng(0).normal(size=2000))}
    # Random: arrays that compress to under 1 KB would be inlined in the manifest.
    ckpts.save(1, state)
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
