"""`jaxgrasp benchmark run DIR`: a built benchmark's tables, by lookup (no rendering, no model).

    results = run_benchmark('runs/bench')        # -> BenchmarkResults; writes results.json, PNG
    results.stats['ap_n2']['affordance_vp']['cup:drink'].mean
    print(results.format())

Per pair and policy, means over episodes with bootstrap 95 % intervals (episodes resampled with
replacement within the pair): the seen-grasp AP (the headline) and the one-contact AP against the
episode's ground-truth grasps (`planner.bench.scoring.ground_truth_ap`, docs/benchmark.md) and
the candidate AP after n = 1, 2, 3 views (the paper's Table III), with AP 0
for a cloud without a task-correct candidate, and the same over the clouds that have one; the share
of a policy's clouds without any; the rate at which the top-scored grasp is task-correct after one
planned view (Table IV); the same two under the fixed-grasp protocol; the share of the task region
seen; and each policy's decision time. Per pair, the instrument itself: the share of all
(episode, view) cells without a task-correct candidate, the candidates per cloud, what the initial
view sees and what occluders hide of it. The paper's numbers stand beside its four pairs.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from jaxgrasp.files import write_text_atomic
from planner.bench import outcomes
from planner.bench.policies import entry

BOOTSTRAP = 2000
#: metric -> the outcome table it looks up after one planned view (n = 2).
_AFTER_ONE_VIEW = {"ap_gt_n2": "ap_gt", "ap_gt_both_n2": "ap_gt_both",
                   "ap_n2": "ap", "top_correct_n2": "top_correct", "ap_fixed_n2": "ap_fixed",
                   "top_correct_fixed_n2": "top_correct_fixed", "visible_n2": "visible"}
METRICS = ("ap_gt_both_n1", "ap_gt_both_n2", "ap_gt_both_n3", "ap_gt_n1", "ap_gt_n2", "ap_gt_n3",
           "ap_n1", "ap_n2", "ap_n3", "ap_pos_n1", "ap_pos_n2", "ap_pos_n3", "no_positive_n2",
           "top_correct_n2", "ap_fixed_n2", "top_correct_fixed_n2", "visible_n2")
MEAN_OF_PAIRS = "mean of pairs"
#: The paper's Table III (SPEC section 8): mAP x 100 of its four pairs, initial view and one
#: planned view.
PAPER = {
    "initial": {"pan:pour": 39.27, "watering_can:dispense": 46.70, "brush:brush": 19.56,
                "cup:drink": 14.67},
    "affordance_vp": {"pan:pour": 98.42, "watering_can:dispense": 70.28, "brush:brush": 76.10,
                      "cup:drink": 50.16},
    "GauSS-MI": {"pan:pour": 76.59, "watering_can:dispense": 65.29, "brush:brush": 50.49,
                 "cup:drink": 33.35},
    "Active-NGF": {"pan:pour": 82.95, "watering_can:dispense": 67.89, "brush:brush": 50.83,
                   "cup:drink": 22.21},
}
#: Per pair, what the instrument itself shows (policy-free), in the order printed.
INSTRUMENT = ("no_positive_cells", "candidates", "ap_gt_initial", "ap_gt_spread", "ap_initial",
              "visible_initial",
              "occluded_initial", "occluders")


class Interval(NamedTuple):
    """A mean and its percentile bootstrap 95 % interval over n values."""

    mean: float
    lo: float
    hi: float
    n: int


class DecisionTime(NamedTuple):
    """A policy's decision time (s) over all its decisions: median and max."""

    median: float
    max: float


def bootstrap_interval(values, rng: np.random.Generator | int = 0,
                       resamples: int = BOOTSTRAP) -> Interval:
    """The mean of `values` [K] (NaN dropped) and the 2.5 / 97.5 percentiles of the means of
    `resamples` resamples drawn from `rng` (a generator, advanced, or a seed); NaN fields and
    n = 0 when no value is left."""
    v = np.asarray(values, np.float64)
    v = v[~np.isnan(v)]
    if len(v) == 0:
        return Interval(float("nan"), float("nan"), float("nan"), 0)
    means = v[np.random.default_rng(rng).integers(0, len(v), (resamples, len(v)))].mean(1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return Interval(float(v.mean()), float(lo), float(hi), int(len(v)))


@dataclasses.dataclass(frozen=True)
class BenchmarkResults:
    """The statistics of a built benchmark (`results.json` holds all but `settings`, `model`).

    Attributes:
      pairs: 'class:task' names; policies: policy names, in table order (meta.json's).
      settings, model: meta.json's record of the build.
      stats: metric (`METRICS`) -> policy -> pair -> `Interval` over that pair's episodes.
      mean_of_pairs: metric -> policy -> the mean of the pair means (NaN pairs left out).
      seconds: policy -> `DecisionTime` over every decision of the build.
      instrument: pair -> `INSTRUMENT` name -> mean over the pair's episodes (cells, for
        no_positive_cells and candidates).
    """

    pairs: tuple[str, ...]
    policies: tuple[str, ...]
    settings: dict
    model: dict
    stats: dict
    mean_of_pairs: dict
    seconds: dict
    instrument: dict

    def format(self, views_n: int = 3) -> str:
        """The printed tables (`views_n` = the largest n of the AP tables, 1, 2 or 3)."""
        if views_n not in (1, 2, 3):
            raise ValueError(f"views_n: expected 1, 2 or 3, got {views_n!r}")
        return _format(self, views_n)

    def to_json(self) -> dict:
        """The content of results.json: {'pairs', 'policies', 'results'}."""
        out: dict = {}
        for metric, by_policy in self.stats.items():
            out[metric] = {}
            for name, row in by_policy.items():
                out[metric][name] = {p: row[p]._asdict() for p in self.pairs}
                out[metric][name][MEAN_OF_PAIRS] = {"mean": self.mean_of_pairs[metric][name],
                                                    "n": len(self.pairs)}
        out["seconds"] = {name: t._asdict() for name, t in self.seconds.items()}
        return {"pairs": list(self.pairs), "policies": list(self.policies), "results": out,
                "instrument": self.instrument}

    @staticmethod
    def from_json(data: dict, meta: dict) -> BenchmarkResults:
        """Inverse of `to_json`, with the settings and model of the folder's `meta`."""
        results = data["results"]
        stats = {m: {name: {p: Interval(**row[p]) for p in data["pairs"]}
                     for name, row in by_policy.items()}
                 for m, by_policy in results.items() if m != "seconds"}
        mean_of_pairs = {m: {name: row[MEAN_OF_PAIRS]["mean"] for name, row in by_policy.items()}
                         for m, by_policy in results.items() if m != "seconds"}
        seconds = {name: DecisionTime(**t) for name, t in results["seconds"].items()}
        return BenchmarkResults(tuple(data["pairs"]), tuple(data["policies"]), meta["settings"],
                                meta["model"], stats, mean_of_pairs, seconds, data["instrument"])


def per_policy(tables: dict, meta: dict) -> dict:
    """metric -> policy -> [E] float values (NaN where a policy did not run)."""
    e = np.arange(len(tables["pair"]))
    metrics: dict = {m: {} for m in METRICS}
    for p, name in enumerate(meta["policies"]):
        first = tables["policy_choice"][:, p, 0]
        policy = entry(name)
        moved = policy.takes_a_view
        for metric, array in _AFTER_ONE_VIEW.items():
            if policy.needs_view_outcomes:      # the oracle: each table's own best view
                metrics[metric][name] = _best_other_view(tables[array], tables["initial_index"])
                continue
            metrics[metric][name] = (tables[array][e, first] if moved
                                     else tables[f"{array}_initial"]).astype(np.float64)
        for ap in ("ap", "ap_gt", "ap_gt_both"):
            metrics[f"{ap}_n1"][name] = tables[f"{ap}_initial"].astype(np.float64)
            metrics[f"{ap}_n3"][name] = (tables[f"{ap}_step3"][:, p] if moved
                                         else tables[f"{ap}_initial"]).astype(np.float64)
        positive = {1: tables["num_positive_initial"],
                    2: tables["num_positive"][e, first] if moved
                    else tables["num_positive_initial"],
                    3: tables["num_positive_step3"][:, p] if moved
                    else tables["num_positive_initial"]}
        for n, count in positive.items():
            # -1: the policy did not run that step.
            metrics[f"ap_pos_n{n}"][name] = np.where(count > 0, metrics[f"ap_n{n}"][name], np.nan)
        metrics["no_positive_n2"][name] = (positive[2] == 0).astype(np.float64)
    return metrics


def _best_other_view(table, initial) -> np.ndarray:
    """[E] the best value of `table` [E, R] over each episode's views but its initial one."""
    values = np.asarray(table, np.float64).copy()
    values[np.arange(len(values)), initial] = -np.inf
    return values.max(1)


def instrument(tables: dict, meta: dict) -> dict:
    """pair -> `INSTRUMENT` name -> mean over the pair's episodes (or their view cells)."""
    out = {}
    for i, pair in enumerate(meta["pairs"]):
        rows = tables["pair"] == i
        out[pair] = {
            "no_positive_cells": float(np.mean(tables["num_positive"][rows] == 0)),
            "candidates": float(np.mean(tables["num_candidates"][rows])),
            "ap_gt_initial": float(np.mean(tables["ap_gt_initial"][rows])),
            "ap_gt_spread": float(np.mean(tables["ap_gt"][rows].std(1))),
            "ap_initial": float(np.mean(tables["ap_initial"][rows])),
            "visible_initial": float(np.mean(tables["visible_initial"][rows])),
            "occluded_initial": float(np.mean(tables["occluded_initial"][rows])),
            "occluders": float(np.mean(tables["num_occluders"][rows])),
        } if rows.any() else {k: float("nan") for k in INSTRUMENT}
    return out


def summarize(tables: dict, meta: dict, seed: int = 0) -> BenchmarkResults:
    """The `BenchmarkResults` of outcome tables; the bootstrap draws from one generator of `seed`,
    metric by metric, policy by policy, pair by pair."""
    rng = np.random.default_rng(seed)
    pairs = tuple(meta["pairs"])
    stats: dict = {}
    mean_of_pairs: dict = {}
    for metric, by_policy in per_policy(tables, meta).items():
        stats[metric], mean_of_pairs[metric] = {}, {}
        for name, values in by_policy.items():
            row = {pair: bootstrap_interval(values[tables["pair"] == i], rng)
                   for i, pair in enumerate(pairs)}
            stats[metric][name] = row
            means = [row[p].mean for p in pairs if row[p].n]
            mean_of_pairs[metric][name] = float(np.mean(means)) if means else float("nan")
    seconds = tables["policy_seconds"].astype(np.float64)
    times = {name: DecisionTime(float(np.nanmedian(seconds[:, p])), float(np.nanmax(seconds[:, p])))
             for p, name in enumerate(meta["policies"])}
    return BenchmarkResults(pairs, tuple(meta["policies"]), meta["settings"], meta["model"],
                            stats, mean_of_pairs, times, instrument(tables, meta))


def _table(headers, rows) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headers)]
    lines = ["| " + " | ".join(h.ljust(w) for h, w in zip(headers, widths)) + " |",
             "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    lines += ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |" for r in rows]
    return "\n".join(lines)


def _cell(stat: Interval, scale: float = 100.0) -> str:
    if stat.n == 0 or np.isnan(stat.mean):
        return "-"
    return f"{scale * stat.mean:.1f} [{scale * stat.lo:.1f}, {scale * stat.hi:.1f}]"


def _mean_cell(mean: float, scale: float = 100.0) -> str:
    return "-" if np.isnan(mean) else f"{scale * mean:.1f}"


SECTIONS = (
    ("ap_gt_both_n{n}", "seen-grasp AP x 100 after n = {n} views (the headline: the ranked "
                        "candidates against the episode's ground-truth task grasps, a candidate "
                        "task-correct only when both its contacts were observed), bootstrap 95 % "
                        "interval"),
    ("ap_gt_n{n}", "one-contact AP x 100 after n = {n} views (the same, one observed contact "
                   "enough: the mesh supplies the second finger)"),
    ("ap_n{n}", "mean AP x 100 of the candidates alone after n = {n} views (anchored at observed "
                "contacts; AP 0 where a cloud has no task-correct candidate)"),
    ("ap_pos_n{n}", "mean AP x 100 after n = {n} views over the clouds with a task-correct "
                    "candidate"),
    ("no_positive_n2", "clouds without a task-correct candidate after one planned view, %"),
    ("top_correct_n2", "top-scored grasp task-correct after one planned view, % (Table IV analog)"),
    ("ap_fixed_n2", "mean AP x 100 after one planned view, fixed grasps sampled on the mesh"),
    ("top_correct_fixed_n2", "top-scored fixed grasp task-correct after one planned view, %"),
    ("visible_n2", "task region seen after one planned view, %"),
)


def _paper_rows(metric: str, pairs) -> list[list[str]]:
    """The paper's rows (its four pairs; '-' elsewhere) for the AP tables of n = 1 and 2."""
    names = {"ap_gt_both_n1": ("initial",),
             "ap_gt_both_n2": ("affordance_vp", "GauSS-MI", "Active-NGF"),
             "ap_gt_n1": ("initial",), "ap_gt_n2": ("affordance_vp", "GauSS-MI", "Active-NGF"),
             "ap_n1": ("initial",), "ap_n2": ("affordance_vp", "GauSS-MI", "Active-NGF")}
    rows = []
    for name in names.get(metric, ()):
        values = [PAPER[name].get(p) for p in pairs]
        if any(v is not None for v in values):
            title = entry(name).title if name in ("initial", "affordance_vp") else name
            rows.append([f"paper: {title}"] + ["-" if v is None else f"{v:.1f}" for v in values]
                        + ["-"])
    return rows


def _instrument_table(r: BenchmarkResults) -> str:
    headers = ["pair", "no positive, % of cells", "candidates per cloud",
               "initial one-contact AP", "its s.d. over views", "initial candidate AP",
               "initial view sees, %", "occluders hide, %", "occluders"]
    scale = {"candidates": 1.0, "occluders": 1.0}
    rows = [[p] + [f"{scale.get(k, 100.0) * r.instrument[p][k]:.1f}" for k in INSTRUMENT]
            for p in r.pairs]
    return "\nthe instrument per pair (policy-free)\n" + _table(headers, rows)


def _format(r: BenchmarkResults, views_n: int) -> str:
    headers = ["policy", *r.pairs, MEAN_OF_PAIRS]
    blocks = [f"benchmark: {len(r.pairs)} pairs, settings {json.dumps(r.settings)}",
              f"model: {json.dumps(r.model)}", _instrument_table(r)]
    for key, title in SECTIONS:
        for n in (range(1, views_n + 1) if "{n}" in key else [None]):
            metric = key.format(n=n) if n else key
            # n = 1 is the initial view for every policy: the rows that take no view say it.
            shown = [name for name in r.stats[metric]
                     if not metric.endswith("n1") or not entry(name).takes_a_view]
            rows = [[entry(name).title] + [_cell(r.stats[metric][name][p]) for p in r.pairs]
                    + [_mean_cell(r.mean_of_pairs[metric][name])] for name in shown]
            rows += _paper_rows(metric, r.pairs)
            blocks.append(f"\n{title.format(n=n)}\n{_table(headers, rows)}")
    rows = [[entry(name).title, f"{1e3 * t.median:.1f}", f"{1e3 * t.max:.0f}"]
            for name, t in r.seconds.items()]
    blocks.append("\ndecision time per view over all decisions, ms (the max includes the first "
                  "call's compilation)\n" + _table(["policy", "median ms", "max ms"], rows))
    return "\n".join(blocks)


def run_benchmark(folder: str | os.PathLike, figure: bool = True,
                  seed: int = 0) -> BenchmarkResults:
    """The `BenchmarkResults` of a built folder (a path or a `Benchmark`, bootstrap `seed`);
    writes FOLDER/results.json and, with `figure`, FOLDER/benchmark.png.

    Raises:
      ValueError: a folder whose tables do not load (the message names the array).
      FileNotFoundError: no meta.json or outcomes.npz.
    """
    folder = Path(folder)
    tables, meta = outcomes.load_outcomes(folder)
    results = summarize(tables, meta, seed)
    write_text_atomic(folder / outcomes.RESULTS, json.dumps(results.to_json(), indent=1))
    if figure:
        from planner.bench.figures import draw_benchmark

        draw_benchmark(results, folder / outcomes.FIGURE)
    return results
