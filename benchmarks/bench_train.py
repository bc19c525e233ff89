"""Training throughput of GCNGrasp-v1 vs v2: grasp samples per second of the jitted train step.

    python benchmarks/bench_train.py [--config configs/small.py] [--data data/world] [--steps 5]

Both models train on the same pairs of the same data set (split i fold 0) with the config's sizes;
v1 gets `--v1-grasps` grasp slots per pair (each costs it a full encoder pass), v2 all 25 (one
encoder pass per pair). Prints samples/s side by side and the v2 / v1 ratio.
"""

from __future__ import annotations

import argparse
import time

import jax

from jaxgrasp.models import build_model
from train import loop
from train.config import apply_overrides, load_config
from train.data import load_data, split_arrays
from train.state import init_state


def samples_per_s(config, data, graph, steps: int) -> tuple[float, float]:
    """(train samples/s, first-step seconds incl. compile) of `loop.step_once` (batch draw +
    step)."""
    train_split, _ = split_arrays(data, graph, config)
    state = init_state(build_model(config.model, graph.num_nodes), config.train)
    run = loop.Run(config, None, data, train_split, None, jax.numpy.asarray(graph.adjacency()),
                   state, None, None, (None, -1.0))
    t0 = time.perf_counter()
    run.state, stats, _ = loop.step_once(run)
    jax.block_until_ready(stats["loss"])
    compile_s = time.perf_counter() - t0
    seen = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        run.state, stats, _ = loop.step_once(run)
        seen += int(stats["grasps"])
    jax.block_until_ready(run.state.params)
    return seen / (time.perf_counter() - t0), compile_s


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/small.py",
                   help="config file (Python, run as it is loaded: a trusted one only)")
    p.add_argument("--data", default="data/world")
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--v1-grasps", type=int, default=8)
    args = p.parse_args()
    base = apply_overrides(load_config(args.config), [f"data.root={args.data}"])
    data, graph = load_data(args.data)
    rows = []
    for name, sets in (("v1", ["model.arch=v1", f"train.grasps_per_pair={args.v1_grasps}"]),
                       ("v2", ["model.arch=v2"])):
        cfg = apply_overrides(base, sets)
        rate, compile_s = samples_per_s(cfg, data, graph, args.steps)
        rows.append((name, cfg.train.pairs_per_batch, cfg.train.grasps_per_pair, rate, compile_s))
    print(f"device: {jax.devices()[0].platform}, config {args.config}, {args.steps} timed steps "
          "each")
    print("| model | pairs/step | grasps/pair | train samples/s | compile s |")
    print("|---|---|---|---|---|")
    for name, bt, b, rate, c in rows:
        print(f"| {name} | {bt} | {b} | {rate:.1f} | {c:.1f} |")
    print(f"ratio v2 / v1: {rows[1][3] / rows[0][3]:.1f}x")


if __name__ == "__main__":
    main()
