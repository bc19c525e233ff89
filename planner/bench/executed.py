"""The executed grasps of a benchmark folder (`planner.bench.execution` writes them) and Table IV.

    index, record = load_executed('runs/bench', 'network')    # episodes [E'], name -> [E', ...]
    print(table_iv('runs/bench'))                             # every frontend executed

One file per frontend, `--top` K and episode e: `DIR/executed/{frontend}-top{K}-episode{e:05d}.npz`
(`episode_file`), whose arrays (`RECORD`) have the axes P (the folder's policies), V = 3 (n = 1, 2,
3 views: the initial view, then the policy's first and second planned views) and K (the grasps in
score order). Reading them needs no simulator: the outcome names are stored with the codes.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from jaxgrasp.files import write_text_atomic
from planner.bench import outcomes, policies, results

__all__ = ["EXECUTED", "FRONTENDS", "NOT_RUN", "NO_GRASP", "OUTCOME_CLASSES", "RECORD",
           "check_record", "episode_file", "executed_tops", "load_executed", "outcome_class",
           "policy_views", "read_record", "table_iv", "views_array", "write_table_iv"]

#: The folder of the per-episode files, inside the benchmark folder.
EXECUTED = "executed"
#: The frontends that propose the executed grasps: the proposal network, the mesh rule.
FRONTENDS = ("network", "mesh")
#: The outcome of a rank that got no grasp (the cloud offered fewer): a failed trial.
NO_GRASP = -1
#: The outcome of a cell that was not run (the oracle has no n = 3): no trial.
NOT_RUN = -2
#: Views per executed policy: n = 1, 2, 3.
NUM_VIEWS = 3
#: name -> (shape, dtype) of an episode file's arrays.
RECORD = {
    # The simulator's outcome code (`outcome_names` names them), NO_GRASP or NOT_RUN.
    "outcome": (("P", "V", "K"), np.int8),
    "success": (("P", "V", "K"), bool), "task_success": (("P", "V", "K"), bool),
    "slip": (("P", "V", "K"), np.float32), "slip_angle": (("P", "V", "K"), np.float32),
    "force": (("P", "V", "K"), np.float32),
    # The frontend's scorer's score, and the gripper-to-object pose without its last row, in the
    # object frame of the tables' points (origin: the initial view's target mean).
    "score": (("P", "V", "K"), np.float32), "poses": (("P", "V", "K", 3, 4), np.float32),
    # The recorded views fused into each cloud, -1 padded, and the episode's seed: a file is
    # checked against the tables by both (`check_record`).
    "views": (("P", "V", 3), np.int32), "episode_seed": ((), np.int64),
    "outcome_names": (("O",), str),
}
#: The report's outcome classes: (label, colour), in legend order (`outcome_class`).
OUTCOME_CLASSES = (("task success", "#1a9641"), ("held, off the task part", "#2c7bb6"),
                   ("failure (slipped or dropped)", "#fdae61"), ("collision", "#d7191c"),
                   ("unstable", "#8e44ad"))
_FILE = re.compile(r"(?P<frontend>[a-z]+)-top(?P<top>\d+)-episode(?P<episode>\d+)\.npz")


def episode_file(directory, frontend: str, top: int, e: int) -> Path:
    """The file of episode `e`'s executed grasps."""
    return Path(directory) / EXECUTED / f"{frontend}-top{top}-episode{e:05d}.npz"


def policy_views(tables: dict, e: int) -> list[list[tuple | None]]:
    """[P][n - 1] the sorted recorded views that policy p of episode `e` has fused after n = 1,
    2, 3 views (None where it took no second view)."""
    initial = int(tables["initial_index"][e])
    out = []
    for first, second in np.asarray(tables["policy_choice"][e]).tolist():
        n2 = tuple(sorted({initial, first}))
        out.append([(initial,), n2, tuple(sorted({*n2, second})) if second >= 0 else None])
    return out


def views_array(views) -> np.ndarray:
    """[P, V, 3] int32 of `policy_views`' lists, -1 padded."""
    out = np.full((len(views), NUM_VIEWS, 3), -1, np.int32)
    for p, row in enumerate(views):
        for n, v in enumerate(row):
            if v is not None:
                out[p, n, :len(v)] = v
    return out


def check_record(record: dict, tables: dict, e: int, path) -> None:
    """ValueError naming `path` unless the record is of episode `e` of these tables (its seed and
    its policies' views): a file left from an earlier build of the folder."""
    if (int(record["episode_seed"]) != int(tables["episode_seed"][e])
            or not np.array_equal(record["views"], views_array(policy_views(tables, e)))):
        raise ValueError(f"{path}: executed for another build of this folder (its episode seed or "
                         f"views differ from episode {e}'s); delete {Path(path).parent} and run "
                         "`jaxgrasp benchmark execute` again")


def executed_tops(directory, frontend: str) -> list[int]:
    """The `--top` values that `frontend` has episode files of, ascending."""
    folder = Path(directory) / EXECUTED
    found = {int(m["top"]) for p in (folder.iterdir() if folder.is_dir() else ())
             if (m := _FILE.fullmatch(p.name)) and m["frontend"] == frontend}
    return sorted(found)


def load_executed(directory, frontend: str, top: int = 1,
                  tables: dict | None = None) -> tuple[np.ndarray, dict]:
    """(episode indices [E'] ascending, name -> [E', ...] arrays of `RECORD`) of the executed
    episodes of `frontend` at `top`, each checked against `tables` when given (`check_record`);
    `outcome_names` is the first file's [O]."""
    folder = Path(directory) / EXECUTED
    found = sorted((int(m["episode"]), p) for p in (folder.iterdir() if folder.is_dir() else ())
                   if (m := _FILE.fullmatch(p.name)) and m["frontend"] == frontend
                   and int(m["top"]) == top)
    arrays: dict = {}
    for e, path in found:
        record = read_record(path)
        if tables is not None:
            if e >= len(tables["pair"]):
                raise ValueError(f"{path}: episode {e}, but the folder's tables hold "
                                 f"{len(tables['pair'])}; delete {path.parent} and run "
                                 "`jaxgrasp benchmark execute` again")
            check_record(record, tables, e, path)
        for name in RECORD:
            arrays.setdefault(name, []).append(record[name])
    stacked = {n: np.stack(v) for n, v in arrays.items()}
    if found:
        stacked["outcome_names"] = stacked["outcome_names"][0]
    return np.array([e for e, _ in found], np.int64), stacked


def read_record(path) -> dict:
    """The arrays of one episode file; ValueError naming it when damaged or of an earlier
    version (an array of `RECORD` missing)."""
    record = outcomes.read_npz(Path(path), "delete it and run `jaxgrasp benchmark execute` again")
    for name in RECORD:
        if name not in record:
            raise ValueError(f"{path}: missing array {name!r} (an earlier execution's file: "
                             "delete it and run `jaxgrasp benchmark execute` again)")
    return record


def outcome_class(outcome, task_success, names) -> np.ndarray:
    """The `OUTCOME_CLASSES` index of each executed grasp (-1 where none ran): outcome codes and
    task successes of one shape, `names` the codes' names."""
    names = list(names)
    outcome = np.asarray(outcome)
    held = outcome == names.index("held")
    out = np.full(outcome.shape, -1, np.int8)
    out[np.isin(outcome, [names.index("slipped"), names.index("dropped")])] = 2
    out[outcome == names.index("collision")] = 3
    out[outcome == names.index("unstable")] = 4
    out[held] = np.where(np.asarray(task_success)[held], 0, 1)
    return out


def _rows(meta: dict) -> list[tuple[int, str, int]]:
    """(policy index, label, view index) of the table rows: the initial view (n = 1), every
    policy that takes a view after one planned view (n = 2), then those that take a second one
    after two (n = 3: not the oracle)."""
    names = meta["policies"]
    if "initial" not in names:
        raise ValueError("meta.json: the policies lack 'initial' (its row is the initial view)")
    takes = [p for p, n in enumerate(names) if policies.entry(n).takes_a_view]
    again = [p for p in takes if not policies.entry(names[p]).needs_view_outcomes]
    return ([(names.index("initial"), "initial view", 0)] + [(p, names[p], 1) for p in takes]
            + [(p, names[p], 2) for p in again])


def _grid(meta: dict, pair: np.ndarray, trial: np.ndarray, cell) -> list[str]:
    """Markdown rows: per table row (`_rows`) and pair, then all pairs, `cell(values, selected)`
    of the top grasp; `trial` [E', P, V] bool."""
    head = "| policy | n | " + " | ".join(meta["pairs"]) + " | all |"
    lines = [head, "|" + " --- |" * (len(meta["pairs"]) + 3)]
    for p, label, v in _rows(meta):
        cells = []
        for q in [*range(len(meta["pairs"])), None]:
            sel = trial[:, p, v] if q is None else trial[:, p, v] & (pair == q)
            cells.append(cell(p, v, sel))
        lines.append(f"| {label} | {v + 1} | " + " | ".join(cells) + " |")
    return lines


def _frontend_table(meta: dict, pair: np.ndarray, record: dict, frontend: str, top: int) -> str:
    outcome = record["outcome"][..., 0]                                         # [E', P, V]
    trial = outcome != NOT_RUN
    task, held = record["task_success"][..., 0], record["success"][..., 0]

    def count(values):
        return lambda p, v, sel: f"{int(values[sel, p, v].sum())}/{int(sel.sum())}"

    def rate(p, v, sel):
        iv = results.bootstrap_interval(task[sel, p, v].astype(np.float64))
        return "-" if iv.n == 0 else f"{iv.mean:.2f} [{iv.lo:.2f}, {iv.hi:.2f}]"

    classes = outcome_class(outcome, task, record["outcome_names"])
    kinds = [label for label, _ in OUTCOME_CLASSES] + ["no grasp"]
    counts = ["| policy | n | " + " | ".join(kinds) + " |", "|" + " --- |" * (len(kinds) + 2)]
    for p, label, v in _rows(meta):
        sel = trial[:, p, v]
        got = [int(np.sum(classes[sel, p, v] == c)) for c in range(len(OUTCOME_CLASSES))]
        got.append(int(np.sum(outcome[sel, p, v] == NO_GRASP)))
        counts.append(f"| {label} | {v + 1} | " + " | ".join(map(str, got)) + " |")
    episodes = len(outcome)
    return "\n".join([
        (f"## Frontend {frontend}: the top grasp of each policy ({episodes} episodes, "
         f"executed top {top})"), "",
        ("Task successes / trials (the paper's Table IV: held, every finger contact on the "
         "task's parts; a cloud without a grasp is a failed trial)"), "",
        *_grid(meta, pair, trial, count(task)), "",
        "Task success rates with bootstrap 95 % intervals over episodes", "",
        *_grid(meta, pair, trial, rate), "",
        "Successes (held, on any part) / trials", "",
        *_grid(meta, pair, trial, count(held)), "",
        "Outcomes of the top grasp, all pairs", "", *counts])


def table_iv(directory, top: int = 1, frontends=FRONTENDS) -> str:
    """Markdown: for each of `frontends` with executed episodes at `top`, Table IV of the top
    grasp (`_frontend_table`): task successes / trials per pair and policy at n = 1, 2, 3, the
    rates with bootstrap 95 % intervals, plain successes, and the outcome counts."""
    bench = outcomes.load_benchmark(directory)
    tables, meta = bench.tables, bench.meta
    parts = []
    for frontend in frontends:
        index, record = load_executed(directory, frontend, top, tables)
        if len(index):
            pair = np.asarray(tables["pair"])[index]
            parts.append(_frontend_table(meta, pair, record, frontend, top))
    return "\n\n".join(parts) if parts else f"no executed episodes (top {top})"


def write_table_iv(directory, top: int = 1) -> Path:
    """Writes `table_iv(directory, top)` to DIR/executed/table_iv-top{top}.md (atomically)."""
    path = Path(directory) / EXECUTED / f"table_iv-top{top}.md"
    write_text_atomic(path, table_iv(directory, top) + "\n")
    return path
