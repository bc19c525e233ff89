"""Evaluation on the TaskGrasp protocol (SPEC §6): splits i / o / t and folds, complete shape and
partial view, models and a random-score baseline; results as JSON records and Markdown tables.

Protocol: score every test line of the split whose (object, task) pair is a Stage-2 pair (task1
synthetic negatives are training-only); group by instance, by class (`name2wn`) and by task;
sklearn average precision per group, groups without a positive skipped; plain means.
Settings: 'complete' feeds the object's full (fused) cloud; 'partial' one rendered view of it
(`partial_cloud`), with the same grasps and labels.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from train import batches, metrics, scoring

SETTINGS = ("complete", "partial")
SPLIT_NAMES = {"i": "Object Instance Generalization", "o": "Object Class Generalization", "t": "Task Generalization"}


def method_name(config) -> str:
    """Table row name: the model, omega, and a non-default (rotation) augmentation."""
    rot = tuple(config.augment.rotate_axes)
    if not config.augment.enabled:
        extra = ", no augmentation"
    else:
        extra = "" if rot == (0, 1, 2) else f", rotate {''.join('xyz'[a] for a in rot)} only"
    if config.model.arch == "v1":
        return "GCNGrasp-v1" + (f" ({extra[2:]})" if extra else "")
    if config.train.omega <= 0:
        return "GCNGrasp-v2" + (f" ({extra[2:]})" if extra else "")
    return f"GCNGrasp-v2 + affordance (omega={config.train.omega:g}{extra})"


def partial_cloud(data, obj: str, seed: int = 0) -> np.ndarray:
    """One rendered partial view of `obj`: [M, 3] in the centred frame of `data.cloud(obj)`.

    The object's mesh is rebuilt from its scan's meta.json (`jaxgrasp.data.object_mesh`, synthetic
    world only) and rendered alone on the table from one camera drawn from a band of eyes around it
    (radius 0.55 m, elevation 20-70 degrees), the eye chosen by (seed, object id). The grasps and
    labels stay those of the complete object.
    """
    import zlib

    from jaxgrasp.data import object_mesh
    from jaxgrasp.world import camera, scene

    mesh = object_mesh(data.root, obj)
    sc = scene.Scene((mesh,))
    eyes = scene.candidate_eyes(sc.centre, 16, 0.55, (20.0, 70.0))
    eye = eyes[np.random.default_rng([seed, zlib.crc32(obj.encode())]).integers(len(eyes))]
    view = scene.observe(sc, camera.look_at(eye, sc.centre))
    points = view.points[view.object_index == 0]
    if len(points) == 0:
        raise ValueError(f"{obj}: the partial view saw no point of the object")
    return (points - data.cloud_mean(obj)).astype(np.float32)


def test_arrays(data, graph, split: str, fold: int, setting: str, cloud_points: int, seed: int = 0):
    """(PairArrays, PairIndex) of the Stage-2 test pairs of one split / fold / setting."""
    if setting not in SETTINGS:
        raise ValueError(f"setting: expected one of {SETTINGS}, got {setting!r}")
    _, _, test = data.split(split, fold)
    if not test:
        raise ValueError(f"split {split!r} fold {fold}: no test lines")
    stage2 = getattr(data, "stage2_pairs", None)
    records = [r for r in test if (stage2 is None and not batches.is_synthetic(r))
               or (stage2 is not None and (r.obj, r.task) in stage2)]
    clouds = None
    if setting == "partial":
        objs = dict.fromkeys(r.obj for r in records)
        clouds = {o: partial_cloud(data, o, seed) for o in objs}
    return batches.build_pairs(data, records, graph, cloud_points, include_synthetic=False,
                               seed=seed, clouds=clouds, balance_classes=False)


def _class_of(data):
    return getattr(data, "name2wn", None)


def evaluate_model(model_dir, data, split: str, fold: int, setting: str, *, chunk: int = 8,
                   cache: dict | None = None) -> dict:
    """Metrics of one model folder (exported or workdir) on one split / fold / setting.

    Returns:
      {'method', 'split', 'fold', 'setting', 'mAP_ins', 'mAP_cls', 'mAP_task', 'mAP', 'E_peak',
       'samples', 'groups_*', 'checkpoint'}; mAPs in [0, 1].
    """
    import jax.numpy as jnp

    from train.checkpoint import load_run

    model, variables, config, graph = load_run(model_dir)
    n = config.model.num_points
    key = (split, fold, setting, tuple(graph.names), max(n, config.data.cloud_points))
    cache = {} if cache is None else cache
    if key not in cache:
        cache[key] = test_arrays(data, graph, split, fold, setting, key[-1])
    arrays, index = cache[key]
    score_fn = scoring.make_score_fn(model)
    s = scoring.score_pairs(score_fn, variables, arrays, jnp.asarray(graph.adjacency()), n, chunk)
    out = scoring.split_metrics(s.logits, arrays, index, data.object_class, _class_of(data))
    out["E_peak"] = scoring.peak_error(s, arrays, index)
    out.update(method=method_name(config), split=split, fold=fold, setting=setting, checkpoint=str(model_dir))
    return out


def evaluate_random(data, graph, split: str, fold: int, setting: str, seed: int = 0,
                    cache: dict | None = None, cloud_points: int = 2048) -> dict:
    """The random-score baseline (uniform scores, fixed seed) on the same samples."""
    key = (split, fold, setting, tuple(graph.names), cloud_points)
    cache = {} if cache is None else cache
    if key not in cache:
        cache[key] = test_arrays(data, graph, split, fold, setting, cloud_points)
    arrays, index = cache[key]
    scores = np.random.default_rng(seed).uniform(size=np.asarray(arrays.labels).shape)
    out = scoring.split_metrics(scores, arrays, index, data.object_class, _class_of(data))
    out.update(method="Random", split=split, fold=fold, setting=setting, checkpoint=None)
    out["E_peak"] = uniform_field_peak_error(arrays, index)
    return out


def uniform_field_peak_error(arrays, index) -> float:
    """E_peak of a uniform affordance field over each object's cloud (its centroid is the cloud
    mean): the reference an informative field has to beat (the Random row's E_peak)."""
    obj = np.asarray(arrays.obj)
    points, mask = np.asarray(arrays.clouds)[obj], np.asarray(arrays.cloud_mask)[obj]
    uniform = mask / mask.sum(1, keepdims=True)
    has = np.asarray(arrays.has_rep) & index.stage2
    return metrics.e_peak(uniform, points, np.asarray(arrays.rep_point), has, points, mask)


def _fmt(x: float, scale: float = 100.0, digits: int = 2) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x * scale:.{digits}f}"


def markdown_table(results: Sequence[dict], setting: str) -> str:
    """Paper-style table (Tables I / II) for one setting: a row per method, mAP x 100 per split."""
    rows = [r for r in results if r["setting"] == setting]
    splits = list(dict.fromkeys(r["split"] for r in rows))
    order = ["Random", "GCNGrasp-v1", "GCNGrasp-v2"]
    methods = sorted(dict.fromkeys(r["method"] for r in rows), key=lambda m: ((order + [m]).index(m), m))
    folds = {s: next(r["fold"] for r in rows if r["split"] == s) for s in splits}
    caption = ", ".join(f"{s} = {SPLIT_NAMES.get(s, s)} (fold {folds[s]})" for s in splits)
    head = "| Method | " + " | ".join(f"{s}: {c}" for s in splits for c in ("mAP_ins", "mAP_cls", "mAP_task", "E_peak")) + " |"
    what = "complete shape" if setting == "complete" else "partial view (one rendered view)"
    lines = [f"Task-oriented grasping, {what}; {caption}; mAP x 100.", "", head,
             "|---|" + "---|" * (4 * len(splits))]
    for m in methods:
        cells = []
        for s in splits:
            r = next((r for r in rows if r["method"] == m and r["split"] == s), None)
            if r is None:
                cells += ["-"] * 4
            else:
                cells += [_fmt(r["mAP_ins"]), _fmt(r["mAP_cls"]), _fmt(r["mAP_task"]), _fmt(r["E_peak"], 1.0, 3)]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def merge_results(paths: Sequence[str], settings: Sequence[str] = SETTINGS) -> tuple[list[dict], str]:
    """Joins results.json files (a later record replaces an earlier one of the same method, split,
    fold and setting) and renders their tables."""
    merged: dict = {}
    for p in paths:
        for r in json.loads(Path(p).read_text()):
            merged[(r["method"], r["split"], r["fold"], r["setting"])] = r
    records = list(merged.values())
    present = [s for s in settings if any(r["setting"] == s for r in records)]
    return records, "\n\n".join(markdown_table(records, s) for s in present)


def run_evaluation(checkpoints: Iterable[str], *, data_root: str | None = None, split: str | None = None,
                   fold: int | None = None, settings: Sequence[str] = ("complete",), random: bool = True,
                   out_dir: str | None = None, seed: int = 0) -> tuple[list[dict], str]:
    """Evaluates model folders (each on its own training split/fold unless `split`/`fold` are given)
    and, per split, the random baseline; writes results.json and tables.md into `out_dir`.

    Returns:
      (records, markdown).
    """
    from train.checkpoint import read_config
    from train.data import load_data

    checkpoints = list(checkpoints)
    configs = [read_config(c) for c in checkpoints]
    root = data_root or (configs[0].data.root if configs else "data/world")
    data, graph = load_data(root)
    cache: dict = {}
    results = []
    done_random = set()
    for ckpt, cfg in zip(checkpoints, configs):
        sp = split or cfg.data.split
        fo = cfg.data.fold if fold is None else fold
        for setting in settings:
            results.append(evaluate_model(ckpt, data, sp, fo, setting, cache=cache))
            if random and (sp, fo, setting) not in done_random:
                done_random.add((sp, fo, setting))
                results.append(evaluate_random(data, graph, sp, fo, setting, seed, cache=cache))
    if not checkpoints and random:
        for setting in settings:
            results.append(evaluate_random(data, graph, split or "i", fold or 0, setting, seed, cache=cache))
    md = "\n\n".join(markdown_table(results, s) for s in settings)
    if out_dir:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "results.json").write_text(json.dumps(results, indent=1))
        (out / "tables.md").write_text(md + "\n")
    return results, md
