"""GCNGrasp-v2 vs v1: inference latency and peak memory against the number of grasps B.

Run: python -m benchmarks.bench_models [--config paper|small] [--max-v1-grasps 150]

Both models run the full call (`model.apply(variables, batch)`, one object-task pair) jitted, with
random weights. Latency is the median wall time after a warm-up call (v1 beyond 16 grasps: one
timed call of the compiled executable, it is slow by design). Peak memory is XLA's static estimate
from `jax.jit(f).lower(...).compile().memory_analysis()`: temp + argument + output bytes (on CPU
there is no allocator high-water mark to read; the estimate includes the weights as arguments).
Targets: v2(1024)/v2(16) <= 1.3; v1/v2 >= 20 at B = 150; v2 memory growth 16 -> 1024 < 100 MB.
"""

from __future__ import annotations

import argparse
import time

import jax

from benchmarks.common import block, machine_line, print_table, time_call
from jaxgrasp.models import GCNGraspV1, GCNGraspV2, dummy_input, paper_config, small_config

GRASPS = (1, 16, 64, 150, 256, 1024)
NUM_NODES = 64  # about the size of TaskGrasp's pruned WordNet graph with tasks


def measure(model, variables, batch, repeats: int) -> tuple[float, float, float]:
    """Returns (latency s, peak memory MB, compile s) of the jitted full call."""
    start = time.perf_counter()
    compiled = jax.jit(lambda v, b: model.apply(v, b)).lower(variables, batch).compile()
    compile_s = time.perf_counter() - start
    mem = compiled.memory_analysis()
    peak = (mem.temp_size_in_bytes + mem.argument_size_in_bytes + mem.output_size_in_bytes) / 2**20
    if repeats:
        latency = time_call(lambda: compiled(variables, batch), repeats=repeats, warmup=1)
    else:
        start = time.perf_counter()
        block(compiled(variables, batch))
        latency = time.perf_counter() - start
    return latency, peak, compile_s


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="paper", choices=["paper", "small"])
    parser.add_argument("--max-v1-grasps", type=int, default=150)
    parser.add_argument("--grasps", type=int, nargs="+", default=list(GRASPS))
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    config = {"paper": paper_config, "small": small_config}[args.config]()
    print(machine_line())
    print(f"config: {args.config}, {config.num_points} points, K = {NUM_NODES} graph nodes, Bt = 1")
    init_batch = dummy_input(config.num_points, NUM_NODES, grasps=2)
    models = {name: cls(config, NUM_NODES)
              for name, cls in (("v2", GCNGraspV2), ("v1", GCNGraspV1))}
    variables = {name: jax.jit(m.init)(jax.random.key(0), init_batch) for name, m in models.items()}

    results = {}
    for b in args.grasps:
        batch = dummy_input(config.num_points, NUM_NODES, grasps=b, seed=b)
        results["v2", b] = measure(models["v2"], variables["v2"], batch, args.repeats)
        if b <= args.max_v1_grasps:
            results["v1", b] = measure(models["v1"], variables["v1"], batch,
                                       args.repeats if b <= 16 else 0)
        print(f"  B = {b}: done", flush=True)

    base = results.get(("v2", 16))
    rows = []
    for b in args.grasps:
        v2_s, v2_mb, _ = results["v2", b]
        v1 = results.get(("v1", b))
        rows.append([
            b,
            f"{v2_s * 1e3:.1f}",
            f"{v2_s / base[0]:.2f}" if base else "-",
            f"{v2_mb:.1f}",
            f"{v1[0] * 1e3:.0f}" if v1 else "skipped",
            f"{v1[1]:.1f}" if v1 else "skipped",
            f"{v1[0] / v2_s:.1f}" if v1 else "skipped",
        ])
    print_table(
        ["B", "v2 ms", "v2(B)/v2(16)", "v2 peak MB", "v1 ms", "v1 peak MB", "v1/v2"], rows
    )
    if base and ("v2", 1024) in results:
        growth = results["v2", 1024][1] - base[1]
        print(f"v2 memory growth 16 -> 1024: {growth:.1f} MB (target < 100)")
        print(f"v2(1024)/v2(16): {results['v2', 1024][0] / base[0]:.2f} (target <= 1.3)")
    if ("v1", 150) in results:
        print(f"v1/v2 at B = 150: {results['v1', 150][0] / results['v2', 150][0]:.1f} "
              "(target >= 20)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
