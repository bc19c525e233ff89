"""`jaxgrasp benchmark run DIR`: a built benchmark's tables, by lookup (no rendering, no model).

    results = run_benchmark('runs/bench')        # -> BenchmarkResults; writes results.json, PNG
    results.stats['ap_net_n2']['affordance_vp']['cup:drink'].mean
    print(results.format())

Per pair and policy, means over episodes with bootstrap 95 % intervals (episodes resampled with
replacement within the pair) after n = 1, 2, 3 views: the headline AP, the AP of the build's
frontend (`outcomes.headline_table`: the proposal network's, `ap_net`, by default) against the
episode's ground-truth task grasps; the two mesh rules that bound it (`ap_gt_both`: both contacts
observed, `ap_gt`: one, the mesh supplies the other; docs/benchmark.md); the candidate AP (the
paper's Table III), with AP 0 for a cloud without a task-correct candidate, and the same over the
clouds that have one; the share of a policy's clouds without any; the share of the network's
proposals that are valid after one planned view; the rate at which the top-scored grasp is
task-correct after one planned view (Table IV); the same two under the fixed-grasp protocol; the
share of the task region seen; and each policy's decision time. The oracle is scored on its view
drawn again (the `*_redraw` arrays: the best of one noisy draw would carry the winner's curse), so
it has no n = 3 value and no n = 2 value of the tables that were not redrawn.

Paired statistics of the headline after n = 2 and 3 views (`paired_differences`): every planner
minus the best baseline and minus 'opposite', and Affordance-VP minus the random view's exact
expectation, with stratified bootstrap intervals. Per pair, the instrument itself: the share of
all (episode, view) cells without a task-correct candidate, the candidates per cloud, what the
initial view sees and what occluders hide of it; and the episodes the build excluded (meta.json's
"excluded"). The paper's numbers stand beside its four pairs.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from jaxgrasp.files import write_text_atomic
from planner.bench import outcomes
from planner.bench.policies import entry, names_with_role

BOOTSTRAP = 2000
#: The AP tables ([E, R], with `_initial`, `_step3` and `_redraw` siblings): the network
#: frontend's, the two mesh rules that bound it, the candidates' own.
AP_TABLES = ("ap_net", "ap_gt_both", "ap_gt", "ap")
#: metric -> the outcome table it looks up after one planned view (n = 2).
_AFTER_ONE_VIEW = {**{f"{t}_n2": t for t in AP_TABLES}, "net_valid_n2": "net_valid",
                   "top_correct_n2": "top_correct", "ap_fixed_n2": "ap_fixed",
                   "top_correct_fixed_n2": "top_correct_fixed", "visible_n2": "visible"}
METRICS = tuple(f"{t}_n{n}" for t in AP_TABLES for n in (1, 2, 3)) + (
    "ap_pos_n1", "ap_pos_n2", "ap_pos_n3", "no_positive_n2", "net_valid_n2", "top_correct_n2",
    "ap_fixed_n2", "top_correct_fixed_n2", "visible_n2")
#: The paired statistics' views: after one and two planned views.
PAIRED_VIEWS = (2, 3)
#: `PairedDifference.against` of the random view's exact expectation.
RANDOM_EXPECTATION = "random expectation"
MEAN_OF_PAIRS = "mean of pairs"
#: The paper's Table III (docs/spec.md#8): mAP x 100 of its four pairs, initial view and one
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


class PairedDifference(NamedTuple):
    """A policy minus a reference on the same episodes (`paired_differences`).

    Attributes:
      policy: the policy's name. against: the reference's policy name, or `RANDOM_EXPECTATION`.
      comparison: 'best baseline', 'opposite' or `RANDOM_EXPECTATION`.
      mean: the mean over pairs of the pair means of the per-episode differences; lo, hi: its
        stratified bootstrap 95 % interval. pairs, episodes: how many it averages (episodes
        where either value is NaN are left out, and so are pairs left without one).
    """

    policy: str
    against: str
    comparison: str
    mean: float
    lo: float
    hi: float
    pairs: int
    episodes: int


@dataclasses.dataclass(frozen=True)
class BenchmarkResults:
    """The statistics of a built benchmark (`results.json` holds all but `settings`, `model`).

    Attributes:
      pairs: 'class:task' names; policies: policy names, in table order (meta.json's).
      settings, model: meta.json's record of the build.
      headline: the headline AP table (`outcomes.headline_table`); its metrics are
        `f"{headline}_n{n}"`.
      stats: metric (`METRICS`) -> policy -> pair -> `Interval` over that pair's episodes.
      mean_of_pairs: metric -> policy -> the mean of the pair means (pairs without a value left
        out).
      seconds: policy -> `DecisionTime` over every decision of the build.
      instrument: pair -> `INSTRUMENT` name -> mean over the pair's episodes (cells, for
        no_positive_cells and candidates); NaN for a pair without episodes.
      paired: headline metric after n = 2, 3 views -> `PairedDifference`s (`paired_differences`).
      excluded: pair -> {'count', 'reasons': reason -> count, 'seeds'} of the episodes the build
        could not draw (`excluded_by_pair`; pairs without any left out).
    """

    pairs: tuple[str, ...]
    policies: tuple[str, ...]
    settings: dict
    model: dict
    headline: str
    stats: dict
    mean_of_pairs: dict
    seconds: dict
    instrument: dict
    paired: dict
    excluded: dict

    @property
    def headline_name(self) -> str:
        """The headline's short name ('network AP', 'seen-grasp AP', ...)."""
        return AP_TITLES[self.headline].split(" x 100")[0]

    def format(self, views_n: int = 3) -> str:
        """The printed tables (`views_n` = the largest n of the AP tables, 1, 2 or 3)."""
        if views_n not in (1, 2, 3):
            raise ValueError(f"views_n: expected 1, 2 or 3, got {views_n!r}")
        return _format(self, views_n)

    def to_json(self) -> dict:
        """The content of results.json: {'pairs', 'policies', 'headline', 'results',
        'instrument', 'paired', 'excluded'}."""
        out: dict = {}
        for metric, by_policy in self.stats.items():
            out[metric] = {}
            for name, row in by_policy.items():
                out[metric][name] = {p: row[p]._asdict() for p in self.pairs}
                out[metric][name][MEAN_OF_PAIRS] = {
                    "mean": self.mean_of_pairs[metric][name],
                    "n": sum(row[p].n > 0 for p in self.pairs)}
        out["seconds"] = {name: t._asdict() for name, t in self.seconds.items()}
        return {"pairs": list(self.pairs), "policies": list(self.policies),
                "headline": self.headline, "results": out, "instrument": self.instrument,
                "paired": {m: [d._asdict() for d in rows] for m, rows in self.paired.items()},
                "excluded": self.excluded}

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
        paired = {m: tuple(PairedDifference(**d) for d in rows)
                  for m, rows in data["paired"].items()}
        return BenchmarkResults(tuple(data["pairs"]), tuple(data["policies"]), meta["settings"],
                                meta["model"], data["headline"], stats, mean_of_pairs, seconds,
                                data["instrument"], paired, data["excluded"])


def per_policy(tables: dict, meta: dict) -> dict:
    """metric -> policy -> [E] float values (NaN where a policy did not run).

    The oracle's n = 2 values of the AP tables are its redrawn view's (`ap_redraw`, ...); its
    other n = 2 values and its n = 3 values are NaN (nothing of them was drawn again)."""
    e = np.arange(len(tables["pair"]))
    nan = np.full(len(e), np.nan)
    metrics: dict = {m: {} for m in METRICS}
    for p, name in enumerate(meta["policies"]):
        first = tables["policy_choice"][:, p, 0]
        policy = entry(name)
        moved = policy.takes_a_view
        redrawn = policy.needs_view_outcomes
        for metric, array in _AFTER_ONE_VIEW.items():
            if redrawn:
                again = f"{array}_redraw"
                metrics[metric][name] = (tables[again].astype(np.float64)
                                         if again in outcomes.ARRAYS else nan)
                continue
            metrics[metric][name] = (tables[array][e, first] if moved
                                     else tables[f"{array}_initial"]).astype(np.float64)
        for ap in AP_TABLES:
            metrics[f"{ap}_n1"][name] = tables[f"{ap}_initial"].astype(np.float64)
            metrics[f"{ap}_n3"][name] = nan if redrawn else (
                tables[f"{ap}_step3"][:, p] if moved else tables[f"{ap}_initial"]).astype(
                np.float64)
        positive = {1: tables["num_positive_initial"],
                    2: tables["num_positive"][e, first] if moved
                    else tables["num_positive_initial"],
                    3: tables["num_positive_step3"][:, p] if moved
                    else tables["num_positive_initial"]}
        for n, count in positive.items():
            # -1: the policy did not run that step.
            metrics[f"ap_pos_n{n}"][name] = (nan if redrawn and n > 1 else
                                             np.where(count > 0, metrics[f"ap_n{n}"][name],
                                                      np.nan))
        metrics["no_positive_n2"][name] = nan if redrawn else (positive[2] == 0).astype(
            np.float64)
    return metrics


def pair_means(values, pair, num_pairs: int) -> np.ndarray:
    """[num_pairs] the mean of `values` [E] (NaN dropped) over each pair's episodes (`pair` [E]
    int), NaN for a pair without a value."""
    values = np.asarray(values, np.float64)
    out = np.full(num_pairs, np.nan)
    for i in range(num_pairs):
        v = values[(np.asarray(pair) == i) & ~np.isnan(values)]
        if len(v):
            out[i] = v.mean()
    return out


def _mean_of_pairs(values, pair, num_pairs: int) -> float:
    means = pair_means(values, pair, num_pairs)
    return float(np.nanmean(means)) if np.isfinite(means).any() else float("nan")


def stratified_bootstrap(differences, pair, rng: np.random.Generator | int = 0,
                         resamples: int = BOOTSTRAP) -> tuple[float, float, float, int, int]:
    """(mean, lo, hi, pairs, episodes) of per-episode `differences` [E] (NaN dropped) of pairs
    `pair` [E]: the mean over pairs of the pair means, and the 2.5 / 97.5 percentiles of that
    statistic over `resamples` resamples that draw each pair's episodes with replacement within
    the pair (from `rng`, pair by pair in the order of their indices); NaN and 0 when no value
    is left."""
    d = np.asarray(differences, np.float64)
    pair = np.asarray(pair)
    keep = ~np.isnan(d)
    groups = [d[keep & (pair == i)] for i in np.unique(pair[keep])]
    if not groups:
        return float("nan"), float("nan"), float("nan"), 0, 0
    rng = np.random.default_rng(rng)
    means = np.mean([g[rng.integers(0, len(g), (resamples, len(g)))].mean(1) for g in groups], 0)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return (float(np.mean([g.mean() for g in groups])), float(lo), float(hi), len(groups),
            int(keep.sum()))


def random_expectation(table, initial) -> np.ndarray:
    """[E] the exact expectation of a uniformly random view other than the initial one: the mean
    of `table` [E, R] over each episode's views but `initial` [E] (NaN cells left out)."""
    values = np.asarray(table, np.float64).copy()
    values[np.arange(len(values)), initial] = np.nan
    out = np.full(len(values), np.nan)
    rows = np.isfinite(values).any(1)
    out[rows] = np.nanmean(values[rows], 1)
    return out


def paired_differences(tables: dict, meta: dict, metric: str,
                       rng: np.random.Generator | int = 0, resamples: int = BOOTSTRAP,
                       values: dict | None = None) -> tuple[PairedDifference, ...]:
    """Paired per-episode differences of `metric` (an AP table's `f"{table}_n{n}"`) between
    policies of one folder, each with its stratified bootstrap (`stratified_bootstrap`, draws
    from `rng` in the order returned):

    - every planner (`Policy.role` 'planner') minus the best baseline (the role-'baseline'
      policy with the highest mean of pairs of `metric`, the first in table order on a tie);
    - every planner minus 'opposite';
    - at n = 2, Affordance-VP minus the random view's exact expectation (`random_expectation`
      of the metric's table).

    Comparisons with a policy the folder did not run are left out; `values` is `per_policy`'s
    output, when already computed.
    """
    table, _, n = metric.rpartition("_n")
    if table not in AP_TABLES or n not in ("1", "2", "3"):
        raise ValueError(f"metric {metric!r}: expected one of the AP tables {AP_TABLES} with "
                         "_n1, _n2 or _n3")
    values = per_policy(tables, meta) if values is None else values
    pair, num_pairs = tables["pair"], len(meta["pairs"])
    names = list(meta["policies"])
    planners = [p for p in names_with_role("planner") if p in names]
    baselines = [b for b in names_with_role("baseline") if b in names]
    scores = {b: _mean_of_pairs(values[metric][b], pair, num_pairs) for b in baselines}
    scored = [b for b in sorted(baselines, key=names.index) if np.isfinite(scores[b])]
    best = max(scored, key=lambda b: scores[b]) if scored else None
    rng = np.random.default_rng(rng)
    jobs = []
    if best is not None:
        jobs += [(p, best, "best baseline", values[metric][best]) for p in planners]
    if "opposite" in names:
        jobs += [(p, "opposite", "opposite", values[metric]["opposite"]) for p in planners]
    if n == "2" and "affordance_vp" in names:
        jobs.append(("affordance_vp", RANDOM_EXPECTATION, RANDOM_EXPECTATION,
                     random_expectation(tables[table], tables["initial_index"])))
    return tuple(PairedDifference(policy, against, comparison, *stratified_bootstrap(
        values[metric][policy] - reference, pair, rng, resamples))
        for policy, against, comparison, reference in jobs)


def excluded_by_pair(meta: dict) -> dict:
    """pair -> {'count', 'reasons': reason -> count, 'seeds': [...]} of meta.json's "excluded"
    (a list of {"pair", "episode", "seed", "reason"}; "pair" a name or an index of
    meta['pairs']), in the order of meta['pairs']; ValueError naming an entry that is not."""
    out: dict = {}
    entries = meta.get("excluded", [])
    if not isinstance(entries, list):
        raise ValueError(f"meta.json: 'excluded' must be a list, got {entries!r:.80}")
    for item in entries:
        pair = item.get("pair") if isinstance(item, dict) else None
        if isinstance(pair, int) and not isinstance(pair, bool) and 0 <= pair < len(
                meta["pairs"]):
            pair = meta["pairs"][pair]
        if pair not in meta["pairs"]:
            raise ValueError(f"meta.json: an 'excluded' entry {item!r:.80} names no pair of "
                             f"{meta['pairs']}")
        row = out.setdefault(pair, {"count": 0, "reasons": {}, "seeds": []})
        row["count"] += 1
        # One line per kind of reason: the episode's own seed (in 'seeds') is left out of it.
        reason = re.sub(r"\(seed \d+\)", "(seed ...)", str(item.get("reason", "not given")))
        row["reasons"][reason] = row["reasons"].get(reason, 0) + 1
        if item.get("seed") is not None:
            row["seeds"].append(item["seed"])
    return {p: out[p] for p in meta["pairs"] if p in out}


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
    metric by metric, policy by policy, pair by pair, then the paired statistics."""
    rng = np.random.default_rng(seed)
    pairs = tuple(meta["pairs"])
    headline = outcomes.headline_table(meta)
    values = per_policy(tables, meta)
    stats: dict = {}
    mean_of_pairs: dict = {}
    for metric, by_policy in values.items():
        stats[metric], mean_of_pairs[metric] = {}, {}
        for name, v in by_policy.items():
            stats[metric][name] = {pair: bootstrap_interval(v[tables["pair"] == i], rng)
                                   for i, pair in enumerate(pairs)}
            mean_of_pairs[metric][name] = _mean_of_pairs(v, tables["pair"], len(pairs))
    paired = {f"{headline}_n{n}": paired_differences(tables, meta, f"{headline}_n{n}", rng,
                                                      values=values) for n in PAIRED_VIEWS}
    seconds = tables["policy_seconds"].astype(np.float64)
    times = {name: DecisionTime(*(float(f(seconds[:, p])) if np.isfinite(seconds[:, p]).any()
                                  else float("nan") for f in (np.nanmedian, np.nanmax)))
             for p, name in enumerate(meta["policies"])}
    return BenchmarkResults(pairs, tuple(meta["policies"]), meta["settings"], meta["model"],
                            headline, stats, mean_of_pairs, times, instrument(tables, meta),
                            paired, excluded_by_pair(meta))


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


#: AP table -> the title of its section (n = {n} views).
AP_TITLES = {
    "ap_net": "network AP x 100 after n = {n} views (the learned frontend: the proposal "
              "network's grasps on the fused cloud, judged on the mesh and ranked by the scorer, "
              "against the episode's ground-truth task grasps)",
    "ap_gt_both": "seen-grasp AP x 100 after n = {n} views (the mesh rule's lower bound: the "
                  "ranked candidates against the episode's ground-truth task grasps, a candidate "
                  "task-correct only when both its contacts were observed)",
    "ap_gt": "one-contact AP x 100 after n = {n} views (the mesh rule's upper bound: one observed "
             "contact enough, the mesh supplies the second finger)",
    "ap": "mean AP x 100 of the candidates alone after n = {n} views (anchored at observed "
          "contacts; AP 0 where a cloud has no task-correct candidate)",
}
#: The other sections, printed after the AP tables.
SECTIONS = (
    ("ap_pos_n{n}", "mean AP x 100 after n = {n} views over the clouds with a task-correct "
                    "candidate"),
    ("no_positive_n2", "clouds without a task-correct candidate after one planned view, %"),
    ("net_valid_n2", "the network's proposals valid on the mesh after one planned view, %"),
    ("top_correct_n2", "top-scored grasp task-correct after one planned view, % (Table IV analog)"),
    ("ap_fixed_n2", "mean AP x 100 after one planned view, fixed grasps sampled on the mesh"),
    ("top_correct_fixed_n2", "top-scored fixed grasp task-correct after one planned view, %"),
    ("visible_n2", "task region seen after one planned view, %"),
)


def _paper_rows(metric: str, pairs) -> list[list[str]]:
    """The paper's rows (its four pairs; '-' elsewhere) for the AP tables of n = 1 and 2."""
    table, _, n = metric.rpartition("_n")
    names = {"1": ("initial",), "2": ("affordance_vp", "GauSS-MI", "Active-NGF")}
    rows = []
    for name in names.get(n, ()) if table in AP_TABLES else ():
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
    rows = [[p] + [_mean_cell(r.instrument[p][k], scale.get(k, 100.0)) for k in INSTRUMENT]
            for p in r.pairs]
    return "\nthe instrument per pair (policy-free)\n" + _table(headers, rows)


def format_excluded(excluded: dict) -> str:
    """One line per pair of `excluded_by_pair`'s output (or one saying there is none)."""
    if not excluded:
        return "excluded episodes: none"
    lines = [f"excluded episodes (the protocol could not draw them; no rows): "
             f"{sum(x['count'] for x in excluded.values())}"]
    lines += [f"  {pair}: {x['count']} ("
              + ", ".join(f"{reason}: {k}" for reason, k in x["reasons"].items()) + ")"
              for pair, x in excluded.items()]
    return "\n".join(lines)


def difference_cell(d: PairedDifference | None) -> str:
    """A `PairedDifference` x 100 as printed: mean [lo, hi], naming the best baseline."""
    if d is None or d.pairs == 0:
        return "-"
    return (f"{100 * d.mean:+.1f} [{100 * d.lo:+.1f}, {100 * d.hi:+.1f}]"
            + (f" vs {entry(d.against).title}" if d.comparison == "best baseline" else ""))


def _paired_table(r: BenchmarkResults) -> str:
    metrics = [m for m in r.paired]
    keys = list(dict.fromkeys((d.policy, d.comparison) for m in metrics for d in r.paired[m]))
    found = {m: {(d.policy, d.comparison): d for d in r.paired[m]} for m in metrics}
    rows = [[f"{entry(policy).title} - {comparison}"]
            + [difference_cell(found[m].get((policy, comparison))) for m in metrics]
            for policy, comparison in keys]
    headers = ["policy - reference"] + [f"n = {m.rpartition('_n')[2]}" for m in metrics]
    pairs = max((d.pairs for m in metrics for d in r.paired[m]), default=0)
    return (f"\npaired differences of the headline ({r.headline}) x 100, per episode, the mean "
            f"over {pairs} pairs of the pair means, 95 % stratified bootstrap interval "
            "(episodes resampled within each pair)\n"
            + (_table(headers, rows) if rows else "no comparison (no planner or baseline ran)"))


def _section(r: BenchmarkResults, metric: str, title: str) -> str | None:
    """A table of `metric` for every policy, or None when no policy has a value of it."""
    if not any(s.n for row in r.stats[metric].values() for s in row.values()):
        return None
    # n = 1 is the initial view for every policy: the rows that take no view say it.
    shown = [name for name in r.stats[metric]
             if not metric.endswith("n1") or not entry(name).takes_a_view]
    rows = [[entry(name).title] + [_cell(r.stats[metric][name][p]) for p in r.pairs]
            + [_mean_cell(r.mean_of_pairs[metric][name])] for name in shown]
    rows += _paper_rows(metric, r.pairs)
    return f"\n{title}\n{_table(['policy', *r.pairs, MEAN_OF_PAIRS], rows)}"


def _format(r: BenchmarkResults, views_n: int) -> str:
    frontend = r.settings.get("proposals", "network")
    blocks = [f"benchmark: {len(r.pairs)} pairs, settings {json.dumps(r.settings)}",
              f"model: {json.dumps(r.model)}",
              f"headline: {r.headline} (the {frontend} frontend); the oracle is scored on its "
              "view drawn again", format_excluded(r.excluded), _instrument_table(r)]
    sections = []
    for table in (r.headline, *(t for t in AP_TABLES if t != r.headline)):
        title = AP_TITLES[table]
        if table == r.headline:
            title = "THE HEADLINE, " + title
        sections += [(f"{table}_n{n}", title.format(n=n)) for n in range(1, views_n + 1)]
        if table == r.headline:
            sections.append(("paired", ""))
    for key, title in SECTIONS:
        sections += [(key.format(n=n), title.format(n=n))
                     for n in (range(1, views_n + 1) if "{n}" in key else [None])]
    for metric, title in sections:
        block = _paired_table(r) if metric == "paired" else _section(r, metric, title)
        if block is not None:
            blocks.append(block)
    rows = [[entry(name).title, _mean_cell(t.median, 1e3), _mean_cell(t.max, 1e3)]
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
    bench = outcomes.load_benchmark(folder)
    tables, meta = bench.tables, bench.meta
    results = summarize(tables, meta, seed)
    write_text_atomic(folder / outcomes.RESULTS, json.dumps(results.to_json(), indent=1))
    if figure:
        from planner.bench.figures import draw_benchmark

        draw_benchmark(results, folder / outcomes.FIGURE)
    return results
