"""Both planners' weights tuned on tuning episodes, reported on other episodes, per protocol.

For each tuning protocol, a grid sweep by lookup (`planner.bench.sweep.best_indices`) on the
tuning folder (`TUNE/<protocol>`, built from another seed than the reported one): Affordance-VP's
(w1, w2) and Task-NBV's w_unknown (w_rear = 1). The best setting of each is then scored on every
protocol's reported folder (`REPORT/<protocol>`), beside the defaults (the paper's w1 = 0.6,
w2 = 0.2; Task-NBV's w_unknown = 0), so the table says what tuning buys on episodes it never saw
and whether a setting tuned under one protocol transfers to the others; the last rows give the
worst and the best setting of the grid on the reported episodes themselves (how far any weight can
move the AP at all). Objective: each folder's headline AP (`outcomes.headline_table`) after one
planned view, mean over pairs.

Run: python -m experiments.tune_transfer --tune runs/bench/{}_s1 --report results/benchmark_{}
     [--tune-protocols paper]
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmarks.common import machine_line
from planner.bench import sweep
from planner.bench.outcomes import load_benchmark

PROTOCOLS = ("paper", "hidden", "clutter")
GRIDS = {"affordance_vp": ["w1=0:1:11", "w2=0:0.5:6"], "task_nbv": ["task_w_unknown=0:1:11"]}
DEFAULTS = {"affordance_vp": (["w1", "w2"], [0.6, 0.2]),
            "task_nbv": (["task_w_unknown"], [0.0])}
#: The folder's headline AP (`planner.bench.sweep.objective_table`).
OBJECTIVE = None


def mean_over_pairs(outcomes, per_episode) -> np.ndarray:
    """[K] the mean over pairs of each setting's per-pair mean of `per_episode` [K, E]."""
    pair = outcomes.tables["pair"]
    return np.mean([per_episode[:, pair == p].mean(1) for p in np.unique(pair)], axis=0)


def evaluate(outcomes, fields, settings) -> np.ndarray:
    settings = np.asarray(settings, np.float64).reshape(-1, len(fields))
    config = sweep.PlannerConfig(target_capacity=sweep.default_target_capacity(
        fields, settings, outcomes.tables["points"].shape[1])) if "w1" in fields \
        else sweep.PlannerConfig()
    best = sweep.best_indices(outcomes, fields, settings, config)
    return mean_over_pairs(outcomes, sweep.score(outcomes, best, OBJECTIVE))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tune", required=True, help="tuning folders, {} = protocol")
    parser.add_argument("--report", required=True, help="reported folders, {} = protocol")
    parser.add_argument("--tune-protocols", default=",".join(PROTOCOLS),
                        help="the protocols with a tuning folder (default: all three)")
    parser.add_argument("--report-protocols", default=",".join(PROTOCOLS),
                        help="the protocols with a reported folder (default: all three)")
    args = parser.parse_args()
    print(machine_line())
    tuned_on = tuple(p for p in args.tune_protocols.split(",") if p)
    reported = tuple(p for p in args.report_protocols.split(",") if p)
    tuning = {p: load_benchmark(args.tune.format(p)) for p in tuned_on}
    report = {p: load_benchmark(args.report.format(p)) for p in reported}
    for planner_name, grid in GRIDS.items():
        fields, settings = sweep.grid_settings([sweep.parse_grid(g) for g in grid])
        best = {}
        for p in tuned_on:
            scores = evaluate(tuning[p], fields, settings)
            k = int(np.argmax(scores))
            best[p] = settings[k]
            print(f"{planner_name} tuned on {p} ({len(settings)} settings, "
                  f"{len(tuning[p].tables['pair'])} tuning episodes): "
                  + ", ".join(f"{f}={v:.3g}" for f, v in zip(fields, settings[k]))
                  + f" -> {100 * scores[k]:.1f} on the tuning episodes")
        names, values = DEFAULTS[planner_name]
        headline = sweep.objective_table(report[reported[0]], OBJECTIVE)
        print(f"\n{planner_name}: {headline} x 100 after one planned view on the reported "
              "episodes (rows: the setting; columns: the protocol it is scored on)")
        print("| setting | " + " | ".join(reported) + " |\n|" + "---|" * (len(reported) + 1))
        rows = [("default " + ", ".join(f"{f}={v:g}" for f, v in zip(names, values)),
                 names, np.array(values))]
        rows += [(f"tuned on {p}: " + ", ".join(f"{f}={v:.3g}" for f, v in zip(fields, best[p])),
                  fields, best[p]) for p in tuned_on]
        for title, f, v in rows:
            cells = [f"{100 * evaluate(report[q], f, v[None])[0]:.1f}" for q in reported]
            print(f"| {title} | " + " | ".join(cells) + " |")
        grid = {q: evaluate(report[q], fields, settings) for q in reported}
        for title, pick in (("worst of the grid (on these episodes)", np.min),
                            ("best of the grid (on these episodes)", np.max)):
            print(f"| {title} | " + " | ".join(f"{100 * pick(grid[q]):.1f}" for q in reported)
                  + " |")
        print()


if __name__ == "__main__":
    main()
