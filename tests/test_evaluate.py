"""The evaluation behind Tables I / II (train/evaluate.py) against an independent computation:
a model trained on the fake data set is scored pair by pair with `model.apply` (no chunking, no
padding), and mAP per instance / task and the per-(class, task) table are recomputed with a NumPy
average precision; and the command line's bad arguments and files, each named on one line."""

import json

import jax
import numpy as np
import pytest
from np_reference import np_average_precision

from jaxgrasp import cli
from jaxgrasp.models import ModelInput, load_model
from train import evaluate


@pytest.fixture
def trained(tiny_run):
    """(data, graph, workdir) of the shared tiny run (tests/conftest.py), read-only."""
    return tiny_run.data, tiny_run.graph, tiny_run.workdir


def test_evaluate_model_matches_pairwise_scoring_and_numpy_ap(trained):
    data, graph, workdir = trained
    rec = evaluate.evaluate_model(workdir, data, "i", 0, "complete")
    arrays, index = evaluate.test_arrays(data, graph, "i", 0, "complete", 2048)
    model, variables, config, _ = load_model(workdir)
    apply = jax.jit(lambda v, b: model.apply(v, b, train=False))  # every pair has one shape
    n = config.num_points
    scores, labels, objs, tasks, classes = [], [], [], [], []
    adjacency = graph.adjacency()
    for p, (obj, task) in enumerate(index.pairs):
        row = int(arrays.obj[p])
        valid = np.asarray(arrays.grasp_mask[p])
        batch = ModelInput(
            points=np.asarray(arrays.clouds[row, :n])[None],
            point_mask=np.asarray(arrays.cloud_mask[row, :n])[None],
            class_index=np.asarray(arrays.class_node[p : p + 1]),
            task_index=np.asarray(arrays.task_node[p : p + 1]),
            grasp_poses=np.asarray(arrays.grasps[p])[valid][None],
            grasp_mask=np.ones((1, valid.sum()), bool),
            adjacency=adjacency)
        logits = np.asarray(apply(variables, batch).logits[0])
        scores += logits.tolist()
        labels += np.asarray(arrays.labels[p])[valid].tolist()
        objs += [obj] * len(logits)
        tasks += [task] * len(logits)
        classes += [data.object_class[obj]] * len(logits)
    scores, labels = np.asarray(scores), np.asarray(labels, bool)
    objs, tasks, classes = np.asarray(objs), np.asarray(tasks), np.asarray(classes)

    def grouped(groups):
        return np.mean([np_average_precision(labels[groups == g], scores[groups == g])
                        for g in np.unique(groups) if labels[groups == g].any()])

    assert rec["mAP_ins"] == pytest.approx(grouped(objs), abs=1e-5)
    assert rec["mAP_task"] == pytest.approx(grouped(tasks), abs=1e-5)
    keys = np.char.add(np.char.add(classes.astype(str), "/"), tasks.astype(str))
    assert set(rec["pairs"]) == {k for k in np.unique(keys) if labels[keys == k].any()}
    for k, row in rec["pairs"].items():
        ap = np_average_precision(labels[keys == k], scores[keys == k])
        assert row["AP"] == pytest.approx(ap, abs=1e-5)
        assert row["base"] == pytest.approx(labels[keys == k].mean())
    assert rec["mAP_pair"] == pytest.approx(np.mean([v["AP"] for v in rec["pairs"].values()]))


def test_random_baseline_and_uniform_field_reference(trained):
    data, graph, _ = trained
    rec = evaluate.evaluate_random(data, graph, "i", 0, "complete", seed=3)
    arrays, _ = evaluate.test_arrays(data, graph, "i", 0, "complete", 2048)
    # The uniform field's centroid is the cloud mean; E_peak from its definition, in NumPy.
    errs = []
    for p in range(arrays.num_pairs):
        if not bool(arrays.has_rep[p]):
            continue
        row = int(arrays.obj[p])
        pts = np.asarray(arrays.clouds[row])[np.asarray(arrays.cloud_mask[row])]
        diag = np.linalg.norm(pts.max(0) - pts.min(0))
        errs.append(np.linalg.norm(pts.mean(0) - np.asarray(arrays.rep_point[p])) / diag)
    assert rec["E_peak"] == pytest.approx(np.mean(errs), rel=1e-4)
    assert 0.0 < rec["mAP_ins"] < 1.0 and rec["method"] == "Random"


def test_tables_and_merge_keep_every_record(trained, tmp_path):
    data, graph, workdir = trained
    a = [evaluate.evaluate_model(workdir, data, "i", 0, "complete"),
         evaluate.evaluate_random(data, graph, "i", 0, "complete")]
    md = evaluate.markdown_table(a, "complete")
    model_row = next(line for line in md.splitlines() if line.startswith(f"| {a[0]['method']}"))
    assert f"{a[0]['mAP_ins'] * 100:.2f}" in model_row and f"{a[0]['E_peak']:.3f}" in model_row
    pairs = evaluate.pair_markdown(a)
    for k, v in a[0]["pairs"].items():
        assert f"| {k}" in pairs and f"{v['AP'] * 100:.2f}" in pairs
    (tmp_path / "r1.json").write_text(json.dumps(a[:1]))
    (tmp_path / "r2.json").write_text(json.dumps(a[1:]))
    records, merged = evaluate.merge_results([str(tmp_path / "r1.json"), str(tmp_path / "r2.json")])
    assert len(records) == 2 and "Random" in merged and a[0]["method"] in merged


@pytest.mark.parametrize("content", ["{not json", '{"a": 1}', "[1, 2]"])
def test_evaluate_merge_of_a_wrong_json_names_the_file(tmp_path, capsys, content):
    path = tmp_path / "results.json"
    path.write_text(content)
    assert cli.main(["evaluate", "--merge", str(path)]) == 1
    err = capsys.readouterr().err.strip()
    assert f"--merge {path}" in err and len(err.splitlines()) == 1


def test_a_negative_seed_names_the_argument(capsys):
    assert cli.main(["evaluate", "--seed", "-1", "--merge", "x.json"]) == 1
    assert "--seed: expected an integer >= 0, got -1" in capsys.readouterr().err
