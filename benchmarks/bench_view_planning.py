"""One-step view planning on the synthetic world: the analog of the paper's Table III / IV.

For each (class, task) pair of the paper and each seed, `planner.demo.run_demo` builds a scene
whose task region is mostly hidden from the initial view (< 30 % visible), then takes one more
view by each policy: Affordance-VP (the planner), a random candidate view, and the top view. The
same grasp candidates are re-scored on the fused cloud; the table gives the mean AP over seeds and
how often the top-scored grasp is task-correct (the paper's real-robot success analog).

Run: python -m benchmarks.bench_view_planning [--seeds 5] [--oracle] [--checkpoint DIR]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from benchmarks.common import machine_line, print_table
from planner.demo import DemoOptions, ModelScorer, run_demo

#: The paper's four pairs, with the fewest target pixels an initial view must show (at 640x480):
#: the brush is small and flat, so it never fills the default 6000.
PAIRS = (("pan", "pour", 6000), ("watering_can", "dispense", 6000), ("brush", "brush", 2000),
         ("cup", "drink", 3000))
POLICIES = ("initial view", "random view", "top view", "Affordance-VP")


def run(seeds: int, oracle: bool, checkpoint: str | None):
    """{(pair, policy): [(ap, top_correct, visible), ...]}, skipped counts, planner latencies."""
    scorer = None if oracle else ModelScorer(checkpoint)
    outcomes: dict = {}
    skipped: dict = {}
    plan_ms = []
    for cls, task, pixels in PAIRS:
        for seed in tqdm(range(seeds), desc=f"{cls}/{task}", leave=False):
            opts = DemoOptions(class_name=cls, task=task, seed=seed, oracle_affordance=oracle,
                               out=None, min_target_pixels=pixels, baselines=True)
            try:
                r = run_demo(opts, scorer)
            except ValueError:
                skipped[cls] = skipped.get(cls, 0) + 1
                continue
            plan_ms.append(r.latency["plan"] * 1e3)
            rows = {"initial view": (r.ap_before, r.top_correct_before, r.visible_before),
                    "Affordance-VP": (r.ap_after, r.top_correct_after, r.visible_after)}
            rows.update({f"{k} view": (b.ap, b.top_correct, b.visible) for k, b in r.baselines.items()})
            for policy, value in rows.items():
                outcomes.setdefault((cls, policy), []).append(value)
    return outcomes, skipped, plan_ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--oracle", action="store_true", help="oracle affordance and scores (no model)")
    parser.add_argument("--checkpoint", default=None, help="model folder (default: the shipped model)")
    args = parser.parse_args()
    print(machine_line())
    start = time.perf_counter()
    outcomes, skipped, plan_ms = run(args.seeds, args.oracle, args.checkpoint)
    source = "oracle affordance and grasp scores" if args.oracle else "shipped GCNGrasp-v2"
    print(f"scores: {source}; {args.seeds} seeds per pair; one extra view; "
          f"{time.perf_counter() - start:.0f} s in all")
    headers = ["policy"] + [f"{c} {t}" for c, t, _ in PAIRS]
    for title, column, fmt in (("AP x 100 (mean over scenes)", 0, lambda v: f"{100 * np.mean(v):.2f}"),
                               ("top-scored grasp task-correct", 1, lambda v: f"{int(np.sum(v))}/{len(v)}"),
                               ("task region visible (mean)", 2, lambda v: f"{100 * np.mean(v):.0f}%")):
        print(f"\n{title}")
        rows = [[p] + [fmt([o[column] for o in outcomes.get((c, p), [])]) if outcomes.get((c, p)) else "-"
                       for c, _, _ in PAIRS] for p in POLICIES]
        print_table(headers, rows)
    if skipped:
        print("\nseeds without a hidden initial view (skipped): " + ", ".join(f"{k} {v}" for k, v in skipped.items()))
    print(f"\nplanner latency per scene (jitted, 2048 points, 128 views): median {np.median(plan_ms):.1f} ms")


if __name__ == "__main__":
    main()
