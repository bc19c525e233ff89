"""Build throughput against worker count, and what a cluster would do for a large study.

Builds the same fresh benchmark (`--pairs`, `--episodes` per pair, 48 views, the network
frontend) with each `--workers` count in turn and reads the episode files' write times:

- startup: from the call to the first episode file (model loading and first compiles, once per
  worker, however many episodes follow);
- steady throughput: episodes per second between the first and the last file, which is what
  more workers multiply (each worker builds whole episodes; nothing is shared between them).

From the one-worker steady rate it projects a `--study`-episode study on `--cluster` workers
(one worker per core, each at this machine's one-worker rate: an upper bound on a real cluster,
which adds scheduling and file-system latency) and writes a small figure. Run it on a quiet
machine: the two cores are the measurement.

Run: python -m benchmarks.bench_scaling [--workers 1 2] [--episodes 4] [--figure FILE]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from benchmarks.common import machine_line, print_table
from planner.bench import build


def timed_build(out: Path, s: build.BuildSettings, workers: int) -> tuple[float, float, int]:
    """(startup s, steady episodes/s, episodes) of a fresh build of `s` into `out`."""
    start = time.time()
    build.build_benchmark(out, s, progress=False, workers=workers)
    stamps = sorted(p.stat().st_mtime for p in (out / "episodes").glob("*.npz"))
    if len(stamps) < workers + 1:
        raise ValueError(f"--episodes: too few episodes ({len(stamps)}) to time {workers} workers")
    # The first `workers` files end each worker's first episode: the steady rate starts there.
    first = stamps[workers - 1]
    return first - start, (len(stamps) - workers) / (stamps[-1] - first), len(stamps)


def project(startup: float, rate: float, study: int, workers: int) -> float:
    """Hours for `study` episodes on `workers` workers of one-worker `rate` episodes/s each."""
    return (startup + study / (rate * workers)) / 3600.0


def figure(path: Path, measured: dict, startup: float, rate: float, study: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(8, 3.2))
    counts = sorted(measured)
    a.plot(counts, [measured[w] for w in counts], "o-", label="measured")
    a.plot(counts, [rate * w for w in counts], "--", color="grey", label="linear")
    a.set(xlabel="workers (this machine)", ylabel="episodes / s", xticks=counts)
    a.legend(frameon=False)
    cluster = [1, 2, 10, 100, 1000]
    b.loglog(cluster, [project(startup, rate, study, w) for w in cluster], "o-")
    b.set(xlabel="workers (one per core)", ylabel="hours",
          title=f"{study:,} episodes, projected", xticks=cluster)
    b.set_xticklabels([str(w) for w in cluster])
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--pairs", default="pan:pour,mug:pour")
    ap.add_argument("--episodes", type=int, default=4, help="episodes per pair")
    ap.add_argument("--protocol", default="paper")
    ap.add_argument("--views", type=int, default=48)
    ap.add_argument("--study", type=int, default=10_000)
    ap.add_argument("--cluster", type=int, default=100)
    ap.add_argument("--figure", type=Path, default=None)
    args = ap.parse_args()
    print(machine_line())
    s = build.BuildSettings(protocol=args.protocol, pairs=build.parse_pairs(args.pairs),
                            episodes=args.episodes, views=args.views, seed=103)
    measured, rows = {}, []
    for workers in args.workers:
        with tempfile.TemporaryDirectory() as tmp:
            startup, rate, n = timed_build(Path(tmp) / "b", s, workers)
        measured[workers] = rate
        rows.append([workers, n, f"{startup:.1f}", f"{rate:.3f}", f"{1 / rate:.2f}",
                     f"{rate / measured[args.workers[0]]:.2f}"])
    print(f"{args.protocol}, pairs {args.pairs}, {args.episodes} episodes each, {s.views} views, "
          f"proposals {s.proposals}:")
    print_table(["workers", "episodes", "startup s", "episodes/s", "s/episode", "speed-up"],
                rows)
    one = measured.get(1, measured[args.workers[0]] / args.workers[0])
    startup = float(rows[0][2])
    print(f"\nprojection: {args.study:,} episodes on {args.cluster} workers at this machine's "
          f"one-worker rate ({1 / one:.2f} s/episode) and startup ({startup:.0f} s): "
          f"{project(startup, one, args.study, args.cluster):.2f} h "
          f"(one worker: {project(startup, one, args.study, 1):.1f} h)")
    if args.figure:
        figure(args.figure, measured, startup, one, args.study)
        print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
