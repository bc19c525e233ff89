"""The outcome tables of the view-planning benchmark: their format, a writer and a checked loader.

`DIR/outcomes.npz` holds one row per episode (E), one column per recorded view (R), so any planner
or weight setting is scored by lookup:

    tables, meta = load_outcomes(DIR)
    best = planner.plan_batch(tables['points'], tables['affordance'], tables['mask'],
                              tables['obstacles'], tables['obstacle_mask'],
                              tables['view_positions'], config).best_index
    ap = tables['ap'][np.arange(len(best)), best]

`DIR/meta.json` names the pairs (`pair [E]` indexes `meta['pairs']`), the policies (the columns P
of the `policy_*` arrays), the settings (the protocol among them), the model and the seeds, with
`"format_version": 3` (earlier folders must be rebuilt: version 1 predates the protocols and the
anchored candidates, version 2 the ground-truth AP).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

FORMAT_VERSION = 3
OUTCOMES, META = "outcomes.npz", "meta.json"
#: What `planner.bench.results.run_benchmark` writes beside them.
RESULTS, FIGURE = "results.json", "benchmark.png"

#: name -> (shape in the symbols E, R, N, M, P and literal ints, dtype kind: f float, b bool, i int).
ARRAYS = {
    "ap": (("E", "R"), "f"), "top_correct": (("E", "R"), "b"),
    # AP of the same ranked candidates against the episode's T ground-truth task grasps (hidden
    # ones included; `planner.bench.scoring.ground_truth_ap`): the headline metric.
    "ap_gt": (("E", "R"), "f"), "ap_gt_initial": (("E",), "f"), "ap_gt_step3": (("E", "P"), "f"),
    # The same with a candidate task-correct only when both its contacts were observed.
    "ap_gt_both": (("E", "R"), "f"), "ap_gt_both_initial": (("E",), "f"),
    "ap_gt_both_step3": (("E", "P"), "f"),
    "num_truth": (("E",), "i"),
    # Task-NBV's terms (`planner.task_nbv.TaskGains`: rear, unknown) of each view after the
    # initial one, for sweeps of its weights by lookup.
    "task_gains": (("E", 2, "R"), "f"),
    "ap_fixed": (("E", "R"), "f"), "top_correct_fixed": (("E", "R"), "b"),
    "ap_initial": (("E",), "f"), "top_correct_initial": (("E",), "b"),
    "ap_fixed_initial": (("E",), "f"), "top_correct_fixed_initial": (("E",), "b"),
    "visible": (("E", "R"), "f"), "visible_initial": (("E",), "f"),
    "pair": (("E",), "i"), "initial_index": (("E",), "i"), "episode_seed": (("E",), "i"),
    "view_positions": (("E", "R", 3), "f"),
    "points": (("E", "N", 3), "f"), "affordance": (("E", "N"), "f"), "mask": (("E", "N"), "b"),
    "obstacles": (("E", "M", 3), "f"), "obstacle_mask": (("E", "M"), "b"),
    # The policies run during the build: their choices at steps 1 and 2 (n = 2, 3 views), the
    # decision times, and the outcome after their second view (NaN where not run).
    "policy_choice": (("E", "P", 2), "i"), "policy_seconds": (("E", "P", 2), "f"),
    "ap_step3": (("E", "P"), "f"), "top_correct_step3": (("E", "P"), "b"),
    "visible_step3": (("E", "P"), "f"),
    # Candidates of each scored cloud (anchored at observed contacts) and how many of them are
    # task-correct: a cell without a positive has AP 0 by convention, and is reported apart.
    "num_candidates": (("E", "R"), "i"), "num_positive": (("E", "R"), "i"),
    "num_candidates_initial": (("E",), "i"), "num_positive_initial": (("E",), "i"),
    "num_positive_step3": (("E", "P"), "i"),
    # Other objects in the scene, and the share of the task region (of what the target alone
    # would show) that they hide from the initial view and from each recorded view.
    "num_occluders": (("E",), "i"), "occluded_initial": (("E",), "f"),
    "occluded": (("E", "R"), "f"),
}


def check_tables(tables: dict, meta: dict, where: str = "outcomes") -> None:
    """ValueError naming the first missing array, or one of the wrong shape or dtype."""
    sizes: dict = {"P": len(meta.get("policies", ()))}
    for name, (shape, kind) in ARRAYS.items():
        if name not in tables:
            raise ValueError(f"{where}: missing array {name!r} (expected shape "
                             f"[{', '.join(map(str, shape))}])")
        array = np.asarray(tables[name])
        if array.dtype.kind != kind and not (kind == "i" and array.dtype.kind == "u"):
            raise ValueError(f"{where}: array {name!r} has dtype {array.dtype}, expected kind "
                             f"{ {'f': 'float', 'b': 'bool', 'i': 'int'}[kind]}")
        if array.ndim != len(shape):
            raise ValueError(f"{where}: array {name!r} has shape {list(array.shape)}, expected "
                             f"[{', '.join(map(str, shape))}]")
        for axis, (symbol, size) in enumerate(zip(shape, array.shape)):
            want = sizes.setdefault(symbol, size) if isinstance(symbol, str) else symbol
            if size != want:
                raise ValueError(f"{where}: array {name!r} axis {axis} ({symbol}) has size "
                                 f"{size}, expected {want} as in the other arrays")
    pairs = len(meta.get("pairs", ()))
    bad = np.asarray(tables["pair"])
    if bad.size and (bad.min() < 0 or bad.max() >= pairs):
        raise ValueError(f"{where}: array 'pair' indexes {pairs} pairs of meta.json, got values "
                         f"{bad.min()}..{bad.max()}")


def save_outcomes(directory, tables: dict, meta: dict) -> None:
    """Writes `outcomes.npz` (checked first) and `meta.json`, each beside then renamed into place."""
    directory = Path(directory)
    check_tables(tables, meta)
    meta = {**meta, "format_version": FORMAT_VERSION}
    tmp = directory / (OUTCOMES + ".tmp.npz")
    np.savez_compressed(tmp, **{k: np.asarray(tables[k]) for k in ARRAYS})
    tmp.replace(directory / OUTCOMES)
    write_meta(directory, meta)


def write_meta(directory, meta: dict) -> None:
    tmp = Path(directory) / (META + ".tmp")
    tmp.write_text(json.dumps(meta, indent=1))
    tmp.replace(Path(directory) / META)


def read_meta(directory) -> dict:
    """`meta.json` of a benchmark folder, its format version checked."""
    path = Path(directory) / META
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (is {directory} a benchmark folder built by "
                                "`jaxgrasp benchmark build`?)")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(meta, dict) or meta.get("format_version") != FORMAT_VERSION:
        got = meta.get("format_version") if isinstance(meta, dict) else None
        hint = " (an earlier benchmark: rebuild it with `jaxgrasp benchmark build`)" \
            if isinstance(got, int) and got < FORMAT_VERSION else ""
        raise ValueError(f"{path}: format_version {got!r}, expected {FORMAT_VERSION}{hint}")
    for key in ("pairs", "policies"):
        if not isinstance(meta.get(key), list):
            raise ValueError(f"{path}: missing list {key!r}")
    return meta


def load_outcomes(directory) -> tuple[dict, dict]:
    """(tables: name -> array, meta) of a benchmark folder, every array checked (`ARRAYS`).

    Raises:
      FileNotFoundError: no meta.json or outcomes.npz; ValueError: a wrong format version, or an
        array missing or of the wrong shape or dtype (the message names it).
    """
    meta = read_meta(directory)
    path = Path(directory) / OUTCOMES
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (the build has not finished: rerun "
                                "`jaxgrasp benchmark build` with the same settings to resume)")
    with np.load(path, allow_pickle=False) as data:
        tables = {k: data[k] for k in data.files}
    check_tables(tables, meta, str(path))
    return tables, meta
