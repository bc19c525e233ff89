"""Bayesian tuning of planner settings on the outcome tables, with Optuna as the study layer.

Sampler: Optuna's TPE (multivariate). Optuna's GP sampler needs PyTorch, a dependency this project
does not otherwise have; TPE needs nothing beyond Optuna (how fast it finds the grid optimum:
`benchmarks/bench_sweep.py`, README).

Trials are asked `batch` at a time and evaluated in one vmapped planner call
(`planner.bench.sweep.best_indices`), then told one by one: every told value is committed to the
storage (SQLite by default, any SQLAlchemy URL, e.g. PostgreSQL shared by several workers) before
the next, so a killed run loses at most the batch in flight and rerunning the command continues
the study. Episodes are split by object instance into a tuning part (the objective: the folder's
headline AP by default, the network frontend's `ap_net`) and a held-out part (reported).

A study records what its values mean (`study_setup`: the objective, the tuned fields and their
ranges, the split, and the fingerprint of the tables, `outcomes.tables_fingerprint`) as user
attributes when it is created, and `open_study` refuses to resume it with another setup: its
trials would mix two objectives, lie outside the ranges, or score tables that were rebuilt.
Workers started together on a fresh storage race to create its schema; all but one fail once, so
opening retries (`OPEN_ATTEMPTS`, with a short random backoff).
"""

from __future__ import annotations

import logging
import random
import time

import numpy as np

from jaxgrasp.files import write_atomic
from jaxgrasp.validation import check_range
from planner.bench import sweep

# Search ranges of the sweepable fields (the sweep's default grid for w1 and w2).
DEFAULT_RANGES = {"w1": (0.0, 1.0), "w2": (0.0, 0.5), "percentile": (80.0, 95.0),
                  "dbscan_eps": (0.01, 0.06), "dbscan_min_samples": (2.0, 10.0),
                  "cylinder_radius": (0.01, 0.06), "occlusion_scale": (100.0, 3000.0),
                  "task_w_rear": (0.0, 2.0), "task_w_unknown": (0.0, 2.0)}
#: Tries at creating or loading a study before giving up (backoff 0.05 s, doubling, jittered).
OPEN_ATTEMPTS = 5


def parse_params(spec: str) -> dict[str, tuple[float, float]]:
    """'w1,w2' or 'w1=0:2,percentile' -> {field: (low, high)}."""
    ranges = {}
    for item in filter(None, (s.strip() for s in spec.split(","))):
        name, sep, rng = item.partition("=")
        sweep.check_fields([name])
        if sep:
            try:
                low, high = (float(v) for v in rng.split(":"))
            except ValueError:
                raise ValueError(f"--params {item!r}: expected FIELD=LOW:HIGH") from None
        else:
            low, high = DEFAULT_RANGES[name]
        # Finite: Optuna samples within high - low (inf overflows).
        check_range(f"--params {item!r}", np.array([low, high]))
        if not low < high:
            raise ValueError(f"--params {item!r}: empty or NaN range [{low}, {high}]")
        sweep.check_field_range(name, np.array([low, high]))  # range checks, naming the field
        ranges[name] = (low, high)
    if not ranges:
        raise ValueError("--params: no fields given")
    return ranges


def split_by_instance(instance, held_out: float = 0.3, seed: int = 0):
    """(tuning, held_out) episode indices; every instance's episodes land on one side."""
    instance = np.asarray(instance)
    unique = np.unique(instance)
    rng = np.random.default_rng(seed)
    count = int(round(held_out * len(unique)))
    if len(unique) >= 2:
        count = min(max(count, 1), len(unique) - 1)
    held = set(rng.permutation(unique)[:count].tolist())
    is_held = np.array([i in held for i in instance.tolist()], bool)
    return np.flatnonzero(~is_held), np.flatnonzero(is_held)


def study_setup(ranges: dict, objective: str, held_out: float, seed: int,
                tables: str | None = None) -> dict:
    """What a study's values mean, as JSON user attributes: {'objective', 'ranges' {field:
    [low, high]}, 'held_out', 'split_seed'} and, when given, 'tables' (the fingerprint of the
    outcome tables, `planner.bench.outcomes.tables_fingerprint`)."""
    setup = {"objective": objective,
             "ranges": {f: [float(lo), float(hi)] for f, (lo, hi) in ranges.items()},
             "held_out": float(held_out), "split_seed": int(seed)}
    return setup if tables is None else {**setup, "tables": tables}


def sqlite_url(path) -> str:
    """The SQLAlchemy URL of the SQLite database file `path` (absolute), its characters quoted:
    a '?', '#' or '%' in a folder name stays part of the path."""
    from pathlib import Path

    from sqlalchemy.engine import URL

    return URL.create("sqlite", database=str(Path(path).resolve())).render_as_string()


def _setup_differences(stored: dict, setup: dict) -> list[str]:
    """The command-line arguments (with the study's values) in which `setup` differs."""
    spell = lambda r: ",".join(f"{f}={lo:.12g}:{hi:.12g}" for f, (lo, hi) in r.items())
    arguments = {"objective": ("--objective", str), "ranges": ("--params", spell),
                 "held_out": ("--held-out", repr), "split_seed": ("--seed", repr)}
    return [f"{arg} {show(setup[key])} (the study's: "
            f"{show(stored[key]) if key in stored else 'not recorded'})"
            for key, (arg, show) in arguments.items() if stored.get(key) != setup[key]]


def check_setup(study, setup: dict, where: str) -> None:
    """Records `setup` on a study without trials, else raises ValueError naming each argument
    whose value differs from the study's.

    Only the missing attributes are recorded, so that a worker that opens the study while
    another records the same setup finds it whole.
    """
    if not study.get_trials(deepcopy=False):
        stored = study.user_attrs
        for key, value in setup.items():
            if key not in stored:
                study.set_user_attr(key, value)
    stored = study.user_attrs
    if "tables" in setup and stored.get("tables") != setup["tables"]:
        raise ValueError(f"{where} was run on other outcome tables (fingerprint "
                         f"{stored.get('tables', 'not recorded')}) than those of the folder now "
                         f"(fingerprint {setup['tables']}): the folder was built again; start "
                         "another study (--study NAME or --out), or remove this one")
    differ = _setup_differences(stored, setup)
    if differ:
        raise ValueError(f"{where} holds trials of another setup: {'; '.join(differ)}; resume it "
                         "with the study's, or use another --study name or --out")


def open_study(storage: str, name: str, seed: int = 0, setup: dict | None = None):
    """Creates or loads the study (maximise) and checks its `setup` (`check_setup`, when given);
    one clear ValueError when the storage fails.

    A failure of the schema's or the study's creation (a duplicate table, row or type, a locked
    database: another worker creating them at the same time) is retried `OPEN_ATTEMPTS` times.
    """
    import optuna
    import sqlalchemy.exc

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    logging.getLogger("sqlalchemy").setLevel(logging.ERROR)
    sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True, n_startup_trials=8)
    racing = (sqlalchemy.exc.IntegrityError, sqlalchemy.exc.OperationalError,
              sqlalchemy.exc.ProgrammingError, optuna.exceptions.StorageInternalError)
    jitter = random.Random()  # unseeded: workers started together must not back off in step
    for attempt in range(OPEN_ATTEMPTS):
        try:
            study = optuna.create_study(storage=storage, study_name=name, direction="maximize",
                                        sampler=sampler, load_if_exists=True)
            break
        except racing as err:
            if attempt == OPEN_ATTEMPTS - 1:
                raise ValueError(f"--storage {storage}: cannot open the study after "
                                 f"{OPEN_ATTEMPTS} tries ({_first_line(err)})") from None
            time.sleep(0.05 * 2 ** attempt * (1 + jitter.random()))
        except Exception as err:  # driver errors (a bad URL, a missing driver) have no common base
            raise ValueError(f"--storage {storage}: cannot open the study "
                             f"({_first_line(err)})") from None
    if setup is not None:
        check_setup(study, setup, f"study {name!r} at {storage}")
    return study


def _first_line(err: Exception) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def completed(study) -> list:
    import optuna

    return study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))


def run_trials(study, outcomes, ranges, episodes, objective: str | None, trials: int,
               batch: int, chunk: int = 8, config=None, progress: bool = True) -> int:
    """Asks/evaluates/tells until the study holds `trials` complete trials, scored by the table
    `objective` (None: the folder's headline, `sweep.objective_table`); returns how many this
    call told."""
    import optuna

    fields = list(ranges)
    dists = {f: optuna.distributions.FloatDistribution(*ranges[f]) for f in fields}
    config = config or sweep.PlannerConfig()
    told = 0
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=trials, initial=min(len(completed(study)), trials), desc="tune",
                   unit="trial")
    while (done := len(completed(study))) < trials:
        asked = [study.ask(dists) for _ in range(min(batch, trials - done))]
        settings = np.array([[t.params[f] for f in fields] for t in asked], np.float64)
        best = sweep.best_indices(outcomes, fields, settings, config, chunk, episodes)
        values = sweep.score(outcomes, best, objective, episodes).mean(axis=1)
        for trial, value in zip(asked, values):
            study.tell(trial, float(value))
            told += 1
        if bar is not None:
            bar.update(min(len(completed(study)), trials) - bar.n)
    if bar is not None:
        bar.close()
    return told


def best_so_far_figure(path, values, grid_optimum: float | None, objective: str) -> None:
    """PNG of the best objective so far against trials, with the grid optimum as a line."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    best = np.maximum.accumulate(np.asarray(values, np.float64))
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(np.arange(1, len(best) + 1), best, "-o", ms=3, label="TPE best so far")
    if grid_optimum is not None:
        ax.axhline(grid_optimum, color="k", ls="--", label=f"grid optimum {grid_optimum:.4f}")
        ax.axhline(0.99 * grid_optimum, color="gray", ls=":", label="99 % of the grid optimum")
    ax.set_xlabel("trials")
    ax.set_ylabel(f"{objective} (tuning episodes)")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    try:
        write_atomic(path, lambda f: fig.savefig(f, dpi=120, format="png"))
    finally:
        plt.close(fig)
