"""GCNGrasp-v2 + affordance against GCNGrasp-v1 at an equal number of grasp samples, and the
test mAP of both against samples seen and against training wall-clock (a figure).

    python -m experiments.sample_budget [--data data/world] [--split i] [--fold 0] \
        [--samples 8000] [--v2-samples 256000] [--shared-pairs 4] [--shared-grasps 8] \
        [--long-grasps 64] [--skip-long] [--points 6] [--out results/sample_budget]

Both models train from the same config (`configs/small.py`, augmentation in the unit frame), with
the same data, split and seed. Within the shared budget both see the same batches' shape,
`--shared-pairs` pairs x `--shared-grasps` grasps a step, so the same number of optimiser steps:
v2 pays one encoder pass per pair, v1 one per grasp (the reason it costs ~30x more per sample).
The long v2 run sees 4 pairs x `--long-grasps` grasps a step, as the shipped configuration does.
At `--points` evenly spaced sample counts each run stops (a checkpoint), its latest state is
scored on the test split (complete shapes), and training continues. Each run's cosine schedule
ends at its own budget: v1 and v2 at the shared `--samples`, and a third, v2 alone, at
`--v2-samples`. Wall-clock counts training steps only: the first (compiling) step and the
evaluations are excluded. Writes `curves.json` under `--out` after every mark (a killed run keeps
what it measured) and `curves.png` at the end, and prints the table.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from benchmarks.common import machine_line, print_table
from train import evaluate, loop, scoring
from train.config import apply_overrides, load_config
from train.data import load_data


def run_config(name: str, args, total: int, grasps: int, pairs: int) -> tuple:
    overrides = [f"data.root={args.data!r}", f"data.split={args.split!r}", f"data.fold={args.fold}",
                 f"train.grasps_per_pair={grasps}", f"train.pairs_per_batch={pairs}",
                 "train.eval_every=1000000000", "train.checkpoint_every=1000000000"]
    cfg = load_config(f"{args.config}:{name}")
    per_step = pairs * grasps
    steps = max(1, total // per_step)
    # Warm up over a tenth of the run (at most the config's), so a short budget still anneals.
    warmup = max(1, min(cfg.train.warmup_steps, steps // 10))
    return apply_overrides(cfg, overrides + [f"train.steps={steps}",
                                             f"train.warmup_steps={warmup}"]), per_step


def score_state(cfg, state, data, graph, test) -> dict:
    arrays, index = test
    s = scoring.score_pairs(state.model, state.variables, arrays,
                            jnp.asarray(graph.adjacency()), cfg.model.num_points)
    m = scoring.split_metrics(s.logits, arrays, index, data.object_class, data.name2wn)
    m["E_peak"] = scoring.peak_error(s, arrays, index)
    return {k: m[k] for k in ("mAP_ins", "mAP_cls", "mAP_task", "mAP_pair", "E_peak")}


def curve(name: str, label: str, total: int, layout: tuple[int, int], args, data, graph, test,
          workdir: Path, on_row=lambda row: None) -> list[dict]:
    """One run (`layout` = (pairs, grasps per pair) a step) whose cosine schedule ends at `total`
    samples, scored at `--points` marks; `on_row` gets each row as soon as it is measured."""
    cfg, per_step = run_config(name, args, total, layout[1], layout[0])
    marks = sorted(set(np.geomspace(max(1, cfg.train.steps // 8), cfg.train.steps,
                                    args.points).astype(int).tolist()))
    # compile, untimed
    loop.train(cfg, workdir, data=data, graph=graph, progress=False, stop_after=1)
    rows, seconds = [], 0.0
    for step in marks:
        out = loop.train(cfg, workdir, data=data, graph=graph, progress=False, stop_after=step)
        seconds += out["seconds"]
        rows.append({"model": label, "arch": name, "step": step, "samples": step * per_step,
                     "train_s": seconds, **score_state(cfg, out["state"], data, graph, test)})
        print(f"{label}: {rows[-1]['samples']} samples, {seconds:.0f} s, "
              f"mAP_ins {rows[-1]['mAP_ins']:.3f}", flush=True)
        on_row(rows[-1])
    return rows


def figure(rows: list[dict], out: Path, shared: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    colours = {"v1, shared budget": "tab:red", "v2 + affordance, shared budget": "tab:blue",
               "v2 + affordance, long": "tab:cyan"}
    for label in dict.fromkeys(x["model"] for x in rows):
        colour = colours.get(label, "tab:grey")
        r = [x for x in rows if x["model"] == label]
        mean = [np.mean([x["mAP_ins"], x["mAP_cls"], x["mAP_task"]]) for x in r]
        axes[0].plot([x["samples"] for x in r], mean, "o-", color=colour, label=label)
        axes[1].plot([x["train_s"] for x in r], mean, "o-", color=colour, label=label)
    axes[0].axvline(shared, color="grey", ls="--", lw=1, label="shared sample budget")
    axes[0].set(xscale="log", xlabel="grasp samples seen", ylabel="test mAP (mean of ins/cls/task)")
    axes[1].set(xscale="log", xlabel="training wall-clock (s, 2-core CPU)", ylabel="test mAP")
    for ax in axes:
        plain = matplotlib.ticker.FuncFormatter(
            lambda x, _: f"{x / 1000:g}k" if x >= 1000 else f"{x:g}")
        # 2, 5, 10, 20, ...
        ax.xaxis.set_minor_locator(matplotlib.ticker.LogLocator(subs=(2.0, 5.0)))
        ax.xaxis.set_major_formatter(plain)
        ax.xaxis.set_minor_formatter(plain)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=120)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/small.py",
                   help="config file (Python, run as it is loaded: a trusted one only)")
    p.add_argument("--data", default="data/world")
    p.add_argument("--split", default="i")
    p.add_argument("--fold", type=int, default=0)
    p.add_argument("--samples", type=int, default=8000, help="shared budget of grasp samples")
    p.add_argument("--v2-samples", type=int, default=256000, help="v2 continues alone to this many")
    p.add_argument("--shared-grasps", type=int, default=8,
                   help="grasps per pair a step, both models")
    p.add_argument("--shared-pairs", type=int, default=4,
                   help="pairs a step in the shared budget, both models")
    p.add_argument("--skip-long", action="store_true", help="only the two shared-budget runs")
    p.add_argument("--long-grasps", type=int, default=64,
                   help="grasps per pair a step, long v2 run")
    p.add_argument("--points", type=int, default=6, help="evaluations within the shared budget")
    p.add_argument("--out", default="results/sample_budget")
    args = p.parse_args()
    print(machine_line())
    data, graph = load_data(args.data)
    test = evaluate.test_arrays(data, graph, args.split, args.fold, "complete", 2048)
    rows = []
    t0 = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"split": args.split, "fold": args.fold, "shared_samples": args.samples,
            "data": args.data,
            "shared_pairs": args.shared_pairs, "shared_grasps": args.shared_grasps,
            "long_grasps": args.long_grasps, "machine": machine_line()}

    def save(row) -> None:  # after every mark, so that a killed run keeps what it measured
        rows.append(row)
        meta["total_s"] = time.perf_counter() - t0
        (out / "curves.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))

    with tempfile.TemporaryDirectory() as tmp:
        shared = (args.shared_pairs, args.shared_grasps)
        # v1 first: the costly run, so that a budget cut short still holds the comparison's base.
        runs = (("v1", "v1, shared budget", args.samples, shared),
                ("v2", "v2 + affordance, shared budget", args.samples, shared),
                ("v2", "v2 + affordance, long", args.v2_samples, (4, args.long_grasps)))
        if args.skip_long:
            runs = runs[:2]
        for k, (name, label, total, layout) in enumerate(runs):
            curve(name, label, total, layout, args, data, graph, test, Path(tmp) / str(k), save)
    figure(rows, out / "curves.png", args.samples)
    print_table(["model", "samples", "train s", "mAP_ins", "mAP_cls", "mAP_task", "mAP_pair",
                 "E_peak"],
                [[r["model"], r["samples"], f"{r['train_s']:.0f}", f"{r['mAP_ins'] * 100:.1f}",
                  f"{r['mAP_cls'] * 100:.1f}", f"{r['mAP_task'] * 100:.1f}",
                  f"{r['mAP_pair'] * 100:.1f}",
                  "-" if not np.isfinite(r["E_peak"]) else f"{r['E_peak']:.3f}"] for r in rows])
    print(f"wrote {out / 'curves.json'} and {out / 'curves.png'}")


if __name__ == "__main__":
    main()
