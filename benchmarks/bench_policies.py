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

Run: python -m benchmarks.bench_policies [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from benchmarks.common import machine_line, print_table
from jaxgrasp.world import camera
from jaxgrasp.world import episode as world_episode
from planner import voxels
from planner.bench import build as benchmark, policies
from planner.bench.scoring import OracleScorer, ScoringTask


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(machine_line())
    s = benchmark.BuildSettings()
    ep = world_episode.make_episode("cup", "drink", 1, num_views=s.views,
                                    intr=camera.Intrinsics().scaled(s.image_scale))
    first = ep.fused([ep.initial]).target()
    field = OracleScorer().score([first.points], [np.zeros((0, 4, 4))], [np.zeros((0, 2, 3))],
                                 ScoringTask(ep.class_name, ep.task, ep.region), 0)[0].affordance_at
    origin = first.points.mean(0)
    obs = benchmark.observation(ep, [ep.initial], origin, field, s, np.random.default_rng(0),
                                view_outcomes=np.zeros(s.views, np.float32))
    config = policies.PolicyConfig()
    rows = []
    for p, policy in enumerate(policies.POLICIES.values()):
        key = jax.random.PRNGKey(p)
        compile_s = benchmark.decide(policy, key, obs, config).seconds
        times = sorted(benchmark.decide(policy, key, obs, config).seconds
                       for _ in range(args.repeats))
        rows.append([policy.title, f"{1e3 * times[len(times) // 2]:.2f}", f"{1e3 * compile_s:.0f}"])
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
    rows.append(["(grid update from one depth image)", f"{1e3 * sorted(times)[len(times) // 2]:.2f}",
                 f"{1e3 * compile_s:.0f}"])
    affordance_vp = float(rows[list(policies.POLICIES).index("affordance_vp")][1])
    print(f"\nR = {s.views} views, N = {s.cloud_points}, M = {s.obstacle_points}, grid "
          f"{s.grid_size}^3, {args.repeats} repeats; ratio = median / Affordance-VP's median")
    for row in rows:
        row.append(f"{float(row[1]) / affordance_vp:.2f}")
    print_table(["policy", "median ms", "first call ms (compile)", "ratio"], rows)


if __name__ == "__main__":
    main()
