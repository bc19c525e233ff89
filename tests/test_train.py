"""Training on a fixed tiny data set: the loss falls, resume is exact (and cuts the metrics back
to the restored step), bad input fails clearly, the metrics are strict JSON.

All tests share `fakes.tiny_config()`, so the train step compiles once per process.
"""

import dataclasses
import io
import json
import types

import jax
import numpy as np
import pytest
from fakes import TINY_STEPS, FakeTaskGrasp, tiny_config

from jaxgrasp.models import build_model
from train import data as train_data
from train import loop, scoring
from train.checkpoint import CHECKPOINTS, Checkpoints
from train.losses import masked_bce
from train.state import init_state, lr_schedule

STEPS = TINY_STEPS


@pytest.fixture(scope="module")
def run(tiny_run, tmp_path_factory):
    """The tiny run's config and data trained uninterrupted to the end."""
    data, graph, cfg = tiny_run.data, tiny_run.graph, tiny_run.config
    workdir = tmp_path_factory.mktemp("run")
    result = loop.train(cfg, workdir, data=data, graph=graph, progress=False)
    return data, graph, cfg, workdir, result


def _train_bce(state, data, graph, cfg):
    (arrays, _), _ = train_data.split_arrays(data, graph, cfg)
    s = scoring.score_pairs(state.model, state.variables, arrays, graph.adjacency(),
                            cfg.model.num_points)
    return float(masked_bce(s.logits, arrays.labels, arrays.grasp_mask))


def test_ci_tiny_lowers_the_loss(run):
    data, graph, cfg, workdir, result = run
    before = _train_bce(init_state(build_model(cfg.model, graph.num_nodes), cfg.train), data,
                        graph, cfg)
    after = _train_bce(result["state"], data, graph, cfg)
    assert result["step"] == STEPS
    assert after < before - 0.02, (before, after)
    lines = (workdir / "metrics.jsonl").read_text().splitlines()
    assert len(lines) >= STEPS // 10 and '"samples_per_s"' in lines[0]


def test_interrupted_and_resumed_run_matches_uninterrupted(run, tiny_run, tiny_workdir):
    data, graph, cfg, _, result = run
    assert tiny_run.result["step"] == 20  # interrupted at steps 10 and 20
    resumed = loop.train(cfg, tiny_workdir, data=data, graph=graph, progress=False)
    assert resumed["step"] == STEPS
    for a, b in zip(jax.tree.leaves(result["state"]), jax.tree.leaves(resumed["state"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_resume_cuts_metrics_back_to_the_restored_step(tiny_run, tiny_workdir):
    path = tiny_workdir / "metrics.jsonl"
    logged = path.read_text()
    with path.open("a") as f:  # a run killed after step 20's checkpoint had logged further
        f.write(json.dumps({"step": 30, "loss": 0.1}) + "\n" + '{"step": 40, "lo')
    loop.train(tiny_run.config, tiny_workdir, data=tiny_run.data, graph=tiny_run.graph,
               progress=False, stop_after=20)
    assert path.read_text() == logged
    assert all(json.loads(line)["step"] <= 20 for line in logged.splitlines())


def test_nan_in_a_validation_cloud_is_named_before_training(tiny_run, tmp_path):
    data = FakeTaskGrasp()
    _, val, _ = data.split("i", 0)
    bad = val[0].obj
    data._clouds[bad][5, 1] = np.nan
    with pytest.raises(ValueError, match=f"validation: the cloud of object.*{bad}"):
        loop.train(tiny_run.config, tmp_path, data=data, graph=tiny_run.graph, progress=False)
    assert not (tmp_path / CHECKPOINTS).exists()


def test_metrics_records_are_strict_json():
    fake_run = types.SimpleNamespace(log=io.StringIO())
    loop.write_record(fake_run, {"step": 3, "event": "val", "E_peak": float("nan"),
                                 "mAP": np.float32(0.5)})
    rec = json.loads(fake_run.log.getvalue(), parse_constant=lambda c: pytest.fail(f"bare {c}"))
    assert rec == {"step": 3, "event": "val", "E_peak": None, "mAP": 0.5}


def test_nan_loss_stops_with_step_and_batch_and_keeps_last_good_checkpoint(tiny_run,
                                                                          tiny_workdir):
    bad = FakeTaskGrasp()
    for obj in bad.objects:  # finite, but their squares overflow float32: the loss is not finite
        bad._clouds[obj][:, :3] *= 1e30
    with pytest.raises(loop.NonFiniteLossError, match="step 20") as err:
        loop.train(tiny_run.config, tiny_workdir, data=bad, graph=tiny_run.graph, progress=False)
    assert err.value.step == 20 and err.value.pairs and all(len(p) == 2 for p in err.value.pairs)
    ckpts = Checkpoints(tiny_workdir)
    assert ckpts.latest_step() == 20
    ckpts.close()
    assert "non_finite_loss" in (tiny_workdir / "metrics.jsonl").read_text()


@pytest.mark.parametrize("layout", ["missing", "empty", "wrong"])
def test_bad_data_folder_fails_clearly_before_compiling(tmp_path, layout):
    root = tmp_path / "data"
    if layout != "missing":
        root.mkdir()
    if layout == "wrong":
        (root / "taskgrasp").mkdir()
        (root / "taskgrasp" / "task2_results.txt").write_text("")
    words = {"missing": "does not exist", "empty": "is empty",
             "wrong": "missing .*splits_final"}[layout]
    with pytest.raises(FileNotFoundError, match=words):
        train_data.load_data(root)


def test_schedule_v1_decays_every_2e4_samples_with_floor():
    t = dataclasses.replace(tiny_config().train, pairs_per_batch=4, grasps_per_pair=25, lr=1e-3)
    sched = lr_schedule(t)
    assert float(sched(199)) == pytest.approx(1e-3)
    assert float(sched(200)) == pytest.approx(7e-4)
    assert float(sched(200 * 40)) == pytest.approx(1e-5)


def test_truncate_metrics_keeps_the_records_up_to_the_step_and_drops_damaged_lines(tmp_path):
    from train.loop import truncate_metrics

    path = tmp_path / "metrics.jsonl"
    good = ['{"step": 1, "loss": 0.5}', '{"step": 2, "loss": 0.4}']
    damaged = ['[1, 2]', '{"step": "two"}', "[" * 100_000, '{"step": 2, "lo']
    path.write_text("\n".join(good + ['{"step": 3, "loss": 0.3}'] + damaged) + "\n")
    truncate_metrics(path, 2)
    assert path.read_text().splitlines() == good
