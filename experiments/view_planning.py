"""The view-planning benchmark end to end: build (timed) then the tables.

Builds (or resumes) a benchmark folder with `planner.bench.build_benchmark` and prints
`jaxgrasp benchmark run`'s tables (`planner.bench.run_benchmark`), with the build's wall and CPU
time per episode and the estimate for the default build (4 pairs x 30 episodes x 48 views) from
them. On a shared machine the CPU
time is the honest measure (wall time includes waiting for the other processes).

Run: python -m experiments.view_planning --out runs/bench [--quick] [--pairs ...]
     [--episodes 2] [--views 48]
"""

from __future__ import annotations

import argparse
import time

from benchmarks.common import machine_line
from planner.bench.build import BuildSettings, build_benchmark, parse_pairs
from planner.bench.results import run_benchmark


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--pairs", default="paper")
    parser.add_argument("--episodes", type=int, default=None)
    parser.add_argument("--views", type=int, default=None)
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args()
    print(machine_line())
    given = {k: v for k, v in (("episodes", args.episodes), ("views", args.views)) if v is not None}
    kw = dict(pairs=parse_pairs(args.pairs), **given)
    settings = BuildSettings.quick(**kw) if args.quick else BuildSettings(**kw)
    wall, cpu = time.perf_counter(), time.process_time()
    build_benchmark(args.out, settings, overwrite=args.overwrite)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    count = len(settings.pairs) * settings.episodes
    full = 4 * 30 * 48 / (count * settings.views)
    print(f"build: {count} episodes x {settings.views} views in {wall:.0f} s wall, {cpu:.0f} s "
          f"CPU (this process, all threads): {wall / count:.1f} s wall, {cpu / count:.1f} s CPU "
          f"per episode (model load and compilation included; 0 for resumed episodes)")
    print(f"estimate for the default build (4 x 30 x 48, scaling with episodes x views): "
          f"{wall * full / 60:.0f} min wall at this load, {cpu * full / 60:.0f} min CPU")
    print(run_benchmark(args.out).format())


if __name__ == "__main__":
    main()
