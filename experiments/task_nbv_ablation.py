"""Task-NBV's ideas one at a time, by lookup on a built benchmark folder.

For every episode the initial observation's occupancy grid is rebuilt from the episode's initial
depth view (the episode is re-rendered from its seed; the stored planner inputs give the frame and
the target box, so the grid is the one the build's policies saw), Task-NBV's terms are computed
for each variant (`VARIANTS`: the rear-side IG as the baseline, the affordance weighting, the
target-surface rule, the ray grid, the field's sigma, the visible-unknown term), each variant's
choice (argmax over the views but the initial one, ties at random) is looked up in the tables,
and the seen-grasp AP after one planned view is printed, mean over pairs and per pair, beside the
policies the build recorded. The terms are cached in FOLDER/task_nbv_terms.npz.

Run: python -m experiments.task_nbv_ablation results/benchmark_hidden [--metric ap_gt_both]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.common import machine_line
from planner import Scene, Views, voxels
from planner.bench import build, outcomes, rows
from planner.task_nbv import TaskNBVConfig, task_gains

VARIANTS = {"any32": TaskNBVConfig(rays=(32, 24), target_surface_only=False),
            "target32": TaskNBVConfig(rays=(32, 24)),
            "default": TaskNBVConfig(),
            "s15": TaskNBVConfig(sigma=0.015), "s60": TaskNBVConfig(sigma=0.06)}
CACHE = "task_nbv_terms.npz"


def _initial_grid(tables, e, ep, s):
    """The occupancy grid, target box and camera of episode `e`'s initial observation."""
    origin = ep.fused([ep.initial]).target().points.mean(0)
    pts, mask = tables["points"][e], tables["mask"][e]
    lo, hi = pts[mask].min(0) - s.box_margin, pts[mask].max(0) + s.box_margin
    grid = voxels.empty_grid((lo + hi) / 2, s.grid_size, s.grid_extent)
    cam = voxels.depth_camera(ep.intrinsics)
    pose = ep.poses[ep.initial].copy()
    pose[:3, 3] -= origin
    grid = voxels.integrate_depth(grid, ep.views[ep.initial].image.depth,
                                  pose.astype(np.float32), cam)
    return grid, lo, hi, cam, (ep.scene.centre - origin).astype(np.float32)


def terms(folder: Path) -> dict:
    """name -> [E, R]: each variant's rear and unknown terms and the plain rear-side IG."""
    path = folder / CACHE
    if path.is_file():
        return dict(np.load(path))
    bench = outcomes.load_benchmark(folder)
    tables, meta = bench.tables, bench.meta
    s = build.settings_of(meta)
    out = {f"{k}_{v}": [] for k in ("rear", "unknown") for v in VARIANTS}
    out["rear_plain"] = []
    for e in tqdm(range(len(tables["pair"])), desc="episodes"):
        ep = rows.make_episode(meta["pairs"][tables["pair"][e]], int(tables["episode_seed"][e]), s)
        if ep.initial != tables["initial_index"][e]:
            raise ValueError(f"{folder}: episode {e} does not re-render as built")
        grid, lo, hi, cam, look = _initial_grid(tables, e, ep, s)
        scene = Scene(tables["points"][e], tables["affordance"][e], tables["mask"][e])
        views = Views(tables["view_positions"][e], look, lo, hi, cam)
        for name, config in VARIANTS.items():
            g = task_gains(scene, grid, views, config, unknown_term=True)
            out[f"rear_{name}"].append(np.asarray(g.rear))
            out[f"unknown_{name}"].append(np.asarray(g.unknown))
        plain = voxels.view_gains(grid, tables["view_positions"][e], look, lo, hi, cam,
                                  np.zeros(grid.log_odds.size, np.float32))
        out["rear_plain"].append(np.asarray(plain.rear_side))
    out = {k: np.stack(v) for k, v in out.items()}
    np.savez(path, **out)
    return out


def _scaled(t):
    top = t.max(1, keepdims=True)
    return np.where(top > 0, t / np.where(top > 0, top, 1), 0)


def lookup(tables, scores, metric, seed=0):
    """[E] the metric at each episode's argmax of `scores` [E, R] (initial view excluded)."""
    e = np.arange(len(scores))
    scores = np.array(scores, np.float64)
    scores[e, tables["initial_index"]] = -np.inf
    tie = np.random.default_rng(seed).random(scores.shape)
    best = np.argmax(np.where(scores == scores.max(1, keepdims=True), tie, -1), axis=1)
    return tables[metric][e, best]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--metric", default="ap_gt_both")
    args = parser.parse_args()
    print(machine_line())
    bench = outcomes.load_benchmark(args.folder)
    tables, meta = bench.tables, bench.meta
    g = terms(args.folder)
    pair = tables["pair"]
    e = np.arange(len(pair))

    def row(name, values):
        per = [values[pair == i].mean() for i in range(len(meta["pairs"]))]
        print(f"{name:36s} {100 * np.mean(per):6.1f}  " + " ".join(f"{100 * x:5.1f}" for x in per))

    print(f"{args.metric} after one planned view x 100: mean over pairs, then "
          + ", ".join(meta["pairs"]))
    for p, name in enumerate(meta["policies"]):
        if name == "oracle":
            t = tables[args.metric].copy()
            t[e, tables["initial_index"]] = -1
            row("oracle (recorded table)", t.max(1))
        elif name != "initial":
            row(f"{name} (recorded)", tables[args.metric][e, tables["policy_choice"][:, p, 0]])
    row("rear-side IG (recomputed)", lookup(tables, g["rear_plain"], args.metric))
    for v in VARIANTS:
        row(f"rear {v}", lookup(tables, g[f"rear_{v}"], args.metric))
        row(f"unknown {v}", lookup(tables, g[f"unknown_{v}"], args.metric))
        row(f"rear+0.25unk {v}", lookup(tables, _scaled(g[f"rear_{v}"])
                                        + 0.25 * _scaled(g[f"unknown_{v}"]), args.metric))


if __name__ == "__main__":
    main()
