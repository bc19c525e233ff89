"""Bayesian tuning of planner settings on the outcome tables, with Optuna as the study layer.

Sampler: Optuna's TPE (multivariate). Optuna's GP sampler needs PyTorch, a dependency this project
does not otherwise have; TPE needs nothing beyond Optuna (how fast it finds the grid optimum:
`benchmarks/bench_sweep.py`, README).

Trials are asked `batch` at a time and evaluated in one vmapped planner call
(`planner.bench.sweep.best_indices`), then told one by one: every told value is committed to the
storage (SQLite by default, any SQLAlchemy URL, e.g. PostgreSQL shared by several workers) before
the next, so a killed run loses at most the batch in flight and rerunning the command continues
the study. Episodes are split by object instance into a tuning part (the objective) and a held-out
part (reported).
"""

from __future__ import annotations

import logging

import numpy as np

from planner.bench import sweep

# Search ranges of the sweepable fields (the sweep's default grid for w1 and w2).
DEFAULT_RANGES = {"w1": (0.0, 1.0), "w2": (0.0, 0.5), "percentile": (80.0, 95.0),
                  "dbscan_eps": (0.01, 0.06), "dbscan_min_samples": (2.0, 10.0),
                  "cylinder_radius": (0.01, 0.06), "occlusion_scale": (100.0, 3000.0),
                  "task_w_rear": (0.0, 2.0), "task_w_unknown": (0.0, 2.0)}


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
        if not low < high:
            raise ValueError(f"--params {item!r}: empty or NaN range [{low}, {high}]")
        sweep.check_values(name, np.array([low, high]))  # range checks, naming the field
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


def open_study(storage: str, name: str, seed: int = 0):
    """Creates or loads the study (maximise); one clear ValueError when the storage fails."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    logging.getLogger("sqlalchemy").setLevel(logging.ERROR)
    sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True, n_startup_trials=8)
    try:
        return optuna.create_study(storage=storage, study_name=name, direction="maximize",
                                   sampler=sampler, load_if_exists=True)
    except Exception as err:  # SQLAlchemy/driver errors have no common base we can import
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"--storage {storage}: cannot open the study ({first})") from None


def completed(study) -> list:
    import optuna

    return study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))


def run_trials(study, outcomes, ranges, episodes, objective: str, trials: int, batch: int,
               chunk: int = 8, config=None, progress: bool = True) -> int:
    """Asks/evaluates/tells until the study holds `trials` complete trials; returns how many this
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
    fig.savefig(path, dpi=120)
    plt.close(fig)
