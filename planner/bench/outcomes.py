"""The outcome tables of the view-planning benchmark: their format, a writer and a checked loader.

`DIR/outcomes.npz` holds one row per episode (E), one column per recorded view (R), so any planner
or weight setting is scored by lookup:

    tables = load_benchmark(DIR).tables       # .meta, .folder beside it
    scenes = planner.Scene(tables['points'], tables['affordance'], tables['mask'],
                           tables['obstacles'], tables['obstacle_mask'])
    best = planner.plan_batch(scenes, tables['view_positions'], config).best_index
    ap = tables['ap'][np.arange(len(best)), best]

`DIR/meta.json` names the pairs (`pair [E]` indexes `meta['pairs']`), the policies (the columns P
of the `policy_*` arrays), the settings (the protocol among them), the model and the seeds, with
`"format_version": 5` (earlier folders must be rebuilt: version 1 predates the protocols and the
anchored candidates, version 2 the ground-truth AP, version 3 the arrays of the HTML report:
the task region and the grasps of the policies' chosen views, version 4 the learned proposal
frontend, the oracle's redrawn view, the blind baselines and the hidden protocol's exclusions).

The headline table is the AP of the build's frontend (`headline_table`): the proposal network's
(`ap_net`, `--proposals network`, the default) or one of the two mesh rules that bound it
(`ap_gt`: one observed contact, the mesh supplies the other; `ap_gt_both`: both observed).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import zipfile
import zlib
from pathlib import Path

import numpy as np

from jaxgrasp.files import write_atomic, write_text_atomic

FORMAT_VERSION = 5
OUTCOMES, META = "outcomes.npz", "meta.json"
#: meta.json's "kind" of a folder that `jaxgrasp benchmark build` wrote.
KIND = "jaxgrasp view-planning benchmark"
#: What `planner.bench.results.run_benchmark` writes beside them.
RESULTS, FIGURE = "results.json", "benchmark.png"
#: What `jaxgrasp tune` and `jaxgrasp sweep` write in their default folders DIR/tune and DIR/sweep
#: (studies of DIR's tables: `--overwrite` of DIR removes them, `tables_fingerprint`).
STUDY, TUNE_CURVE, SWEEP, HEATMAP = "study.db", "tune_curve.png", "sweep.npz", "heatmap.png"
STUDY_FILES = {"tune": (STUDY, f"{STUDY}-journal", f"{STUDY}-wal", f"{STUDY}-shm", TUNE_CURVE),
               "sweep": (SWEEP, HEATMAP)}

#: name -> (shape in the symbols E, R, N, M, P, Q, K and literal ints, dtype kind: f float, b bool,
#: i int).
ARRAYS = {
    "ap": (("E", "R"), "f"), "top_correct": (("E", "R"), "b"),
    # AP of the same ranked candidates against the episode's T ground-truth task grasps (hidden
    # ones included; `planner.bench.scoring.ground_truth_ap`): the headline metric.
    "ap_gt": (("E", "R"), "f"), "ap_gt_initial": (("E",), "f"), "ap_gt_step3": (("E", "P"), "f"),
    # The same with a candidate task-correct only when both its contacts were observed.
    "ap_gt_both": (("E", "R"), "f"), "ap_gt_both_initial": (("E",), "f"),
    "ap_gt_both_step3": (("E", "P"), "f"),
    "num_truth": (("E",), "i"),
    # The same against the learned frontend: the proposal network's grasps on the fused cloud,
    # judged on the mesh (`jaxgrasp.world.judge`) and ranked by the scorer (NaN where the build
    # had no network frontend), with the share of them that the judge finds valid and valid on
    # the task part, and how many it proposed.
    "ap_net": (("E", "R"), "f"), "ap_net_initial": (("E",), "f"), "ap_net_step3": (("E", "P"), "f"),
    "net_valid": (("E", "R"), "f"), "net_valid_initial": (("E",), "f"),
    "net_task": (("E", "R"), "f"), "net_task_initial": (("E",), "f"),
    "num_proposals": (("E", "R"), "i"), "num_proposals_initial": (("E",), "i"),
    # The oracle's view (its pick on the recorded draw by the headline table) drawn again: new
    # depth noise, new candidates and proposals, fused with the recorded initial view. The oracle
    # is scored on these (the recorded draw's maximum would carry the winner's curse).
    "redraw_view": (("E",), "i"), "ap_redraw": (("E",), "f"), "ap_gt_redraw": (("E",), "f"),
    "ap_gt_both_redraw": (("E",), "f"), "ap_net_redraw": (("E",), "f"),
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
    # For the HTML report (`planner.bench.report`), in the object frame of `points`: Q
    # (`rows.REGION_POINTS`) ground-truth task region points (a random subset where there are
    # more), valid where `region_mask`, and which of them the initial view sees.
    "region_points": (("E", "Q", 3), "f"), "region_mask": (("E", "Q"), "b"),
    "region_seen_initial": (("E", "Q"), "b"),
    # The K (`rows.CHOSEN_GRASPS`) highest-scored candidates of the cloud of each policy's first
    # view (initial + policy_choice[e, p, 0]), best first, valid where `chosen_grasp_mask`:
    # gripper-to-object poses without their last row (columns: approach, closing axis, normal,
    # centre), opening widths (m), scores, task labels (1 correct, 0 unclear, -1 not) and
    # whether both contacts were observed (a correct grasp counts in ap_gt_both only then).
    "chosen_grasp_poses": (("E", "P", "K", 3, 4), "f"),
    "chosen_grasp_widths": (("E", "P", "K"), "f"),
    "chosen_grasp_scores": (("E", "P", "K"), "f"), "chosen_grasp_labels": (("E", "P", "K"), "i"),
    "chosen_grasp_seen": (("E", "P", "K"), "b"), "chosen_grasp_mask": (("E", "P", "K"), "b"),
}


#: name -> (low, high, NaN allowed): the values an array may hold (`check_table_values`); counts and
#: indices are checked in `check_table_values` itself, against each other and against R.
SHARES = {name: (0.0, 1.0, False) for name in (
    "ap", "ap_gt", "ap_gt_initial", "ap_gt_both", "ap_gt_both_initial", "ap_fixed", "ap_initial",
    "ap_fixed_initial", "visible", "visible_initial", "occluded_initial", "occluded",
    "affordance")}
# NaN where a policy did not take its second view, or the build had no network frontend.
SHARES.update({name: (0.0, 1.0, True) for name in (
    "ap_step3", "ap_gt_step3", "ap_gt_both_step3", "visible_step3", "ap_net", "ap_net_initial",
    "ap_net_step3", "net_valid", "net_valid_initial", "net_task", "net_task_initial",
    "ap_net_redraw")})
SHARES.update({name: (0.0, 1.0, False) for name in (
    "ap_redraw", "ap_gt_redraw", "ap_gt_both_redraw")})
SHARES.update({"task_gains": (0.0, np.inf, False), "policy_seconds": (0.0, np.inf, True)})
FINITE = ("view_positions", "points", "obstacles", "region_points", "chosen_grasp_poses",
          "chosen_grasp_widths", "chosen_grasp_scores")


def check_tables(tables: dict, meta: dict, where: str = "outcomes") -> None:
    """ValueError naming the first missing array, one of the wrong shape or dtype, or one whose
    values are out of range (`check_table_values`)."""
    sizes: dict = {"P": len(meta.get("policies", ()))}
    for name, (shape, kind) in ARRAYS.items():
        if name not in tables:
            raise ValueError(f"{where}: missing array {name!r} (expected shape "
                             f"[{', '.join(map(str, shape))}]): rebuild the folder with "
                             "`jaxgrasp benchmark build`")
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
    if sizes.get("E", 0) == 0:
        raise ValueError(f"{where}: holds no episode (E = 0); rebuild it with `jaxgrasp "
                         "benchmark build`")
    check_table_values(tables, meta, where)


def _range_error(where, name, what, values: np.ndarray) -> ValueError:
    finite = values[np.isfinite(values)]
    span = f"{finite.min()}..{finite.max()}" if finite.size else "none finite"
    odd = [w for w, m in (("NaN", np.isnan(values)), ("inf", np.isinf(values))) if m.any()]
    return ValueError(f"{where}: array {name!r} must hold {what}, got values {span}"
                      + "".join(f" and {w}" for w in odd))


def _check_index(where, name, values, low, high) -> None:
    values = np.asarray(values)
    if values.size and (values.min() < low or values.max() >= high):
        raise ValueError(f"{where}: array {name!r} holds indices {values.min()}..{values.max()}, "
                         f"expected {low}..{high - 1}")


def check_table_values(tables: dict, meta: dict, where: str = "outcomes") -> None:
    """ValueError naming the first array whose values a build cannot have written: a share or AP
    outside [0, 1], NaN or inf where a value is due, a view index outside 0..R-1 (-1 only where a
    policy took no second view), a negative count or more positives than candidates."""
    for name, (low, high, nan_ok) in SHARES.items():
        v = np.asarray(tables[name], np.float64)
        bad = np.isnan(v) if not nan_ok else np.zeros(v.shape, bool)
        bad |= np.isinf(v) | (v < low) | (v > high)
        if bad.any():
            span = f"in [{low}, {high}]" if np.isfinite(high) else f">= {low} (finite)"
            raise _range_error(where, name, f"values {span}{', or NaN' if nan_ok else ''}", v)
    for name in FINITE:
        if not np.isfinite(tables[name]).all():
            raise ValueError(f"{where}: array {name!r} holds NaN or inf")
    views = np.asarray(tables["ap"]).shape[1]
    choice = np.asarray(tables["policy_choice"])
    _check_index(where, "initial_index", tables["initial_index"], 0, views)
    _check_index(where, "redraw_view", tables["redraw_view"], 0, views)
    _check_index(where, "policy_choice (first view)", choice[..., 0], 0, views)
    _check_index(where, "policy_choice (second view)", choice[..., 1], -1, views)
    _check_index(where, "pair", tables["pair"], 0, len(meta.get("pairs", ())))
    for name, low in (("num_truth", 1), ("num_candidates", 0), ("num_candidates_initial", 0),
                      ("num_positive", 0), ("num_positive_initial", 0), ("num_occluders", 0),
                      ("num_positive_step3", -1), ("episode_seed", 0), ("num_proposals", 0),
                      ("num_proposals_initial", 0)):
        if np.asarray(tables[name]).size and np.min(tables[name]) < low:
            raise ValueError(f"{where}: array {name!r} must hold counts >= {low}, got "
                             f"{np.min(tables[name])}")
    labels = np.asarray(tables["chosen_grasp_labels"])
    if labels.size and not np.isin(labels, (-1, 0, 1)).all():
        raise ValueError(f"{where}: array 'chosen_grasp_labels' must hold task labels -1, 0 or 1")
    for positive, total in (("num_positive", "num_candidates"),
                            ("num_positive_initial", "num_candidates_initial")):
        if np.any(np.asarray(tables[positive]) > np.asarray(tables[total])):
            raise ValueError(f"{where}: array {positive!r} exceeds {total!r} (more task-correct "
                             "candidates than candidates)")


#: The `--proposals` frontends -> the AP table that is the headline of a folder built with it.
HEADLINES = {"network": "ap_net", "mesh": "ap_gt", "mesh-both": "ap_gt_both"}


def headline_table(meta: dict) -> str:
    """The name of the headline AP table ([E, R]; with `_initial`, `_step3` and `_redraw`
    siblings) of a folder's `meta`: its frontend's (`HEADLINES`)."""
    frontend = meta.get("settings", {}).get("proposals", "network")
    if frontend not in HEADLINES:
        raise ValueError(f"meta.json: settings.proposals {frontend!r}, expected one of "
                         f"{list(HEADLINES)}")
    return HEADLINES[frontend]


def save_outcomes(directory, tables: dict, meta: dict) -> None:
    """Writes `outcomes.npz` (checked first) and `meta.json`, each replaced atomically
    (`jaxgrasp.files.write_atomic`)."""
    directory = Path(directory)
    check_tables(tables, meta)
    meta = {**meta, "format_version": FORMAT_VERSION}
    write_atomic(directory / OUTCOMES, lambda f: np.savez_compressed(
        f, **{k: np.asarray(tables[k]) for k in ARRAYS}))
    write_meta(directory, meta)


def tables_fingerprint(directory) -> str:
    """A SHA-256 (hex) of what a study of a folder's tables depends on: meta.json's settings,
    model and seeds, and outcomes.npz's bytes. Another build (a seed, a setting, a model) gives
    another fingerprint, a rewrite of the same build the same."""
    directory = Path(directory)
    meta = read_meta(directory)
    digest = hashlib.sha256(json.dumps({k: meta.get(k) for k in ("settings", "model", "seeds")},
                                       sort_keys=True).encode())
    with open(directory / OUTCOMES, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_meta(directory, meta: dict) -> None:
    write_text_atomic(Path(directory) / META, json.dumps(meta, indent=1))


def parse_meta(path: Path) -> dict:
    """The JSON object in `path`; ValueError naming the file when it is not UTF-8, not JSON,
    nested too deep to parse, or not an object."""
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not UTF-8 text ({err.reason} at byte {err.start})") from None
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    except RecursionError:
        raise ValueError(f"{path}: JSON nested too deep to read") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: expected a JSON object, got a {type(meta).__name__}")
    return meta


def is_benchmark_meta(meta: dict) -> bool:
    """Whether a parsed meta.json says it was written by `jaxgrasp benchmark build`."""
    return meta.get("kind") == KIND


def read_meta(directory) -> dict:
    """`meta.json` of a benchmark folder, checked: its kind and format version, `pairs` a list of
    'class:task' strings, `policies` a list of names, `settings` an object.

    Raises:
      FileNotFoundError: no meta.json. ValueError: naming the file and what is wrong.
    """
    path = Path(directory) / META
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (is {directory} a benchmark folder built by "
                                "`jaxgrasp benchmark build`?)")
    meta = parse_meta(path)
    if meta.get("format_version") != FORMAT_VERSION:
        got = meta.get("format_version")
        hint = " (an earlier benchmark: rebuild it with `jaxgrasp benchmark build`)" \
            if isinstance(got, int) and got < FORMAT_VERSION else ""
        raise ValueError(f"{path}: format_version {got!r}, expected {FORMAT_VERSION}{hint}")
    for key, check, what in (
            ("pairs", lambda v: isinstance(v, str) and v.count(":") == 1, "'class:task' strings"),
            ("policies", lambda v: isinstance(v, str), "policy names")):
        values = meta.get(key)
        if not isinstance(values, list) or not all(map(check, values)):
            raise ValueError(f"{path}: {key!r} must be a list of {what}, got {values!r:.80}")
    if not isinstance(meta.get("settings"), dict):
        raise ValueError(f"{path}: missing object 'settings' (the build's settings)")
    return meta


@dataclasses.dataclass(frozen=True)
class Benchmark:
    """A built benchmark folder, loaded and checked (`load_benchmark`): what every command reads
    (run, sweep, tune, report, execute). A path-like: `Path(benchmark)` is its folder.

    Attributes:
      folder: the folder (meta.json, outcomes.npz, episodes/).
      tables: name -> array, as `ARRAYS` names them (E episodes, R views).
      meta: meta.json (pairs, policies, settings, model, seeds, excluded episodes).
    """

    folder: Path
    tables: dict
    meta: dict

    def __fspath__(self) -> str:
        return os.fspath(self.folder)

    @property
    def instance(self) -> np.ndarray:
        """[E] the object instance of each episode (tuning and held-out splits): each episode
        draws its own unless meta.json's "instances" says otherwise."""
        return np.asarray(self.meta.get("instances", np.arange(len(self.tables["pair"]))))


def load_benchmark(directory) -> Benchmark:
    """The `Benchmark` of a built folder, every array checked (`ARRAYS`, `check_table_values`),
    with at least one episode and view.

    Raises:
      FileNotFoundError: no meta.json or outcomes.npz; ValueError: a wrong format version, a
        file that is no readable npz, an array missing, of the wrong shape or dtype, or out of
        range, no episode or view, or meta.json's "instances" not one per episode (the message
        names the file and the array).
    """
    meta = read_meta(directory)
    path = Path(directory) / OUTCOMES
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (the build has not finished: rerun "
                                "`jaxgrasp benchmark build` with the same settings to resume)")
    tables = read_npz(path, "rerun `jaxgrasp benchmark build` with the same settings: it "
                            "assembles the tables again from episodes/")
    check_tables(tables, meta, str(path))
    e, r = tables["ap"].shape
    if e == 0 or r == 0:
        raise ValueError(f"{path}: needs >= 1 episode and view, got {e} x {r}")
    bench = Benchmark(Path(directory), tables, meta)
    if bench.instance.shape != (e,):
        raise ValueError(f"{Path(directory) / META}: 'instances' has {bench.instance.size} "
                         f"entries, expected {e}")
    return bench


def read_npz(path: Path, remedy: str) -> dict:
    """name -> array of every array in the npz file `path` (no pickles); ValueError naming the
    file, what is wrong with it and `remedy` when it is truncated, not an npz, or holds objects."""
    if not zipfile.is_zipfile(path):  # np.load would take it for a pickle, and refuse that
        raise ValueError(f"{path}: damaged or not an npz file (no zip archive); {remedy}")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except ValueError as err:
        if "Object arrays" in str(err):
            raise ValueError(f"{path}: holds object arrays (refused: they would run code when "
                             "loaded)") from None
        raise ValueError(f"{path}: damaged or not an npz file ({err}); {remedy}") from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error, KeyError) as err:
        raise ValueError(f"{path}: damaged or not an npz file ({type(err).__name__}: {err}); "
                         f"{remedy}") from None
