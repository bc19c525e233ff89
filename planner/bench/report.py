"""An interactive, offline HTML report of benchmark episodes and of the demo's episode.

    path = write_benchmark_report('runs/bench')      # runs/bench/report.html (benchmark run --html)
    write_report('demo.html', [demo_episode(result)], 'demo')            # plan --demo --html

One self-contained file that opens from disk with nothing fetched: plotly.js's gl3d bundle
(vendored in `report_assets/` with its MIT licence: 1.7 MB, a third of plotly's full bundle and
twice as fast to open) and `report_assets/report.js` are inlined; the index is embedded as JSON,
each episode as its own JSON block, parsed and drawn when it is opened.

The index lists every episode (pair, protocol, seed, initial view, each policy's headline AP
after n = 2 and 3 views: that of the folder's frontend, `outcomes.headline_table`, as
`planner.bench.results.per_policy` computes them; the oracle's n = 2 on its redrawn view, its
n = 3 none), sortable, filtered
by pair and protocol. An episode shows, in its object frame (mm): the initial cloud coloured by
the affordance field, the target cluster C* (recomputed with `planner.plan_batch` on the stored
planner inputs, at `PolicyConfig().planner` as the build ran Affordance-VP), the ground-truth task
region (toggle; seen or hidden from the initial view), the obstacles, every recorded view coloured
by a per-view term chosen in a menu (`VIEW_TERMS`), each policy's chosen view labelled, and the
candidates of a chosen view as gripper glyphs coloured by score, the task-correct ones outlined;
beside it, the per-view APs and Affordance-VP's and Task-NBV's terms, the chosen views marked.
Where the folder has executed grasps (`jaxgrasp benchmark execute`: DIR/executed/), the chosen
policy's executed grasps after n = 1, 2, 3 views are drawn too, coloured by their outcome in
MuJoCo (`executed.OUTCOME_CLASSES`: task success, held off the task part, failure, collision,
unstable), one legend entry per outcome.

Display subsampling (the report of 4 pairs x 30 episodes stays near 8 MB): at most
`DISPLAY_POINTS` cloud points and `DISPLAY_OBSTACLES` obstacle points per episode, evenly strided
over the valid ones (the stored ones are a random subset already), the region's stored points
(at most `rows.REGION_POINTS`), the stored candidates of each distinct chosen view (at most
`rows.CHOSEN_GRASPS`); positions rounded to 1 mm, unit vectors and terms to 3-4 digits.
"""

from __future__ import annotations

import html
import json
import re
from importlib import resources
from pathlib import Path

import numpy as np

import planner
from jaxgrasp.files import check_out_file, write_text_atomic
from jaxgrasp.models.proposing import EXECUTION_OPENING
from planner.bench import executed, outcomes, policies
from planner.bench.results import per_policy

REPORT_FILE = "report.html"
DISPLAY_POINTS, DISPLAY_OBSTACLES = 1024, 768
#: The arrays only the report reads (format 4 on): the task region and the chosen views' grasps.
REPORT_ARRAYS = tuple(n for n in outcomes.ARRAYS if n.startswith(("region_", "chosen_grasp_")))
#: The planner's loss terms shown per view (`planner.ViewLosses` fields).
LOSS_TERMS = ("orient", "occ", "elev", "total")
#: Menu key -> (label, lower is better), in menu order; the headline's (`render_html`) comes
#: first and colours the views at first.
VIEW_TERMS = {
    "ap_net": ("AP of the network's proposals", False),
    "ap_gt_both": ("AP, both contacts seen", False),
    "ap_gt": ("AP, one contact seen", False),
    "ap": ("candidate AP", False),
    "visible": ("task region seen, initial + this view", False),
    "occluded": ("task region hidden by occluders, this view", True),
    "orient": ("Affordance-VP L_orient", True),
    "occ": ("Affordance-VP L_occ", True),
    "elev": ("Affordance-VP L_elev", True),
    "total": ("Affordance-VP L_nbv", True),
    "rear": ("Task-NBV rear-side gain", False),
    "unknown": ("Task-NBV unknown-space gain", False),
}
#: A gripper glyph in the gripper frame (approach +x, closing +-y; `jaxgrasp.gripper`): fingertip,
#: finger base, other base, other tip, then palm and a short wrist; y scaled by the half opening.
_GLYPH = np.array([[0.03, 1, 0], [-0.03, 1, 0], [-0.03, -1, 0], [0.03, -1, 0],
                   [-0.03, 0, 0], [-0.06, 0, 0]], np.float32)
_ASSETS = "report_assets"


def _numbers(values, digits: int) -> list:
    """Flat list of `values` rounded to `digits` decimals, None where not finite (JSON has no
    NaN)."""
    flat = np.asarray(values, np.float64).reshape(-1)
    return [round(v, digits) if np.isfinite(v) else None for v in flat.tolist()]


def _mm(points) -> list:
    """Flat [x0, y0, z0, x1, ...] integer millimetres of metres `points` [..., 3]."""
    return np.rint(np.asarray(points, np.float64) * 1000).astype(int).reshape(-1).tolist()


def _strided(mask, count: int) -> np.ndarray:
    """Indices of at most `count` of the True entries of `mask`, evenly spread."""
    valid = np.flatnonzero(mask)
    if len(valid) <= count:
        return valid
    return valid[np.linspace(0, len(valid) - 1, count).astype(int)]


def grasp_glyphs(poses, widths) -> np.ndarray:
    """[K, 6, 3] `_GLYPH` points of K grasps in the object frame: poses [K, 3, 4] (rotation |
    centre), widths [K] (m, the opening at the contacts)."""
    local = _GLYPH[None] * np.stack([np.ones_like(widths), widths / 2, np.ones_like(widths)],
                                    -1)[:, None]
    return np.einsum("kij,kpj->kpi", poses[:, :, :3], local) + poses[:, None, :, 3]


def _grasps(row: dict, p: int) -> dict:
    """The JSON of the stored candidates of policy `p`'s first chosen view."""
    keep = row["chosen_grasp_mask"][p]
    glyphs = grasp_glyphs(row["chosen_grasp_poses"][p][keep], row["chosen_grasp_widths"][p][keep])
    return {"glyph": _mm(glyphs), "score": _numbers(row["chosen_grasp_scores"][p][keep], 4),
            "label": row["chosen_grasp_labels"][p][keep].astype(int).tolist(),
            "seen": row["chosen_grasp_seen"][p][keep].astype(int).tolist()}


def episode_record(row: dict, names, target_mask, losses: dict) -> dict:
    """The JSON of one episode's scene.

    Args:
      row: the episode's arrays as `outcomes.ARRAYS` names them, without the E axis (P policies
        `names`; the arrays of `VIEW_TERMS` [R], NaN where not scored).
      target_mask: [N] bool, the planner's C*. losses: `LOSS_TERMS` -> [R].
    """
    shown = _strided(row["mask"], DISPLAY_POINTS)
    near = _strided(row["obstacle_mask"], DISPLAY_OBSTACLES)
    region = row["region_mask"]
    # A row without the network's AP (the demo's) shows none (null).
    views = len(row["view_positions"])
    terms = {**{k: row.get(k, np.full(views, np.nan))
                for k in ("ap_net", "ap_gt_both", "ap_gt", "ap", "visible", "occluded")},
             **losses, "rear": row["task_gains"][0], "unknown": row["task_gains"][1]}
    choice = np.asarray(row["policy_choice"]).astype(int)
    grasps = {}
    for p, view in enumerate(choice[:, 0]):
        grasps.setdefault(str(view), _grasps(row, p))
    return {
        "cloud": _mm(row["points"][shown]), "affordance": _numbers(row["affordance"][shown], 3),
        "target": np.asarray(target_mask)[shown].astype(int).tolist(),
        "cloud_points": int(np.sum(row["mask"])),
        "obstacles": _mm(row["obstacles"][near]),
        "obstacle_points": int(np.sum(row["obstacle_mask"])),
        "region": _mm(row["region_points"][region]),
        "region_seen": row["region_seen_initial"][region].astype(int).tolist(),
        "views": _mm(row["view_positions"]), "initial": int(row["initial_index"]),
        "terms": {k: _numbers(v, 4) for k, v in terms.items()},
        "choice": choice.tolist(), "names": list(names), "grasps": grasps,
    }


def executed_records(folder, tables: dict) -> list[dict | None]:
    """Per episode of the folder's `tables`, the JSON of its executed grasps (every frontend's,
    of its largest `--top`; `executed.load_executed`, checked against the tables), or None where
    none was executed: flat lists
    `glyph` (6 points x 3 mm per grasp, at the full opening), `policy`, `n` (views), `rank`,
    `frontend`, `outcome` (`executed.OUTCOME_CLASSES` index) and `score`."""
    out: list[dict | None] = [None] * len(tables["pair"])
    for frontend in executed.FRONTENDS:
        tops = executed.executed_tops(folder, frontend)
        if not tops:
            continue
        index, record = executed.load_executed(folder, frontend, tops[-1], tables)
        classes = executed.outcome_class(record["outcome"], record["task_success"],
                                         record["outcome_names"])
        for i, e in enumerate(index.tolist()):
            ran = classes[i] >= 0                                             # [P, V, K]
            policy, n, rank = np.nonzero(ran)
            poses = record["poses"][i][ran]
            glyphs = grasp_glyphs(poses, np.full(len(poses), EXECUTION_OPENING, np.float32))
            got = out[e] = out[e] or {k: [] for k in ("glyph", "policy", "n", "rank", "frontend",
                                                      "outcome", "score")}
            got["glyph"] += _mm(glyphs)
            got["policy"] += policy.tolist()
            got["n"] += (n + 1).tolist()
            got["rank"] += (rank + 1).tolist()
            got["frontend"] += [frontend] * len(poses)
            got["outcome"] += classes[i][ran].tolist()
            got["score"] += _numbers(record["score"][i][ran], 4)
    return out


def _plan(points, affordance, mask, obstacles, obstacle_mask, views):
    """(target_mask [E, N], `LOSS_TERMS` -> [E, R]) of the planner on E stored scenes."""
    plan = planner.plan_batch(planner.Scene(points, affordance, mask, obstacles, obstacle_mask),
                              views, policies.PolicyConfig().planner)
    return (np.asarray(plan.target_mask),
            {k: np.asarray(getattr(plan.losses, k)) for k in LOSS_TERMS})


def benchmark_episodes(tables: dict, meta: dict, source: str = "",
                       executed_grasps=None) -> list[dict]:
    """(index entry, scene record) of every episode of a benchmark folder's tables;
    `executed_grasps` (`executed_records`, per episode) adds each episode's executed grasps."""
    target, losses = _plan(*(tables[k] for k in ("points", "affordance", "mask", "obstacles",
                                                 "obstacle_mask", "view_positions")))
    metrics = per_policy(tables, meta)
    headline = outcomes.headline_table(meta)
    names = meta["policies"]
    protocol = meta.get("settings", {}).get("protocol", "?")
    episodes = []
    for e in range(len(tables["pair"])):
        row = {k: tables[k][e] for k in outcomes.ARRAYS}
        entry = {"pair": meta["pairs"][int(row["pair"])], "protocol": protocol,
                 "seed": int(row["episode_seed"]), "initial": int(row["initial_index"]),
                 "source": source,
                 "ap": [_numbers([metrics[f"{headline}_n2"][n][e],
                                  metrics[f"{headline}_n3"][n][e]], 3) for n in names]}
        rec = episode_record(row, names, target[e], {k: v[e] for k, v in losses.items()})
        if executed_grasps is not None and executed_grasps[e] is not None:
            rec["executed"] = executed_grasps[e]
        episodes.append((entry, rec))
    return episodes


def demo_episode(result) -> tuple[dict, dict]:
    """(index entry, scene record) of a `planner.bench.demo.DemoResult` run with
    `DemoOptions(report=True)` (ValueError otherwise)."""
    row, o = result.row, result.options
    if row is None:
        raise ValueError("demo_episode: the demo kept no outcome row; run it with "
                         "DemoOptions(report=True)")
    target, losses = _plan(*(row[k][None] for k in ("points", "affordance", "mask", "obstacles",
                                                    "obstacle_mask", "view_positions")))
    choice = row["policy_choice"][:, 0]
    entry = {"pair": f"{o.class_name}:{o.task}", "protocol": o.protocol, "seed": o.seed,
             "initial": int(row["initial_index"]), "source": "demo",
             "ap": [_numbers([row["ap_gt_both"][c], np.nan], 3) for c in choice]}
    return entry, episode_record(row, list(result.policies), target[0],
                                 {k: v[0] for k, v in losses.items()})


def _asset(name: str) -> str:
    return resources.files("planner.bench").joinpath(_ASSETS, name).read_text("utf-8")


def _json_block(value) -> str:
    """JSON safe inside a <script> element (no '<' that could end it or open a comment)."""
    return json.dumps(value, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")


def render_html(episodes, title: str, note: str = "", headline: str = "ap_gt_both") -> str:
    """The report's HTML: `episodes` (index entry, scene record) pairs, all of the same policies
    (those of the first record), under `title`, `note` a line of text below it; `headline` the
    AP table (a `VIEW_TERMS` key) of the index's AP columns, first in the menu of view terms."""
    if not episodes:
        raise ValueError("report: no episode to show")
    names = episodes[0][1]["names"]
    index = {"title": title, "note": note,
             **({"outcome_classes": [{"label": label, "colour": colour}
                                     for label, colour in executed.OUTCOME_CLASSES]}
                if any("executed" in rec for _, rec in episodes) else {}),
             "policies": [{"name": n, "title": policies.entry(n).title} for n in names],
             "headline": headline,
             "terms": [{"key": k, "label": label + (" (headline)" if k == headline else ""),
                        "lower_better": low}
                       for k, (label, low) in sorted(VIEW_TERMS.items(),
                                                     key=lambda item: item[0] != headline)],
             "episodes": [entry for entry, _ in episodes]}
    blocks = "\n".join(f'<script type="application/json" id="episode-{i}">{_json_block(rec)}'
                       "</script>" for i, (_, rec) in enumerate(episodes))
    values = {"TITLE": html.escape(title), "PLOTLY": _asset("plotly-gl3d.min.js"),
              "SCRIPT": _asset("report.js"), "INDEX": _json_block(index), "EPISODES": blocks}
    # One pass over the template: nothing inserted is searched for placeholders again.
    return re.sub(r"<!--([A-Z]+)-->", lambda m: values[m[1]], _asset("report.html"))


def write_report(path, episodes, title: str, note: str = "", argument: str = "--html",
                 headline: str = "ap_gt_both") -> Path:
    """Writes `render_html(...)` to `path` (atomically); ValueError naming `argument` when `path`
    is a folder or cannot be written."""
    check_out_file(path, argument, "report.html")
    write_text_atomic(path, render_html(episodes, title, note, headline))
    return Path(path)


def write_benchmark_report(folder, path=None) -> Path:
    """Writes the report of a benchmark folder to `path` (default FOLDER/report.html).

    Raises:
      FileNotFoundError: no meta.json or outcomes.npz. ValueError: an earlier format, a report
        array missing (rebuild the folder), or `path` a folder or not writable.
    """
    folder = Path(folder)
    path = folder / REPORT_FILE if path is None else Path(path)
    check_out_file(path, "--html", "report.html")
    bench = outcomes.load_benchmark(folder)
    tables, meta = bench.tables, bench.meta
    model = meta.get("model")
    scores = (model.get("source") or model.get("path")) if isinstance(model, dict) else model
    settings = meta.get("settings", {})
    headline = outcomes.headline_table(meta)
    note = (f"{len(tables['pair'])} episodes of {len(meta['pairs'])} pairs, protocol "
            f"{settings.get('protocol', '?')}, {tables['view_positions'].shape[1]} recorded views; "
            f"frontend: {settings.get('proposals', 'network')} (the AP columns: {headline}; the "
            f"oracle's n = 2 on its view drawn again); scores: {scores}")
    grasps = None
    if (folder / executed.EXECUTED).is_dir():
        grasps = executed_records(folder, tables)
        note += "; executed grasps coloured by their outcome in MuJoCo"
    # A name with bytes that are no UTF-8 (kept by Python as surrogates) is shown with U+FFFD.
    name = folder.name.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    return write_report(path, benchmark_episodes(tables, meta, name, grasps),
                        f"benchmark {name}", note, headline=headline)
