"""Decision time of every view-selection policy, side by side on one observation.

One cup:drink episode at the benchmark's default sizes (N = 2048 cloud points, M = 4096 obstacle
points, R = 48 recorded views, a 40^3 occupancy grid, 32 x 24 rays per view), the affordance from
the oracle field (the time of a decision does not depend on where the field comes from). Each
policy's first call (compilation) is reported apart from the median of the repeats. What a
decision includes: Affordance-VP the eager checks, target region (percentile, DBSCAN) and L_nbv
over R views; the IG planners rays, gathers and sums over R views on the existing grid (the grid
update from a new depth image is `integrate`, timed on its own row); affordance-weighted IG also
the field at every voxel. The paper's 0.04 s (Affordance-VP) against 0.48 s (GauSS-MI) and 9.2 s
(Active-NGF) compares against planners that fit a scene reconstruction (Gaussian splats, a neural
field) per decision; ours are voxel grids in JAX, so the ratio here says what a fixed-size grid
costs, not what those reconstructions cost.

With `--views 48,1024` every policy also decides among 1024 candidate views (a denser hemisphere
of the same rings and radius, on the same grid and cloud), one column per count. Task-NBV and
rear-side IG run again with their candidate views split over 1 and 2 JAX CPU devices
(`TaskNBVConfig.view_devices`, `view_gains(..., devices=)`; XLA:CPU runs a loop on one core, so
the split uses two): the process starts with `jax_num_cpu_devices` = 2.

Run: python -m benchmarks.bench_policies [--repeats 5] [--views 48,1024]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np

from benchmarks.common import machine_line, print_table
from jaxgrasp.world import camera
from jaxgrasp.world import episode as world_episode
from planner import voxels
from planner.bench import build as benchmark
from planner.bench import policies
from planner.bench import rows as bench_rows
from planner.bench.scoring import OracleScorer, ScoringTask

#: Device counts of the split rows.
SPLIT_DEVICES = (1, 2)


def split_rows(config: policies.PolicyConfig) -> list:
    """(title, policy, config) of Task-NBV and rear-side IG over each of `SPLIT_DEVICES`."""
    task_nbv = policies.POLICIES["task_nbv"]
    out = []
    for d in SPLIT_DEVICES:
        over = dataclasses.replace(config, task_nbv=dataclasses.replace(config.task_nbv,
                                                                         view_devices=d))
        out.append((f"{task_nbv.title}, views over {d} device(s)", task_nbv, over))
    rear = policies.POLICIES["rear_side_ig"]
    for d in SPLIT_DEVICES:
        out.append((f"rear-side IG, views over {d} device(s)", rear,
                    dataclasses.replace(config, view_devices=d)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--views", default="48,1024", help="candidate view counts, comma-separated")
    args = parser.parse_args()
    counts = [int(v) for v in args.views.split(",")]
    jax.config.update("jax_num_cpu_devices", max(SPLIT_DEVICES))   # before JAX's first use
    print(machine_line())
    s = benchmark.BuildSettings()
    ep = world_episode.make_episode("cup", "drink", 1, num_views=s.views,
                                    intr=camera.Intrinsics().scaled(s.image_scale))
    first = ep.fused([ep.initial]).target()
    field = OracleScorer().score([first.points], [np.zeros((0, 4, 4))], [np.zeros((0, 2, 3))],
                                 ScoringTask(ep.class_name, ep.task, ep.region), 0)[0].affordance_at
    origin = first.points.mean(0)
    obs = bench_rows.observation(ep, [ep.initial], origin, field, s, np.random.default_rng(0),
                                view_outcomes=np.zeros(s.views, np.float32))
    config = policies.PolicyConfig()
    variants = {}
    for r in counts:
        positions = world_episode.recorded_poses(ep.scene.centre, r)[:, :3, 3] - origin
        variants[r] = dataclasses.replace(
            obs, view_positions=positions.astype(np.float32), visited=np.zeros(r, bool),
            view_outcomes=np.zeros(r, np.float32), initial=0) if r != s.views else obs
    rows = []
    runs = [(policy.title, policy, config) for policy in policies.POLICIES.values()]
    for p, (title, policy, settings) in enumerate(runs + split_rows(config)):
        key = jax.random.PRNGKey(p)
        row = [title]
        for r in counts:
            compile_s = bench_rows.decide(policy, key, variants[r], settings).seconds
            times = sorted(bench_rows.decide(policy, key, variants[r], settings).seconds
                           for _ in range(args.repeats))
            row += [f"{1e3 * times[len(times) // 2]:.2f}", f"{1e3 * compile_s:.0f}"]
        rows.append(row)
    pose = ep.poses[ep.initial].copy()
    pose[:3, 3] -= origin
    depth, pose = ep.views[ep.initial].image.depth, pose.astype(np.float32)
    cam = voxels.depth_camera(ep.intrinsics)
    start = time.perf_counter()
    jax.block_until_ready(voxels.integrate_depth(obs.grid, depth, pose, cam))
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        jax.block_until_ready(voxels.integrate_depth(obs.grid, depth, pose, cam))
        times.append(time.perf_counter() - start)
    rows.append(["(grid update from one depth image)",
                 f"{1e3 * sorted(times)[len(times) // 2]:.2f}", f"{1e3 * compile_s:.0f}"]
                + ["-", "-"] * (len(counts) - 1))
    affordance_vp = float(rows[list(policies.POLICIES).index("affordance_vp")][1])
    print(f"\nN = {s.cloud_points}, M = {s.obstacle_points}, grid {s.grid_size}^3, "
          f"{args.repeats} repeats; ratio = median at R = {counts[0]} / Affordance-VP's")
    for row in rows:
        row.append(f"{float(row[1]) / affordance_vp:.2f}")
    heads = [h for r in counts for h in (f"median ms, R={r}", f"first call ms, R={r}")]
    print_table(["policy", *heads, "ratio"], rows)


if __name__ == "__main__":
    main()
