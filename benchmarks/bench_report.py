"""Size and opening time of the HTML report (its targets: < 20 MB for 4 pairs x 30
episodes, open in < 3 s in Chromium on 2 cores).

    python -m benchmarks.bench_report results/benchmark_paper [--pairs 4] [--opens 5]
    python -m benchmarks.bench_report results/benchmark_hidden --screenshot docs/report.png

Writes the report of the folder's first `--pairs` pairs (all their episodes) to a temp file,
prints its size, the time to write it, then opens it `--opens` times in headless Chromium
(Playwright on the system `chromium`) and prints, per open, the time from navigation start to the
first 3D scene drawn and to the page being ready (side plots drawn), with the load average, and
the median. Run it on a quiet machine: a build or test run beside it slows the software renderer.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from planner.bench import outcomes, report


def subset(tables: dict, meta: dict, pairs: int) -> tuple[dict, dict]:
    """The tables of the episodes of the first `pairs` pairs, meta with those pairs."""
    keep = np.asarray(tables["pair"]) < pairs
    return {k: np.asarray(v)[keep] for k, v in tables.items()}, {**meta,
                                                                "pairs": meta["pairs"][:pairs]}


def open_times(path: Path, opens: int, screenshot: Path | None = None) -> list[tuple[float, float]]:
    """(first drawn ms, ready ms) of `opens` fresh page loads of `path` in headless Chromium;
    the first one's page saved to `screenshot` (PNG) when given."""
    from playwright.sync_api import sync_playwright

    times = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=os.environ.get("JAXGRASP_CHROMIUM",
                                                                   "/usr/bin/chromium"))
        for _ in range(opens):
            context = browser.new_context(viewport={"width": 1400, "height": 1000})
            page = context.new_page()
            page.goto(path.resolve().as_uri())
            page.wait_for_function("window.reportReady !== undefined", timeout=120_000)
            times.append((page.evaluate("window.reportFirstDrawn"),
                          page.evaluate("window.reportReady")))
            print(f"  first scene drawn {times[-1][0]:6.0f} ms, ready {times[-1][1]:6.0f} ms "
                  f"(load average {os.getloadavg()[0]:.1f})")
            if screenshot is not None and len(times) == 1:
                page.screenshot(path=str(screenshot))
            context.close()
        browser.close()
    return times


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", type=Path)
    p.add_argument("--pairs", type=int, default=4)
    p.add_argument("--opens", type=int, default=5)
    p.add_argument("--screenshot", type=Path, default=None, help="PNG of the first open")
    args = p.parse_args()
    bench = outcomes.load_benchmark(args.folder)
    tables, meta = subset(bench.tables, bench.meta, args.pairs)
    start = time.perf_counter()
    episodes = report.benchmark_episodes(tables, meta, args.folder.name)
    with tempfile.TemporaryDirectory() as tmp:
        path = report.write_report(Path(tmp) / "report.html", episodes,
                                   f"benchmark {args.folder.name}", f"{len(episodes)} episodes")
        written = time.perf_counter() - start
        size = path.stat().st_size
        print(f"{args.folder}: {len(tables['pair'])} episodes of {len(meta['pairs'])} pairs, "
              f"{tables['view_positions'].shape[1]} views; report {size / 2**20:.2f} MiB "
              f"(target < 20 MB), written in {written:.1f} s")
        times = open_times(path, args.opens, args.screenshot)
    first = statistics.median(t[0] for t in times)
    ready = statistics.median(t[1] for t in times)
    print(f"median over {len(times)} opens: first scene drawn {first / 1000:.2f} s, ready "
          f"{ready / 1000:.2f} s (target < 3 s)")


if __name__ == "__main__":
    main()
