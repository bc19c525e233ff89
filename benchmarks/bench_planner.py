"""Affordance-VP view scoring: jitted JAX (pruned and brute-force occlusion query) vs NumPy.

Run from the repo root (package installed, or PYTHONPATH=.):
  JAX_PLATFORMS=cpu .venv/bin/python benchmarks/bench_planner.py [--quick]

Workloads (views x targets x obstacles): W1 = 1024 x 256 x 4096, W2 = 4096 x 1024 x 16384, and
for the memory claim only (compiled, not run) W3 = 4096 x 2048 x 16384. NumPy is timed on a
subset of the views and scaled linearly (its cost is exactly linear in V); accuracy is checked
against float64 NumPy on a subset of views. Two NumPy baselines: the float32 reference loop
(`planner.reference`, vectorised over points only) and the strongest NumPy we could write:
float64, per view one [T, M] block through a matmul (`t = D U^T`, `perp^2 = |d|^2 - t^2`, safe in
float64). The jitted planner runs side by side with `occlusion_query="brute"` (the reference),
with "pruned" (the default) at XLA:CPU's default vector width ("pruned256") and with
`planner.config.COMPILER_OPTIONS` (512-bit, as the planner's own jits), and with the views also
split over one JAX CPU device per core ("split<cores>", `PlannerConfig.view_devices`; XLA:CPU runs
the pruned query's loops on one core); every d_i is compared with the brute force's entry by
entry.
Prints one table and a line per workload for the vectorised baseline.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from planner import PlannerConfig, Scene, candidate_views, reference
from planner.config import COMPILER_OPTIONS
from planner.losses import view_losses_unchecked
from planner.occlusion import brute_min_perp_distance, min_perp_distance
from planner.sharding import split_views

WORKLOADS = {"W1": (1024, 256, 4096), "W2": (4096, 1024, 16384)}
NUMPY_VIEWS = {"W1": 64, "W2": 4}
CORES = os.cpu_count() or 1
# Row label -> (PlannerConfig settings, XLA compiler options). "pruned256" is the pruned query at
# XLA:CPU's default vector width; the split row needs one JAX CPU device per core (main()).
QUERIES = {"brute": (dict(occlusion_query="brute"), COMPILER_OPTIONS),
           "pruned256": (dict(occlusion_query="pruned"), None),
           "pruned": (dict(occlusion_query="pruned"), COMPILER_OPTIONS)}
if CORES > 1:
    QUERIES[f"split{CORES}"] = (dict(occlusion_query="pruned", view_devices=CORES),
                                COMPILER_OPTIONS)


def make_scene(v, t, m, seed=0):
    """Views on the default band; targets a blob; obstacles: the object's other points + clutter."""
    rng = np.random.default_rng(seed)
    cfg = PlannerConfig()
    pos = np.asarray(candidate_views(v, 0.5, cfg.min_elevation_deg, cfg.max_elevation_deg,
                                     density=8))
    x = rng.normal(scale=0.02, size=(t, 3)) + [0.04, 0, 0.03]
    z = rng.random(t)
    obs = np.concatenate([rng.normal(scale=0.05, size=(m // 2, 3)),
                          rng.uniform(-0.25, 0.25, size=(m - m // 2, 3))])
    f32 = lambda a: a.astype(np.float32)
    return (f32(pos), f32(x), f32(z), np.ones(t, bool), f32(obs), np.ones(m, bool),
            np.zeros(3, np.float32))


def numpy_vectorised(positions, targets, weights, obstacles, radius=0.03, scale=1000.0):
    """L_occ [V] in float64, per view one targets x obstacles block (the strong NumPy baseline)."""
    w = weights / weights.sum()
    occ = np.empty(len(positions))
    for j, p in enumerate(positions):
        rel = targets - p
        length = np.sqrt(np.einsum("ij,ij->i", rel, rel))
        u = rel / length[:, None]
        d = obstacles - p
        sq_o = np.einsum("ij,ij->i", d, d)
        t = u @ d.T                                                 # [T, M]
        perp_sq = sq_o[None, :] - t * t
        kept = (t > 0) & (t < length[:, None]) & (perp_sq < radius * radius)
        dist = np.sqrt(np.maximum(np.where(kept, perp_sq, np.inf).min(axis=1), 0.0))
        occ[j] = w @ (1.0 / (1.0 + scale * dist))
    return occ


def matmul_flops(n=2048, reps=5):
    a = jnp.ones((n, n), jnp.float32)
    f = jax.jit(lambda a: a @ a)
    f(a).block_until_ready()
    start = time.perf_counter()
    for _ in range(reps):
        f(a).block_until_ready()
    return 2 * n**3 * reps / (time.perf_counter() - start)


def kernel_args(args):
    """`view_losses_unchecked`'s (targets, centroid, views) of `make_scene`'s arrays."""
    pos, x, z, tmask, obs, omask, c = args
    return Scene(x, z, tmask, obs, omask), c, pos


def compiled(args, cfg, options=COMPILER_OPTIONS):
    start = time.perf_counter()
    exe = jax.jit(view_losses_unchecked, compiler_options=options).lower(
        *kernel_args(args), cfg).compile()
    seconds = time.perf_counter() - start
    mem = exe.memory_analysis()
    peak = mem.temp_size_in_bytes + mem.argument_size_in_bytes + mem.output_size_in_bytes
    return exe, seconds, peak


def timed_planner(args, cfg, reps, options):
    exe, compile_s, peak = compiled(args, cfg, options)
    out = exe(*kernel_args(args), cfg)
    jax.block_until_ready(out)
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        jax.block_until_ready(exe(*kernel_args(args), cfg))
        times.append(time.perf_counter() - start)
    return out, dict(compile_s=compile_s, jax_s=min(times), peak_mb=peak / 2**20)


def queries() -> dict:
    """The rows this machine can run (the split row needs more than one local device)."""
    return {k: v for k, v in QUERIES.items()
            if v[0].get("view_devices", 1) <= jax.local_device_count()}


def brute_d(args, cfg):
    """d [V, T] of the brute-force query, the reference every other row is compared with."""
    pos, x, obs, mask = args[0], args[1], args[4], args[5]
    return np.asarray(jax.jit(brute_min_perp_distance, static_argnums=(5, 6))(
        pos, x, obs, mask, cfg.cylinder_radius, cfg.view_chunk, cfg.obstacle_chunk))


def d_difference(args, cfg, brute, settings, options):
    """(max |d - d_brute| over finite entries, whether they are bitwise equal) for the query of
    `settings` compiled with `options`."""
    pos, x, obs, mask = args[0], args[1], args[4], args[5]
    split = lambda *a: split_views(min_perp_distance, *a,
                                   devices=settings.get("view_devices", 1))
    pruned = np.asarray(jax.jit(split, compiler_options=options)(pos, x, obs, mask,
                                                                 cfg.cylinder_radius))
    both = np.isfinite(brute) & np.isfinite(pruned)
    same_inf = np.array_equal(np.isinf(brute), np.isinf(pruned))
    diff = float(np.max(np.abs(brute[both] - pruned[both]), initial=0.0)) if same_inf else np.inf
    return diff, bool(np.array_equal(brute, pruned))


def bench(name, cfg, reps, numpy_reps=1):
    v, t, m = WORKLOADS[name]
    args = make_scene(v, t, m)
    rows = {}
    for query, (settings, options) in queries().items():
        out, rows[query] = timed_planner(args, cfg.replace(**settings), reps, options)

    k = NUMPY_VIEWS[name]
    sub = (args[0][:k],) + args[1:]
    start = time.perf_counter()
    reference.view_losses(*sub)
    numpy_s = (time.perf_counter() - start) * v / k

    f64 = [a.astype(np.float64) if a.dtype.kind == "f" else a for a in sub]
    want = reference.view_losses(*f64)
    err = [float(np.max(np.abs(np.asarray(g)[:k] - w))) for g, w in zip(out, want)]
    kv = 4 * k
    vec_args = [a.astype(np.float64) for a in (args[0][:kv], args[1], args[2], args[4])]
    times = []
    for _ in range(numpy_reps):          # best of a few, as the JAX rows (noise only adds time)
        start = time.perf_counter()
        strong = numpy_vectorised(*vec_args)
        times.append(time.perf_counter() - start)
    vec_s = min(times) * v / kv
    err.append(float(np.max(np.abs(np.asarray(out.occ)[:kv] - strong))))
    brute = brute_d(args, cfg)
    checks = {query: d_difference(args, cfg, brute, *queries()[query]) for query in rows
              if query != "brute"}
    for query, row in rows.items():
        row.update(name=name, query=query, shape=f"{v}x{t}x{m}", numpy_s=numpy_s,
                   numpy_views=k, speedup=numpy_s / row["jax_s"], vec_s=vec_s, vec_views=kv,
                   vec_reps=numpy_reps, reps=reps,
                   vec_speedup=vec_s / row["jax_s"], rate=v * t * m / row["jax_s"], err=err)
    return rows, checks


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="W1 only")
    opts = parser.parse_args()
    if CORES > 1:
        jax.config.update("jax_num_cpu_devices", CORES)   # before JAX's first use
    cfg = PlannerConfig()
    flops = matmul_flops()
    print(f"devices: {jax.devices()}  cpu cores visible: {os.cpu_count()} "
          f"(shared with other users: timings are noisy)")
    print(f"float32 matmul 2048^2: {flops / 1e9:.1f} GFLOP/s; config view_chunk="
          f"{cfg.view_chunk} obstacle_chunk={cfg.obstacle_chunk}; compiler options "
          f"{COMPILER_OPTIONS} (pruned256: XLA's defaults)")
    results = [bench("W1", cfg, reps=30, numpy_reps=3)]
    if not opts.quick:
        results.append(bench("W2", cfg, reps=2))
    head = (f"{'load':4} {'query':>9} {'VxTxM':>16} {'compile s':>9} {'jax s':>8} {'numpy s*':>9} "
            f"{'speedup':>8} {'Geval/s':>8} {'peak MB':>8} {'err orient':>10} {'err occ':>9} "
            f"{'err elev':>9}")
    print(head)
    for rows, _ in results:
        for r in rows.values():
            print(f"{r['name']:4} {r['query']:>9} {r['shape']:>16} {r['compile_s']:9.2f} "
                  f"{r['jax_s']:8.3f} {r['numpy_s']:9.1f} {r['speedup']:7.1f}x "
                  f"{r['rate'] / 1e9:8.2f} {r['peak_mb']:8.1f} {r['err'][0]:10.1e} "
                  f"{r['err'][1]:9.1e} {r['err'][2]:9.1e}")
    for rows, checks in results:
        b = rows["brute"]
        print(f"{b['name']}: numpy float64 vectorised (one T x M block per view, best of "
              f"{b['vec_reps']} on {b['vec_views']} views, scaled) {b['vec_s']:.2f} s; "
              f"jax brute {b['jax_s']:.3f} s "
              f"= {b['vec_speedup']:.1f}x; max |occ_jax - occ_numpy64| {b['err'][3]:.1e}")
        for query, (d_diff, bitwise) in checks.items():
            p = rows[query]
            print(f"  {query}: {p['jax_s']:.3f} s = {p['vec_speedup']:.1f}x the float64 NumPy, "
                  f"{b['jax_s'] / p['jax_s']:.2f}x the brute force; max |d - d_brute| "
                  f"{d_diff:.1e} (bitwise equal: {bitwise})")
    rows = [r for rows, _ in results for r in rows.values()]
    print("jax s: the best of " + ", ".join(f"{r['reps']} calls on {r['name']}"
                                        for r in rows[::len(queries())]) + ", compiled.")
    print("* numpy (float32, loop over views, vectorised over points) timed on "
          + ", ".join(f"{r['numpy_views']} views of {r['name']}" for r in rows[::len(queries())])
          + " and scaled to all views; errors: max |jax - float64 numpy| on those views.")
    print("  Geval/s = (view, target, obstacle) triples of the brute force per second (the pruned"
          " query tests fewer); ~20 flops each, so the brute force runs at "
          f"{rows[0]['rate'] * 20 / flops:.1%} of the matmul rate on W1.")
    if not opts.quick:
        args = make_scene(4096, 2048, 16384)
        for query, (settings, options) in queries().items():
            _, seconds, peak = compiled(args, cfg.replace(**settings), options)
            print(f"W3 4096x2048x16384 {query} (compiled only): compile {seconds:.2f} s, "
                  f"peak memory {peak / 2**20:.1f} MB (< 4 GB)")


if __name__ == "__main__":
    main()
