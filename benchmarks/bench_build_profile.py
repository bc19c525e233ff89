"""Where a benchmark build's time goes, per episode, in one process (warm: compiles excluded).

Builds one warm-up episode, then `--episodes` episodes of the pair under cProfile, and prints the
time per episode of each stage of `planner.bench.rows.build_row`: rendering the episode's views,
the grasp pool and its labels, scoring (the model's share apart), the observations and occupancy
grids, and the policies' decisions, with the number of XLA compilations that happened after the
warm-up (each one a shape seen for the first time). Run it on a quiet machine.

cProfile's overhead falls on Python calls, so it inflates the stages made of many small ones
(the mesh judge, the pool); `--timers` measures the same stages by wall-clock timers around
their functions instead, without the profiler (the stages' sum is not the total: the rest is
bookkeeping between them).

Run: python -m benchmarks.bench_build_profile [--pair pan:pour] [--episodes 3]
     [--protocol hidden] [--views 48] [--proposals network|mesh] [--timers]
"""

from __future__ import annotations

import argparse
import collections
import cProfile
import functools
import importlib
import logging
import pstats
import time

from benchmarks.common import machine_line
from planner.bench import build, policies, rows

#: stage -> (module, attribute) where the build looks the stage's function up ("Class.method" for
#: a method): cProfile's cumulative time of that function is the stage's, and `--timers` wraps it
#: there.
STAGES = {
    "episode (scene, 48 renders, visibility)": ("jaxgrasp.world.episode", "make_episode"),
    "grasp pool and labels": ("planner.bench.rows", "episode_candidates"),
    "scoring, all of it": ("planner.bench.rows", "score_view_sets"),
    "  of which the model": ("planner.bench.scoring", "score_grasps"),
    "  of which anchoring candidates": ("jaxgrasp.world.proposals", "anchored"),
    "  of which fusing clouds": ("jaxgrasp.world.episode", "Episode.fused"),
    "  of which the proposal network": ("planner.bench.frontend", "NetworkFrontend.propose"),
    "  of which judging proposals": ("planner.bench.rows", "judge_proposed"),
    "oracle's redrawn view": ("planner.bench.rows", "redrawn_outcome"),
    "observations and occupancy grids": ("planner.bench.rows", "observation"),
    "policy decisions": ("planner.bench.rows", "decide"),
}


def _lookup(module: str, attribute: str):
    """(the object holding the stage's function, its name there, the function)."""
    owner = importlib.import_module(module)
    *path, name = attribute.split(".")
    for part in path:
        owner = getattr(owner, part)
    return owner, name, getattr(owner, name)


def _install_timers(seconds: dict) -> None:
    """Wraps each stage's function where it is looked up, adding its wall time to `seconds`."""
    for stage, (module, attribute) in STAGES.items():
        owner, name, inner = _lookup(module, attribute)

        @functools.wraps(inner)
        def timed(*args, _inner=inner, _stage=stage, **kwargs):
            start = time.perf_counter()
            try:
                return _inner(*args, **kwargs)
            finally:
                seconds[_stage] += time.perf_counter() - start

        setattr(owner, name, timed)


def _profiled_seconds(stats: dict) -> dict:
    """stage -> cProfile's cumulative seconds of its function (matched by its code object)."""
    out = {}
    for stage, (module, attribute) in STAGES.items():
        code = _lookup(module, attribute)[2].__code__
        key = (code.co_filename, code.co_firstlineno, code.co_name)
        out[stage] = stats[key][3] if key in stats else 0.0
    return out


class _CompileCounter(logging.Handler):
    def __init__(self):
        super().__init__()
        self.count = 0

    def emit(self, record):
        if record.getMessage().startswith("Compiling"):
            self.count += 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pair", default="pan:pour")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--protocol", default="hidden")
    parser.add_argument("--views", type=int, default=48)
    parser.add_argument("--proposals", default="network", choices=("network", "mesh"))
    parser.add_argument("--timers", action="store_true",
                        help="wall-clock timers around the stages instead of cProfile")
    args = parser.parse_args()
    print(machine_line())
    s = build.BuildSettings(protocol=args.protocol, views=args.views, seed=101,
                            proposals=args.proposals)
    scorer = build.make_scorer(s)
    frontend = build.make_frontend(s)
    config = policies.PolicyConfig()
    rows.build_row(args.pair, build.episode_seed(s.seed, args.pair, 99), s, scorer, config,
                   frontend)

    import jax

    counter = _CompileCounter()
    logging.getLogger("jax").addHandler(counter)
    jax.config.update("jax_log_compiles", True)
    timed = collections.defaultdict(float)
    if args.timers:
        _install_timers(timed)
    profile = cProfile.Profile()
    wall = time.perf_counter()
    if not args.timers:
        profile.enable()
    for k in range(args.episodes):
        rows.build_row(args.pair, build.episode_seed(s.seed, args.pair, k), s, scorer, config,
                       frontend)
    profile.disable()
    wall = (time.perf_counter() - wall) / args.episodes
    jax.config.update("jax_log_compiles", False)
    how = "wall-clock timers" if args.timers else "under cProfile"
    print(f"{args.pair}, protocol {args.protocol}, {args.views} views, {args.episodes} episodes "
          f"(warm, one process): {wall:.2f} s per episode ({how}), "
          f"{counter.count / args.episodes:.1f} compilations per episode")
    seconds_of = timed if args.timers else _profiled_seconds(pstats.Stats(profile).stats)
    for stage in STAGES:
        seconds = seconds_of[stage]
        print(f"  {stage:<42} {seconds / args.episodes:6.2f} s  "
              f"{100 * seconds / args.episodes / wall:5.1f} %")


if __name__ == "__main__":
    main()
