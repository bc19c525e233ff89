"""`jaxgrasp benchmark run DIR`: the tables of a built benchmark, by lookup (no rendering, no model).

Per pair and policy, means over episodes with bootstrap 95 % intervals (episodes resampled with
replacement within the pair): mean AP after n = 1, 2, 3 views (the paper's Table III), the rate at
which the top-scored grasp is task-correct after one planned view (Table IV), the same two under
the fixed-grasp protocol, the share of the task region seen, and each policy's decision time.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from planner.bench import outcomes
from planner.bench.policies import TITLES

BOOTSTRAP = 2000


def bootstrap_mean(values, rng: np.random.Generator, resamples: int = BOOTSTRAP) -> dict:
    """{'mean', 'lo', 'hi', 'n'}: the mean of `values` [K] (NaN dropped) and the 2.5 / 97.5
    percentiles of the means of `resamples` resamples; NaN fields when no value is left."""
    v = np.asarray(values, np.float64)
    v = v[~np.isnan(v)]
    if len(v) == 0:
        return {"mean": float("nan"), "lo": float("nan"), "hi": float("nan"), "n": 0}
    means = v[rng.integers(0, len(v), (resamples, len(v)))].mean(1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return {"mean": float(v.mean()), "lo": float(lo), "hi": float(hi), "n": int(len(v))}


def per_policy(tables: dict, meta: dict) -> dict:
    """metric -> policy -> [E] float values (NaN where a policy did not run)."""
    e = np.arange(len(tables["pair"]))
    names = meta["policies"]
    metrics: dict = {m: {} for m in ("ap_n1", "ap_n2", "ap_n3", "top_correct_n2", "ap_fixed_n2",
                                     "top_correct_fixed_n2", "visible_n2")}
    for p, name in enumerate(names):
        first = tables["policy_choice"][:, p, 0]
        initial = name == "initial"
        lookup = {"ap_n2": "ap", "top_correct_n2": "top_correct", "ap_fixed_n2": "ap_fixed",
                  "top_correct_fixed_n2": "top_correct_fixed", "visible_n2": "visible"}
        for metric, array in lookup.items():
            base = array.replace("_n2", "")
            metrics[metric][name] = (tables[f"{base}_initial"].astype(np.float64) if initial
                                     else tables[array][e, first].astype(np.float64))
        metrics["ap_n1"][name] = tables["ap_initial"].astype(np.float64)
        metrics["ap_n3"][name] = (tables["ap_initial"].astype(np.float64) if initial
                                  else tables["ap_step3"][:, p].astype(np.float64))
    return metrics


def summarize(tables: dict, meta: dict, seed: int = 0) -> dict:
    """The results: metric -> policy -> pair (and 'mean of pairs') -> bootstrap dict."""
    rng = np.random.default_rng(seed)
    metrics = per_policy(tables, meta)
    out: dict = {}
    for metric, by_policy in metrics.items():
        out[metric] = {}
        for name, values in by_policy.items():
            row = {pair: bootstrap_mean(values[tables["pair"] == i], rng)
                   for i, pair in enumerate(meta["pairs"])}
            pair_means = [row[p]["mean"] for p in meta["pairs"]]
            row["mean of pairs"] = {"mean": float(np.mean(pair_means)), "n": len(pair_means)}
            out[metric][name] = row
    seconds = tables["policy_seconds"].astype(np.float64)
    out["seconds"] = {name: {"median": float(np.nanmedian(seconds[:, p])),
                             "max": float(np.nanmax(seconds[:, p]))}
                      for p, name in enumerate(meta["policies"])}
    return out


def _table(headers, rows) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headers)]
    lines = ["| " + " | ".join(h.ljust(w) for h, w in zip(headers, widths)) + " |",
             "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    lines += ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |" for r in rows]
    return "\n".join(lines)


def _cell(stat: dict, scale: float = 100.0) -> str:
    if stat.get("n", 0) == 0 or np.isnan(stat["mean"]):
        return "-"
    if "lo" not in stat:
        return f"{scale * stat['mean']:.1f}"
    return f"{scale * stat['mean']:.1f} [{scale * stat['lo']:.1f}, {scale * stat['hi']:.1f}]"


SECTIONS = (
    ("ap_n{n}", "mean AP x 100 after n = {n} views (paper protocol: grasps sampled on the fused "
                "cloud), bootstrap 95 % interval"),
    ("top_correct_n2", "top-scored grasp task-correct after one planned view, % (Table IV analog)"),
    ("ap_fixed_n2", "mean AP x 100 after one planned view, fixed grasps sampled on the mesh"),
    ("top_correct_fixed_n2", "top-scored fixed grasp task-correct after one planned view, %"),
    ("visible_n2", "task region seen after one planned view, %"),
)


def format_results(results: dict, meta: dict, views_n: int = 3) -> str:
    """The printed tables (`views_n` = the largest n of the AP tables, 2 or 3)."""
    pairs = meta["pairs"]
    headers = ["policy"] + pairs + ["mean of pairs"]
    blocks = [f"benchmark: {len(pairs)} pairs, settings {json.dumps(meta['settings'])}",
              f"model: {json.dumps(meta['model'])}"]
    for key, title in SECTIONS:
        for n in (range(1, views_n + 1) if "{n}" in key else [None]):
            metric = key.format(n=n) if n else key
            # n = 1 is the initial view for every policy: one row says it.
            shown = {"initial": results[metric]["initial"]} if metric == "ap_n1" \
                else results[metric]
            rows = [[TITLES.get(name, name)] + [_cell(r[p]) for p in pairs]
                    + [_cell(r["mean of pairs"])] for name, r in shown.items()]
            blocks.append(f"\n{title.format(n=n)}\n{_table(headers, rows)}")
    rows = [[TITLES.get(name, name), f"{1e3 * r['median']:.1f}", f"{1e3 * r['max']:.0f}"]
            for name, r in results["seconds"].items()]
    blocks.append("\ndecision time per view over all decisions, ms (the max includes the first "
                  "call's compilation)\n" + _table(["policy", "median ms", "max ms"], rows))
    return "\n".join(blocks)


def run(directory, views_n: int = 3, figure: bool = True, seed: int = 0):
    """(text, results): loads DIR's outcomes, writes DIR/results.json and DIR/benchmark.png."""
    if views_n not in (1, 2, 3):
        raise ValueError(f"--views-n: expected 1, 2 or 3, got {views_n}")
    directory = Path(directory)
    tables, meta = outcomes.load_outcomes(directory)
    results = summarize(tables, meta, seed)
    (directory / "results.json").write_text(json.dumps(
        {"pairs": meta["pairs"], "policies": meta["policies"], "results": results}, indent=1))
    text = format_results(results, meta, views_n)
    if figure:
        from planner.bench.figures import draw_benchmark

        text += f"\nfigure: {draw_benchmark(results, meta, directory / 'benchmark.png')}"
    return text, results
