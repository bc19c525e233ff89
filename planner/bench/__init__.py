"""The view-planning test bench: episodes to outcome tables, the policies it compares, the
benchmark's grasp scoring and metrics, sweeps and tuning on outcome tables, figures, the demo and
their CLI commands.

    benchmark = build_benchmark('runs/bench', BuildSettings.quick())   # -> Benchmark
    results = run_benchmark(benchmark)                                 # -> BenchmarkResults
    print(results.format())

It sits on the planning library (`planner`), which never imports it back. Names resolve lazily,
so that `planner.bench.commands` (imported by `jaxgrasp --help`) stays light.
"""

import importlib

_EXPORTS = {
    "Benchmark": "outcomes", "BuildSettings": "build", "build_benchmark": "build",
    "load_benchmark": "outcomes", "merge_shards": "build", "BenchmarkResults": "results",
    "run_benchmark": "results",
}
__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"planner.bench.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'planner.bench' has no attribute {name!r}")
