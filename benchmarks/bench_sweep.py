"""Planner sweeps and tuning on outcome tables of the default benchmark's size (synthetic).

Run from the repo root:
  JAX_PLATFORMS=cpu .venv/bin/python benchmarks/bench_sweep.py [--episodes 120] [--trials 40]
  JAX_PLATFORMS=cpu .venv/bin/python benchmarks/bench_sweep.py --occlusion [--episodes 16]

Synthesises an outcome folder with the default benchmark's shapes (4 pairs x 30 episodes x 48
views, N = 2048 points, M = 2048 obstacles; `tests/outcome_tables.py`, outcomes a noisy function
of L_nbv at hidden weights), then prints: the 21 x 11 (w1, w2) sweep's wall time (first call with
compilation, then warm); the compiled XLA temp memory of one sweep chunk at 1,024 settings and of
`plan_batch` unchunked vs chunked over scenes; and the TPE tuning curve against the grid optimum.
With `--occlusion` it prints instead a percentile x cylinder_radius sweep (4 x 5 loss settings, so
L_occ is recomputed per setting) run with the brute-force and with the pruned occlusion query,
their wall times and whether every best index agrees, on one JAX CPU device per core (the sweep
shards its episodes over them).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from outcome_tables import make_outcome_folder  # noqa: E402

from benchmarks.common import machine_line  # noqa: E402
from planner import PlannerConfig, pipeline
from planner.bench import sweep, tune  # noqa: E402
from planner.bench.outcomes import load_benchmark  # noqa: E402
from planner.config import COMPILER_OPTIONS

PAIRS = ("pan:pour", "watering_can:dispense", "brush:brush", "cup:drink")


def timed(fn):
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def temp_mb(lowered):
    return lowered.compile().memory_analysis().temp_size_in_bytes / 2**20


def occlusion_sweep(outcomes, episodes):
    """Loss settings that change L_occ: the brute-force against the pruned query, same sweep."""
    grids = [sweep.parse_grid("percentile=80:95:4"),
             sweep.parse_grid("cylinder_radius=0.01:0.05:5")]
    fields, settings = sweep.grid_settings(grids)
    capacity = sweep.default_target_capacity(fields, settings, 2048)
    best, seconds = {}, {}
    for query in ("brute", "pruned"):
        config = PlannerConfig(target_capacity=capacity, occlusion_query=query)
        run = lambda: sweep.best_indices(outcomes, fields, settings, config, chunk=8)
        _, cold = timed(run)
        best[query], seconds[query] = timed(run)
        print(f"percentile x cylinder_radius sweep (4 x 5 = 20 loss settings) over {episodes} "
              f"episodes x 48 views, {query} query: {cold:.2f} s first call (compiling), "
              f"{seconds[query]:.2f} s warm")
    same = np.array_equal(best["brute"], best["pruned"])
    print(f"pruned/brute on the sweep: {seconds['brute'] / seconds['pruned']:.2f}x; "
          f"every best index equal: {same}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=120)
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--occlusion", action="store_true",
                        help="only the percentile x cylinder_radius sweep, brute vs pruned query")
    opts = parser.parse_args()
    if opts.occlusion and (os.cpu_count() or 1) > 1:
        # One JAX CPU device per core (before JAX's first use): the sweep spreads its episodes
        # over them, so the pruned query's loops, which XLA:CPU runs on one core, use them all.
        jax.config.update("jax_num_cpu_devices", os.cpu_count())
    print(machine_line())
    folder = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    _, build_s = timed(lambda: make_outcome_folder(folder, opts.episodes, 48, 2048, 2048, PAIRS,
                                                   true_w1=0.45, true_w2=0.15))
    outcomes = load_benchmark(folder)
    print(f"synthetic outcome folder: {opts.episodes} episodes x 48 views, N = M = 2048 "
          f"({build_s:.1f} s to build)")
    if opts.occlusion:
        occlusion_sweep(outcomes, opts.episodes)
        return

    fields, settings = sweep.grid_settings([sweep.parse_grid("w1=0:1:21"),
                                            sweep.parse_grid("w2=0:0.5:11")])
    config = PlannerConfig(target_capacity=sweep.default_target_capacity(fields, settings, 2048))
    run = lambda: sweep.best_indices(outcomes, fields, settings, config, chunk=8)
    best, cold_s = timed(run)
    best, warm_s = timed(run)
    objective = sweep.score(outcomes, best, "ap").mean(axis=1)
    k = int(np.argmax(objective))
    print(f"21 x 11 (w1, w2) sweep over {opts.episodes} episodes: {cold_s:.2f} s first call "
          f"(compiling), {warm_s:.2f} s warm; best w1={settings[k, 0]:.2f} "
          f"w2={settings[k, 1]:.2f} ap {objective[k]:.4f}")

    # Memory: one sweep chunk (8 episodes) at 1,024 weight settings, and plan_batch on scenes.
    a = outcomes.tables
    episodes = sweep.episode_scenes(a, slice(0, 8))
    r = a["view_positions"].shape[1]
    weights_only = sweep.VPSettings(config, {}, jnp.zeros((1024, 2), jnp.float32),
                                    jnp.zeros(1024, jnp.int32))
    lowered = sweep._sweep_chunk.lower(episodes, a["initial_index"][:8].astype(np.int32),
                                       np.tile(np.arange(r, dtype=np.int32), (8, 1)),
                                       weights_only, scores=sweep.vp_scores)
    print(f"sweep chunk (8 episodes x 1024 settings x 48 views): XLA temp {temp_mb(lowered):.0f}"
          f" MB; 1000 episodes run as 125 such calls (outputs [1024, 1000] int32: 4 MB)")
    views = jnp.asarray(np.tile(a["view_positions"][:1, :1], (1, 1024, 1))
                        + np.linspace(0, 1e-3, 1024)[None, :, None], jnp.float32)
    plan_batch = jax.jit(pipeline.plan_batch_unchecked, static_argnames=("sweep",),
                         compiler_options=COMPILER_OPTIONS)    # plan_batch's own program
    for b in (1, 8):
        scenes = jax.tree.map(lambda x: jnp.asarray(np.repeat(x, b, 0)),
                              sweep.episode_scenes(a, slice(0, 1))[0])
        row = []
        for chunk in (b, 1):
            low = plan_batch.lower(scenes, jnp.repeat(views, b, 0),
                                   PlannerConfig(scene_chunk=chunk))
            row.append(temp_mb(low))
        print(f"plan_batch {b} scenes x 1024 views x 2048 points: XLA temp {row[0]:.0f} MB "
              f"unchunked (scene_chunk={b}), {row[1]:.0f} MB with scene_chunk=1")

    # Tuning: TPE on the tuning split against the grid optimum on the same split.
    tuning, held = tune.split_by_instance(outcomes.instance, 0.3, 0)
    grid = sweep.score(outcomes, sweep.best_indices(outcomes, fields, settings, config, 8, tuning),
                       "ap", tuning).mean(axis=1)
    optimum = float(grid.max())
    study = tune.open_study(f"sqlite:///{folder / 'study.db'}", "bench", seed=0)
    _, tune_s = timed(lambda: tune.run_trials(study, outcomes, {"w1": (0, 1), "w2": (0, 0.5)},
                                              tuning, "ap", opts.trials, 8, 8, config, False))
    values = np.maximum.accumulate([t.value for t in sorted(tune.completed(study),
                                                            key=lambda t: t.number)])
    within = np.flatnonzero(values >= 0.99 * optimum)
    reached = int(within[0]) + 1 if len(within) else None
    print(f"TPE (batch 8) on {len(tuning)} tuning episodes: {opts.trials} trials in {tune_s:.1f} s;"
          f" grid optimum {optimum:.4f}; best after 8/16/24/32/40 trials: "
          + " ".join(f"{values[min(i, len(values)) - 1]:.4f}" for i in (8, 16, 24, 32, 40))
          + f"; within 1 % of the grid optimum after {reached} trials")
    tune.best_so_far_figure(folder / "tune_curve.png", values, optimum, "ap")
    print(f"curve: {folder / 'tune_curve.png'}")


if __name__ == "__main__":
    main()
