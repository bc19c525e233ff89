"""Evaluation on the TaskGrasp protocol (docs/spec.md#6): splits i / o / t and folds, complete
shape and
partial view, models and a random-score baseline; results as JSON records and Markdown tables.

Protocol: score every test line of the split whose (object, task) pair is a Stage-2 pair (task1
synthetic negatives are training-only); group by instance, by class (`name2wn`) and by task;
sklearn average precision per group, groups without a positive skipped; plain means.
Settings: 'complete' feeds the object's full (fused) cloud; 'partial' one rendered view of it
(`train.partial_views.partial_cloud`), with the same grasps and labels.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from jaxgrasp.data.taskgrasp import SPLIT_MODE_NAMES
from jaxgrasp.files import write_text_atomic
from train import batches, metrics, scoring
from train.partial_views import partial_cloud

SETTINGS = ("complete", "partial")


def method_name(config) -> str:
    """Table row name: the model, omega, partial-view training and a non-default augmentation."""
    from train.augment import AugmentConfig

    rot = tuple(config.augment.rotate_axes)
    extras = []
    if not config.augment.enabled:
        extras.append("no augmentation")
    elif rot != AugmentConfig().rotate_axes:
        extras.append(f"rotate {''.join('xyz'[a] for a in rot) or 'none'}")
    if config.data.partial_views:
        extras.append("+ partial views")
    if config.model.arch == "v1":
        return "GCNGrasp-v1" + (f" ({', '.join(extras)})" if extras else "")
    if config.train.omega <= 0:
        return "GCNGrasp-v2" + (f" ({', '.join(extras)})" if extras else "")
    return (f"GCNGrasp-v2 + affordance (omega={config.train.omega:g}"
            f"{''.join(', ' + e for e in extras)})")


def test_arrays(data, graph, split: str, fold: int, setting: str, cloud_points: int, seed: int = 0):
    """(PairArrays, PairIndex) of the Stage-2 test pairs of one split / fold / setting."""
    if setting not in SETTINGS:
        raise ValueError(f"setting: expected one of {SETTINGS}, got {setting!r}")
    _, _, test = data.split(split, fold)
    if not test:
        raise ValueError(f"split {split!r} fold {fold}: no test lines")
    records = [r for r in test if (r.obj, r.task) in data.stage2_pairs]
    clouds = None
    if setting == "partial":
        objs = dict.fromkeys(r.obj for r in records)
        clouds = {o: partial_cloud(data, o, seed) for o in objs}
    return batches.build_pairs(data, records, graph, cloud_points, include_synthetic=False,
                               seed=seed, clouds=clouds, balance_classes=False)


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
    s = scoring.score_pairs(model, variables, arrays, jnp.asarray(graph.adjacency()), n, chunk)
    out = scoring.split_metrics(s.logits, arrays, index, data.object_class, data.name2wn)
    out["E_peak"] = scoring.peak_error(s, arrays, index)
    out.update(method=method_name(config), split=split, fold=fold, setting=setting,
               checkpoint=str(model_dir))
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
    out = scoring.split_metrics(scores, arrays, index, data.object_class, data.name2wn)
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
    methods = sorted(dict.fromkeys(r["method"] for r in rows),
                     key=lambda m: ((order + [m]).index(m), m))
    folds = {s: next(r["fold"] for r in rows if r["split"] == s) for s in splits}
    caption = ", ".join(f"{s} = {SPLIT_MODE_NAMES.get(s, s)} (fold {folds[s]})" for s in splits)
    head = "| Method | " + " | ".join(
        f"{s}: {c}" for s in splits for c in ("mAP_ins", "mAP_cls", "mAP_task", "E_peak")) + " |"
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
                cells += [_fmt(r["mAP_ins"]), _fmt(r["mAP_cls"]), _fmt(r["mAP_task"]),
                          _fmt(r["E_peak"], 1.0, 3)]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


METRICS = ("mAP_ins", "mAP_cls", "mAP_task", "E_peak")


def fold_table(results: Sequence[dict], setting: str) -> str:
    """Tables I / II over folds: per method and split, mean +- std over the folds present (and
    how many), mAP x 100, E_peak as a fraction of the bounding-box diagonal."""
    rows = [r for r in results if r["setting"] == setting]
    splits = [s for s in ("i", "o", "t") if any(r["split"] == s for r in rows)]
    order = ["Random", "GCNGrasp-v1", "GCNGrasp-v2"]
    methods = sorted(dict.fromkeys(r["method"] for r in rows),
                     key=lambda m: (next((i for i, o in enumerate(order) if m.startswith(o)), 9),
                                    m))
    what = "complete shape" if setting == "complete" else "partial view (one rendered view)"
    lines = [f"Task-oriented grasping, {what}; mean +- std over folds (n = folds); mAP x 100.", "",
             "| Method | " + " | ".join(f"{s}: {c}" for s in splits for c in METRICS + ("n",))
             + " |",
             "|---|" + "---|" * (5 * len(splits))]
    for m in methods:
        cells = []
        for s in splits:
            got = [r for r in rows if r["method"] == m and r["split"] == s]
            for c in METRICS:
                vals = np.array([r[c] for r in got if r.get(c) is not None and np.isfinite(r[c])],
                                float)
                scale, digits = (1.0, 3) if c == "E_peak" else (100.0, 1)
                cells.append("-" if not len(vals) else
                             f"{vals.mean() * scale:.{digits}f} +- {vals.std() * scale:.{digits}f}")
            cells.append(str(len(got)) if got else "-")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pair_markdown(results: Sequence[dict], min_lift: float = 0.3) -> str:
    """Per-(class, task) AP and base rate of each model record (one table per split, fold and
    setting), so that a pair at chance cannot hide in a mean; pairs whose lift
    (AP - base) / (1 - base) is below `min_lift` are flagged."""
    blocks = []
    for r in results:
        pairs = r.get("pairs")
        if not pairs or r["method"] == "Random":
            continue
        low, untestable = metrics.low_lift_pairs(pairs, min_lift)
        lines = [f"Per (class, task): {r['method']}, split {r['split']} fold {r['fold']}, "
                 f"{r['setting']}; mean AP {_fmt(r['mAP_pair'])}, {len(low)} of {len(pairs)} "
                 f"pairs with lift < {min_lift:g}"
                 + (f" ({', '.join(low)})" if low else "")
                 + (f"; every grasp positive (no ranking to test): {', '.join(untestable)}"
                    if untestable else ""), "",
                 "| class/task | AP | base rate | lift | samples |", "|---|---|---|---|---|"]
        for k, v in pairs.items():
            flag = " **(low)**" if k in low else ""
            lines.append(f"| {k}{flag} | {_fmt(v['AP'])} | {_fmt(v['base'])} | "
                         f"{_fmt(v['lift'], 1.0, 2)} | {v['samples']} |")
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def merge_results(paths: Sequence[str],
                  settings: Sequence[str] = SETTINGS) -> tuple[list[dict], str]:
    """Joins results.json files (a later record replaces an earlier one of the same method, split,
    fold and setting) and renders their tables."""
    merged: dict = {}
    for p in paths:
        for r in json.loads(Path(p).read_text()):
            merged[(r["method"], r["split"], r["fold"], r["setting"])] = r
    records = list(merged.values())
    present = [s for s in settings if any(r["setting"] == s for r in records)]
    md = "\n\n".join(markdown_table(records, s) for s in present)
    if pairs_md := pair_markdown(records):
        md += "\n\n" + pairs_md
    return records, md


def run_evaluation(checkpoints: Iterable[str], *, data_root: str | None = None,
                   split: str | None = None, fold: int | None = None,
                   settings: Sequence[str] = ("complete",), random: bool = True,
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
            results.append(evaluate_random(data, graph, split or "i", fold or 0, setting, seed,
                                           cache=cache))
    md = "\n\n".join(markdown_table(results, s) for s in settings)
    if pairs_md := pair_markdown(results):
        md += "\n\n" + pairs_md
    if out_dir:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out / "results.json", json.dumps(results, indent=1))
        write_text_atomic(out / "tables.md", md + "\n")
    return results, md
