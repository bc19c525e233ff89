"""`jaxgrasp sweep` and `jaxgrasp tune`: parse arguments, call `planner.bench.sweep` / `.tune`."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from jaxgrasp.files import folder_lock, write_atomic
from jaxgrasp.validation import check_range
from planner.bench import outcomes as folder
from planner.bench import sweep, tune
from planner.bench.results import bootstrap_interval

PAPER = {"w1": 0.6, "w2": 0.2}
DEFAULT_GRID = ["w1=0:1:21", "w2=0:0.5:11"]
OBJECTIVE_HELP = ("the outcome table to maximise (default: the folder's headline, the AP of its "
                  "frontend: ap_net for the proposal network)")
CHUNK_HELP = (f"episodes per jitted call, >= 1; capped at the table's episodes and at an estimated "
              f"{sweep.CALL_BYTES >> 20} MiB a call")
WAIT_HELP = "wait for a build or merge that writes DIR instead of refusing"


def register(subparsers) -> None:
    p = subparsers.add_parser("sweep", help="grid sweep of planner settings on outcome tables")
    p.add_argument("dir", type=Path, help="benchmark outcome folder (outcomes.npz, meta.json)")
    p.add_argument("--grid", action="append", metavar="FIELD=START:STOP:COUNT",
                   help=f"a swept field, both ends included; repeat for a product grid of at "
                        f"most {sweep.MAX_GRID_SETTINGS} settings "
                        f"(default: {' '.join(DEFAULT_GRID)})")
    p.add_argument("--objective", choices=sweep.OBJECTIVES, help=OBJECTIVE_HELP)
    p.add_argument("--out", type=Path, help="output folder (default DIR/sweep)")
    p.add_argument("--chunk", type=int, default=8, help=CHUNK_HELP)
    p.add_argument("--top", type=int, default=5, help="settings to print (>= 1)")
    p.add_argument("--wait", action="store_true", help=WAIT_HELP)
    p.set_defaults(func=run_sweep)

    t = subparsers.add_parser("tune", help="Bayesian tuning (Optuna TPE) on outcome tables")
    t.add_argument("dir", type=Path, help="benchmark outcome folder (outcomes.npz, meta.json)")
    t.add_argument("--trials", type=int, default=60, help="complete trials the study should hold")
    t.add_argument("--batch", type=int, default=8, help="trials per vmapped planner call")
    t.add_argument("--params", default="w1,w2", help="FIELD[=LOW:HIGH],... to tune")
    t.add_argument("--storage", help="SQLAlchemy URL (default sqlite:///OUT/study.db)")
    t.add_argument("--study", default="planner", help="study name in the storage")
    t.add_argument("--objective", choices=sweep.OBJECTIVES, help=OBJECTIVE_HELP)
    t.add_argument("--out", type=Path, help="output folder (default DIR/tune)")
    t.add_argument("--seed", type=int, default=0, help="sampler and split seed, 0..2**32-1")
    t.add_argument("--held-out", type=float, default=0.3, help="fraction of instances held out")
    t.add_argument("--chunk", type=int, default=8, help=CHUNK_HELP)
    t.add_argument("--wait", action="store_true", help=WAIT_HELP)
    t.set_defaults(func=run_tune)


def _check_counts(args: argparse.Namespace, *names: str) -> None:
    """The int arguments `names` ('--trials', ...) are >= 1."""
    for name in names:
        check_range(name, getattr(args, name.strip("-").replace("-", "_")), 1, integer=True)


def _out_folder(out: Path) -> Path:
    """`out`, checked (not created) to be a folder or creatable as one, naming --out."""
    existing = next(path for path in (out, *out.parents) if path.exists())
    if not existing.is_dir():
        raise ValueError(f"--out {out}: {existing} exists and is not a folder")
    return out


def run_sweep(args: argparse.Namespace) -> int:
    """Holds DIR's lock shared (no build replaces its tables meanwhile)."""
    _check_counts(args, "--chunk", "--top")
    fields, settings = sweep.grid_settings([sweep.parse_grid(g) for g in args.grid or DEFAULT_GRID])
    out = _out_folder(args.out or args.dir / "sweep")
    with folder_lock(args.dir, "DIR", shared=True, wait=args.wait,
                     temps=[out / folder.SWEEP, out / folder.HEATMAP]):
        return _sweep(args, fields, settings, out)


def _sweep(args: argparse.Namespace, fields, settings, out: Path) -> int:
    outcomes = folder.load_benchmark(args.dir)
    tables = folder.tables_fingerprint(args.dir)
    objective = sweep.objective_table(outcomes, args.objective)   # default: the headline
    config = sweep.PlannerConfig(target_capacity=sweep.default_target_capacity(
        fields, settings, outcomes.tables["points"].shape[1]))
    best = sweep.best_indices(outcomes, fields, settings, config, args.chunk, progress=True)
    per_episode = sweep.score(outcomes, best, objective)
    means = per_episode.mean(axis=1)
    out.mkdir(parents=True, exist_ok=True)
    # `tables`: the fingerprint of the tables it scored (`outcomes.tables_fingerprint`).
    write_atomic(out / folder.SWEEP, lambda f: np.savez(
        f, fields=np.array(fields), settings=settings, best_index=best,
        per_episode=per_episode, objective=means, tables=np.array(tables)))
    print(f"{len(settings)} settings x {per_episode.shape[1]} episodes, objective "
          f"{objective}; wrote {out / folder.SWEEP}")
    print(sweep.top_settings_table(outcomes, fields, settings, per_episode, args.top))
    if sweep.heatmap(out / folder.HEATMAP, fields, settings, means):
        print(f"heatmap: {out / folder.HEATMAP}")
    return 0


def run_tune(args: argparse.Namespace) -> int:
    _check_counts(args, "--trials", "--batch", "--chunk")
    check_range("--held-out", args.held_out, 0, 1, low_open=True, high_open=True)
    check_range("--seed", args.seed, 0, 2**32 - 1, integer=True)  # the sampler's range
    ranges = tune.parse_params(args.params)
    out = _out_folder(args.out or args.dir / "tune")
    with folder_lock(args.dir, "DIR", shared=True, wait=args.wait,
                     temps=[out / folder.TUNE_CURVE]):
        return _tune(args, ranges, out)


def _tune(args: argparse.Namespace, ranges: dict, out: Path) -> int:
    """`jaxgrasp tune` holding DIR's lock shared (no build replaces its tables meanwhile); the
    study records the tables' fingerprint and refuses to resume on others."""
    outcomes = folder.load_benchmark(args.dir)
    objective = sweep.objective_table(outcomes, args.objective)   # default: the headline
    out.mkdir(parents=True, exist_ok=True)
    storage = args.storage or tune.sqlite_url(out / folder.STUDY)
    setup = tune.study_setup(ranges, objective, args.held_out, args.seed,
                             folder.tables_fingerprint(args.dir))
    study = tune.open_study(storage, args.study, args.seed, setup)
    tuning, held = tune.split_by_instance(outcomes.instance, args.held_out, args.seed)
    config = sweep.PlannerConfig(target_capacity=sweep.default_target_capacity(
        list(ranges), np.array([[lo for lo, _ in ranges.values()]]),
        outcomes.tables["points"].shape[1]))
    told = tune.run_trials(study, outcomes, ranges, tuning, objective, args.trials,
                           args.batch, args.chunk, config)
    trials = tune.completed(study)
    best = max(trials, key=lambda t: t.value)
    fields = list(ranges)
    print(f"study {args.study!r} at {storage}: {len(trials)} complete trials ({told} told now); "
          f"{len(tuning)} tuning / {len(held)} held-out episodes")

    def held_out(setting):
        index = held if len(held) else tuning
        values = sweep.score(outcomes, sweep.best_indices(outcomes, fields, setting[None], config,
                                                          args.chunk, index),
                             objective, index)[0]
        return bootstrap_interval(values)

    rows = [("TPE best", np.array([best.params[f] for f in fields]), best.value)]
    grid_optimum = None
    if set(fields) <= set(PAPER):
        gf, gs = sweep.grid_settings([sweep.parse_grid(g) for g in DEFAULT_GRID])
        gs = np.array([[row[gf.index(f)] for f in fields] for row in gs])
        scores = sweep.score(outcomes, sweep.best_indices(outcomes, fields, gs, config,
                                                          args.chunk, tuning),
                             objective, tuning).mean(axis=1)
        grid_optimum = float(scores.max())
        rows.append(("grid optimum", gs[int(np.argmax(scores))], grid_optimum))
        paper = np.array([PAPER[f] for f in fields])
        rows.append(("paper", paper, None))
    for name, setting, tuned in rows:
        mean, lo, hi, _ = held_out(setting)
        params = ", ".join(f"{f}={v:.4g}" for f, v in zip(fields, setting))
        tuned_s = f"tuning {tuned:.4f}  " if tuned is not None else ""
        print(f"{name:>12}: {params}  {tuned_s}held-out {mean:.4f} [{lo:.4f}, {hi:.4f}]")
    values = [t.value for t in sorted(trials, key=lambda t: t.number)]
    tune.best_so_far_figure(out / folder.TUNE_CURVE, values, grid_optimum, objective)
    print(f"figure: {out / folder.TUNE_CURVE}")
    return 0
