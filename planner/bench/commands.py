"""`jaxgrasp plan --demo` and `jaxgrasp benchmark build|run`: parse, then call the library."""

from __future__ import annotations

import argparse
import sys

WAIT_HELP = ("wait for another process that writes the folder (a build or merge) instead of "
             "refusing")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "plan", help="Affordance-VP next-best-view planning; --demo runs a world episode",
        description="Plans one view of a world episode whose task region is hidden, renders it "
                    "and re-scores the grasps (AP and top-grasp correctness before/after, "
                    "latencies, a PNG). Planning your own cloud is the Python API `planner.plan`.")
    p.add_argument("--demo", action="store_true", help="run the demo episode (required for now)")
    p.add_argument("--class", dest="class_name", default="pan", help="target object class")
    p.add_argument("--task", default="pour", help="task whose grasp region to reveal")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--protocol", default="hidden", choices=("paper", "hidden", "clutter"),
                   help="the benchmark protocol of the episode (default hidden)")
    p.add_argument("--refine", action="store_true",
                   help="gradient refinement of the chosen view, snapped to the recorded views")
    p.add_argument("--oracle-affordance", action="store_true",
                   help="affordance and grasp scores from the world's part labels (no model)")
    p.add_argument("--out", default="demo.png", help="figure path (PNG; not an existing folder)")
    p.add_argument("--html", default=None, metavar="OUT.html",
                   help="also write an interactive 3D report of the episode (one offline file)")
    p.add_argument("--checkpoint", default=None, metavar="DIR",
                   help="model folder (default: jaxgrasp/assets/models/small)")
    p.set_defaults(func=_plan)


def register_benchmark(subparsers) -> None:
    p = subparsers.add_parser(
        "benchmark", help="view-planning benchmark: build outcome tables, print the results",
        description="`build` renders episodes and tabulates the outcome of every recorded view "
                    "and every policy's choice; `run` prints the tables from them.")
    sub = p.add_subparsers(dest="benchmark_command", metavar="ACTION", required=True)
    b = sub.add_parser("build", help="build (or resume) a benchmark folder")
    b.add_argument("--out", required=True, metavar="DIR", help="benchmark folder")
    b.add_argument("--pairs", default="all",
                   help="class:task[,class:task...], or paper, small, all (default: both sets)")
    b.add_argument("--protocol", default="paper", choices=("paper", "hidden", "clutter"),
                   help="paper: one object, a random initial view that sees it; hidden: one "
                        "object, a random initial view seeing under 30%% of the task region; "
                        "clutter: occluders hiding at least half of it from the initial view")
    b.add_argument("--noise", type=float, default=1.0,
                   help="depth sensor noise, times VGN's model (default 1; 0 turns it off)")
    b.add_argument("--episodes", type=int, default=None, help="episodes per pair (default 30)")
    b.add_argument("--views", type=int, default=None, help="recorded views (default 48)")
    b.add_argument("--checkpoint", default=None, metavar="DIR", help="model folder")
    b.add_argument("--proposals", default="network", choices=("network", "mesh", "mesh-both"),
                   help="the frontend whose AP is the headline: the proposal network (default) "
                        "or a mesh rule that bounds it (one / both contacts observed); the mesh "
                        "rules are tabulated in every build")
    b.add_argument("--proposal-checkpoint", default=None, metavar="DIR",
                   help="proposal model folder (default: jaxgrasp/assets/models/proposals)")
    b.add_argument("--judge", default="mesh", choices=("mesh", "physics"),
                   help="what makes a grasp task-correct: the mesh judge (default), or the mesh "
                        "judge and a task success in MuJoCo (the [sim] extra; slower)")
    b.add_argument("--oracle", action="store_true", help="oracle scores instead of a model")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--quick", action="store_true", help="2 episodes per pair, 12 views")
    b.add_argument("--overwrite", action="store_true",
                   help="replace a benchmark of other settings in --out")
    b.add_argument("--workers", type=int, default=None,
                   help="processes building episodes (each loads the model once), at most the "
                        "CPU count (default 1); with --ray, the Ray workers (default: the "
                        "cluster's CPUs)")
    b.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="build on Ray workers (the [cluster] extra): local (the default: a Ray "
                        "on this machine), auto (the cluster `ray start` joined this machine "
                        "to) or a cluster head's HOST:PORT; a cluster of several machines needs "
                        "--out on a filesystem they share (docs/cluster.md)")
    b.add_argument("--shard", default=None, metavar="K/N",
                   help="build only the K-th of N disjoint parts into --out (join the parts with "
                        "`jaxgrasp benchmark merge`), e.g. one part per job of an array")
    b.add_argument("--wait", action="store_true", help=WAIT_HELP)
    b.set_defaults(func=_benchmark_build)
    m = sub.add_parser("merge", help="join the shard folders of one build into one folder")
    m.add_argument("out", metavar="OUT", help="the merged benchmark folder")
    m.add_argument("parts", metavar="PART", nargs="+", help="shard folders (--shard 1/N ... N/N)")
    m.add_argument("--overwrite", action="store_true",
                   help="replace a benchmark of other settings in OUT")
    m.add_argument("--wait", action="store_true", help=WAIT_HELP)
    m.set_defaults(func=_benchmark_merge)
    r = sub.add_parser("run", help="print the tables of a built benchmark folder")
    r.add_argument("dir", metavar="DIR")
    r.add_argument("--views-n", type=int, default=3, choices=(1, 2, 3),
                   help="largest n of the AP tables")
    r.add_argument("--html", nargs="?", const="", default=None, metavar="OUT.html",
                   help="also write an interactive 3D report of every episode, one offline file "
                        "(default DIR/report.html)")
    r.add_argument("--wait", action="store_true", help=WAIT_HELP)
    r.set_defaults(func=_benchmark_run)
    x = sub.add_parser("execute", help="execute each policy's top grasps after 1, 2 and 3 views "
                                       "in MuJoCo (Table IV; needs the [sim] extra)")
    x.add_argument("dir", metavar="DIR", help="a built benchmark folder (resumes DIR/executed/)")
    x.add_argument("--frontend", default=None, choices=("network", "mesh"),
                   help="who proposes the executed grasps: the proposal network or the mesh rule "
                        "(default: the folder's frontend, its --proposals)")
    x.add_argument("--top", type=int, default=1, help="grasps of each policy to execute")
    x.add_argument("--limit", type=int, default=None, help="episodes per pair (default all)")
    x.add_argument("--workers", type=int, default=None, metavar="N",
                   help="MuJoCo rollout threads of each episode (default: the CPU count; with "
                        "--ray, 1 per Ray worker)")
    x.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="execute the episodes on Ray workers (the [cluster] extra), each loading "
                        "the models once: local (the default: a Ray on this machine), auto (the "
                        "cluster `ray start` joined this machine to) or a cluster head's "
                        "HOST:PORT; a cluster of several machines needs DIR on a filesystem "
                        "they share (docs/cluster.md)")
    x.add_argument("--ray-workers", type=int, default=None, metavar="N",
                   help="with --ray, the Ray workers, one episode at a time each (default: the "
                        "cluster's CPUs; with --ray local, this machine's)")
    x.set_defaults(func=_benchmark_execute)


def _benchmark_execute(args: argparse.Namespace) -> int:
    from planner.bench.executed import write_table_iv
    from planner.bench.execution import check_options, execute_build

    check_options(args.frontend, args.top, args.limit, args.workers, args.ray, args.ray_workers)
    execute_build(args.dir, args.frontend, args.top, args.limit, args.workers, ray=args.ray,
                  workers=args.ray_workers)
    path = write_table_iv(args.dir, args.top)
    print(path.read_text(), end="")
    print(f"tables: {path}")
    return 0


def _plan(args: argparse.Namespace) -> int:
    if not args.demo:
        print("jaxgrasp plan: only --demo is available from the command line; plan your own cloud "
              "with planner.plan(...) in Python", file=sys.stderr)
        return 2
    from jaxgrasp.files import check_out_file
    from planner.bench.demo import DemoOptions, format_report, run_demo
    from planner.bench.scoring import ModelNotFoundError

    check_out_file(args.out, "--out", "demo.png")
    check_out_file(args.html, "--html", "report.html")
    opts = DemoOptions(class_name=args.class_name, task=args.task, seed=args.seed,
                       protocol=args.protocol, refine=args.refine,
                       oracle_affordance=args.oracle_affordance, out=args.out,
                       checkpoint=args.checkpoint, report=args.html is not None)
    try:
        result = run_demo(opts)
    except ModelNotFoundError as err:
        print(f"jaxgrasp plan: {err}", file=sys.stderr)
        return 2
    print(format_report(result))
    if args.html:
        from planner.bench.report import demo_episode, write_report

        o = result.options
        path = write_report(args.html, [demo_episode(result)],
                            f"demo: {o.class_name}:{o.task}, seed {o.seed}",
                            f"protocol {o.protocol}; scores: {result.score_source}")
        print(f"report: {path}")
    return 0


def _benchmark_build(args: argparse.Namespace) -> int:
    from planner.bench.build import BuildSettings, build_benchmark, parse_pairs

    given = {k: v for k, v in (("episodes", args.episodes), ("views", args.views)) if v is not None}
    common = dict(pairs=parse_pairs(args.pairs), seed=args.seed, checkpoint=args.checkpoint,
                  oracle=args.oracle, protocol=args.protocol, noise=args.noise,
                  proposals=args.proposals, proposal_checkpoint=args.proposal_checkpoint,
                  judge=args.judge, **given)
    settings = BuildSettings.quick(**common) if args.quick else BuildSettings(**common)
    benchmark = build_benchmark(args.out, settings, overwrite=args.overwrite,
                                workers=args.workers, shard=parse_shard(args.shard),
                                wait=args.wait, ray=args.ray)
    from planner.bench.instrument import INSTRUMENT_FILE

    instrument = benchmark.folder / INSTRUMENT_FILE
    if instrument.is_file():
        print(instrument.read_text(), end="")
    print(f"benchmark written to {benchmark.folder}")
    return 0


def parse_shard(text: str | None):
    """'K/N' -> (K, N); ValueError naming --shard unless both are integers."""
    if text is None:
        return None
    k, _, n = text.partition("/")
    try:
        return int(k), int(n)
    except ValueError:
        raise ValueError(f"--shard: expected K/N (the K-th of N parts, e.g. 2/4), got {text!r}") \
            from None


def _benchmark_merge(args: argparse.Namespace) -> int:
    from planner.bench.build import merge_shards

    benchmark = merge_shards(args.out, args.parts, overwrite=args.overwrite, wait=args.wait)
    print(f"benchmark of {len(args.parts)} shards written to {benchmark.folder}")
    return 0


def _benchmark_run(args: argparse.Namespace) -> int:
    """Prints the tables first: a folder where results.json or the figure cannot be written
    (read-only, full) still shows them, with a warning per file not written."""
    import json
    from pathlib import Path

    from jaxgrasp.files import check_out_file, folder_lock, write_text_atomic
    from planner.bench import outcomes
    from planner.bench.figures import draw_benchmark
    from planner.bench.report import REPORT_FILE, write_benchmark_report
    from planner.bench.results import summarize

    folder = Path(args.dir)
    html = None if args.html is None else Path(args.html or folder / REPORT_FILE)
    check_out_file(html, "--html", REPORT_FILE)
    written = (outcomes.RESULTS, outcomes.FIGURE, REPORT_FILE)
    with folder_lock(folder, "DIR", shared=True, wait=args.wait,
                     temps=[folder / name for name in written]):
        bench = outcomes.load_benchmark(folder)
        results = summarize(bench.tables, bench.meta)
        print(results.format(args.views_n))
        _write_or_warn(folder / outcomes.RESULTS, lambda path: write_text_atomic(
            path, json.dumps(results.to_json(), indent=1)))
        if _write_or_warn(folder / outcomes.FIGURE, lambda path: draw_benchmark(results, path)):
            print(f"figure: {folder / outcomes.FIGURE}")
        if html is not None:
            print(f"report: {write_benchmark_report(folder, html)}")
    return 0


def _write_or_warn(path, write) -> bool:
    """`write(path)`; False, with a warning naming the file and the cause, when it fails."""
    try:
        write(path)
    except OSError as err:
        print(f"jaxgrasp benchmark run: warning: could not write {path} "
              f"({err.strerror or err}); the tables above are complete", file=sys.stderr)
        return False
    return True
