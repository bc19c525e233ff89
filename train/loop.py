"""The training loop: setup, the steps, and the periodic actions (log, evaluate, checkpoint).

The step's key is `fold_in(data_key(seed), step)`: pair order, grasp and point subsets,
augmentation and dropout are all functions of (seed, step), so a run restored from a checkpoint
continues exactly. `metrics.jsonl` holds strict JSON (a value that is not defined, such as v1's
E_peak, is `null`); on resume it is cut back to the restored step, so no record is repeated.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from jaxgrasp.files import write_text_atomic
from jaxgrasp.models import build_model
from train import batches, scoring
from train.batches import PairArrays, PairIndex
from train.checkpoint import Checkpoints, WorkdirLock, check_resume, write_metadata
from train.config import ExperimentConfig
from train.data import TaskGraspSource, load_data, split_arrays
from train.state import TrainState, init_state, lr_schedule, run_keys, train_step

METRICS = "metrics.jsonl"


class NonFiniteLossError(RuntimeError):
    """The loss became NaN/inf. Attributes: step, pairs (the batch's (object, task) pairs)."""

    def __init__(self, step: int, pairs: list, loss: float):
        self.step, self.pairs, self.loss = step, pairs, loss
        super().__init__(
            f"loss is {loss} at step {step}; the batch held pairs {pairs}. The last good state "
            f"(step {step}, before this update) is kept in the checkpoints."
        )


class NonFiniteScoresError(RuntimeError):
    """The model scored validation grasps NaN/inf. Attributes: step, pairs."""

    def __init__(self, step: int, pairs: list):
        self.step, self.pairs = step, pairs
        super().__init__(f"validation at step {step}: NaN/inf scores for pairs {pairs[:5]} "
                         f"({len(pairs)} pair(s) in all)")


draw_batch = jax.jit(batches.sample_batch,
                     static_argnames=("pairs_per_batch", "grasps_per_pair", "num_points",
                                      "augment_cfg", "partial_prob"))


class Split(NamedTuple):
    """One split on device: its arrays, and the index that names their pairs."""

    arrays: PairArrays
    index: PairIndex


class Best(NamedTuple):
    """The best validation so far: its step (None before any) and its mAP (-1 before any)."""

    step: int | None
    val_map: float


@dataclasses.dataclass
class Run:
    """What `setup` prepares: the data on device, the state, the checkpoints, the metrics file.
    `state` and `best` change as the loop goes; the rest stays."""

    config: ExperimentConfig
    workdir: Path
    data: TaskGraspSource
    train: Split
    val: Split | None
    adjacency: jax.Array
    state: TrainState
    ckpts: Checkpoints
    log: Any
    best: Best


def setup(config: ExperimentConfig, workdir: Path, data, graph, allow_config_change: bool = False,
          progress: bool = True) -> Run:
    """Checks the recorded config, builds the arrays, restores the newest intact checkpoint, and
    only then writes config.json / graph.json and cuts metrics.jsonl back to the restored step."""
    check_resume(workdir, config, graph, allow_config_change)
    train_split, val = split_arrays(data, graph, config, progress)
    model = build_model(config.model, graph.num_nodes)
    ckpts = Checkpoints(workdir)
    try:
        state = init_state(model, config.train)
        state = ckpts.restore_intact(state) or state
        write_metadata(workdir, config, graph)
    except BaseException:
        ckpts.close()
        raise
    truncate_metrics(workdir / METRICS, int(state.step))
    best = Best(None, -1.0)
    if (b := ckpts.best_step()) is not None:
        best = Best(b, ckpts.manager.metrics(b)["val_mAP"])
    log = (workdir / METRICS).open("a")
    return Run(config, workdir, data, Split(*train_split), None if val is None else Split(*val),
               jnp.asarray(graph.adjacency()), state, ckpts, log, best)


def truncate_metrics(path: Path, step: int) -> None:
    """Keeps the records of `path` up to `step` (and drops a line cut short by a kill)."""
    if not path.is_file():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except (json.JSONDecodeError, RecursionError):
            continue
        # a line that is no record (hand-edited, damaged) is dropped like one cut short
        if isinstance(rec, dict) and isinstance(rec.get("step", 0), (int, float)) \
                and rec.get("step", 0) <= step:
            kept.append(line + "\n")
    write_text_atomic(path, "".join(kept))


def _jsonable(d: dict) -> dict:
    """Floats as floats, and NaN/inf (not JSON) as None."""
    out = {}
    for k, v in d.items():
        if isinstance(v, (np.floating, float, jax.Array, np.ndarray)):
            v = float(v)
            v = v if math.isfinite(v) else None
        out[k] = v
    return out


def write_record(run: Run, record: dict) -> None:
    run.log.write(json.dumps(_jsonable(record), allow_nan=False) + "\n")
    run.log.flush()


@functools.partial(jax.jit, static_argnums=(0,))
def _step_key(seed: int, step: jax.Array) -> jax.Array:
    return jax.random.fold_in(run_keys(seed)[1], step)


def step_once(run: Run) -> tuple[TrainState, dict, jax.Array]:
    """(new state, stats, batch pairs) of one step from `run.state` (not applied to `run`)."""
    c = run.config
    k_batch, k_drop = jax.random.split(_step_key(c.train.seed, run.state.step))
    batch = draw_batch(k_batch, run.train.arrays, run.adjacency,
                       pairs_per_batch=c.train.pairs_per_batch,
                       grasps_per_pair=c.train.grasps_per_pair, num_points=c.model.num_points,
                       augment_cfg=c.augment, partial_prob=c.data.partial_prob)
    state, stats = train_step(run.state, batch, k_drop)
    return state, stats, batch.pair


def validate(run: Run, done: int) -> dict | None:
    """Validation metrics of `run.state` (None without a validation split).

    Raises:
      NonFiniteScoresError: a validation grasp scored NaN/inf (naming its pairs).
    """
    if run.val is None:
        return None
    arrays, index = run.val
    s = scoring.score_pairs(run.state.model, run.state.variables, arrays, run.adjacency,
                            run.config.model.num_points)
    bad = ~np.isfinite(s.logits) & np.asarray(arrays.grasp_mask)
    if bad.any():
        raise NonFiniteScoresError(done, [index.pairs[p] for p in np.flatnonzero(bad.any(1))])
    m = scoring.split_metrics(s.logits, arrays, index, run.data.object_class, run.data.name2wn)
    m["E_peak"] = scoring.peak_error(s, arrays, index)
    m.pop("pairs")  # the per-(class, task) table is for `jaxgrasp evaluate`, not every log line
    return m


def periodic(run: Run, done: int, end: int, stats: dict, rate: float | None, bar) -> bool:
    """The actions after step `done`: log (when `rate` is given), evaluate, checkpoint.

    Returns whether it evaluated or saved (the samples/s clock restarts after either).
    """
    t = run.config.train
    if rate is not None:
        rec = {"step": done, "lr": lr_schedule(t)(done - 1), "samples_per_s": rate}
        rec.update({k: stats[k] for k in ("loss", "bce", "aff", "grad_norm")})
        write_record(run, rec)
        bar.set_postfix(loss=f"{float(stats['loss']):.4f}", samples_s=f"{rate:.0f}")
    is_eval = done % t.eval_every == 0 or done == t.steps
    m = validate(run, done) if is_eval else None
    if m is not None:
        write_record(run, {"step": done, "event": "val", **m})
        if m["mAP"] > run.best.val_map:
            run.best = Best(done, m["mAP"])
        run.ckpts.save(done, run.state, val_map=m["mAP"])
        bar.write(f"step {done}: val mAP_ins {m['mAP_ins']:.4f} cls {m['mAP_cls']:.4f} "
                  f"task {m['mAP_task']:.4f} E_peak {m['E_peak']:.4f}")
    elif done % t.checkpoint_every == 0 or done == end:
        run.ckpts.save(done, run.state)
    return is_eval or done % t.checkpoint_every == 0


def loop(run: Run, end: int, progress: bool) -> dict:
    """Steps `run` to `end`; returns {'loss' (last), 'seconds', 'samples_per_s'}."""
    t = run.config.train
    start = int(run.state.step)
    bar = tqdm(total=t.steps, initial=start, disable=not progress,
               desc=f"train {run.config.model.arch}", dynamic_ncols=True)
    t0, seen, last_loss = time.perf_counter(), 0, float("nan")
    tick, tick_seen = t0, 0
    try:
        for step in range(start, end):
            new_state, stats, pairs = step_once(run)
            loss = float(stats["loss"])
            if not math.isfinite(loss):
                names = [run.train.index.pairs[int(p)] for p in np.asarray(pairs)]
                if run.ckpts.latest_step() != step:
                    run.ckpts.save(step, run.state)
                write_record(run, {"event": "non_finite_loss", "step": step, "loss": loss,
                                   "pairs": names})
                raise NonFiniteLossError(step, names, loss)
            run.state, last_loss = new_state, loss
            n = int(stats["grasps"])
            seen, tick_seen = seen + n, tick_seen + n
            done = step + 1
            rate = None
            if done % t.log_every == 0 or done == end:
                now = time.perf_counter()
                rate, tick, tick_seen = tick_seen / max(now - tick, 1e-9), now, 0
            bar.update(1)
            if periodic(run, done, end, stats, rate, bar):
                tick, tick_seen = time.perf_counter(), 0  # samples/s counts training only
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    return {"loss": last_loss, "seconds": seconds, "samples_per_s": seen / max(seconds, 1e-9)}


def check_train_arguments(config, workdir, data, graph) -> None:
    """ValueError naming the first of `train`'s arguments that is missing or of the wrong kind:
    `config` an ExperimentConfig, `workdir` a path, `data` and `graph` both given or neither."""
    if not isinstance(config, ExperimentConfig):
        raise ValueError(f"train: config: expected an ExperimentConfig (train.config), got "
                         f"{type(config).__name__}")
    if not isinstance(workdir, (str, Path)) or not str(workdir):
        raise ValueError(f"train: workdir: expected a folder path, got {workdir!r}")
    if (data is None) != (graph is None):
        given, missing = ("data", "graph") if graph is None else ("graph", "data")
        raise ValueError(f"train: {given} was given without {missing}: pass both (a preloaded "
                         "TaskGraspSource and its KnowledgeGraph) or neither (read from "
                         "config.data.root)")


def train(config: ExperimentConfig, workdir: str | Path, *, data=None, graph=None,
          progress: bool = True, stop_after: int | None = None,
          allow_config_change: bool = False) -> dict:
    """Trains (or resumes) a run in `workdir`.

    Args:
      config: the experiment.
      workdir: run folder (config.json, graph.json, checkpoints/, metrics.jsonl, lock); an existing
        one with checkpoints is resumed from its newest intact step.
      data, graph: optional preloaded (TaskGraspSource, KnowledgeGraph), else from config.data.root.
      progress: show the tqdm bars (rendering partial views, training).
      stop_after: stop (with a checkpoint) once this step is reached, as if interrupted.
      allow_config_change: resume although the train / data / augment sections differ from the
        recorded ones (the new config is recorded).

    Returns:
      {'step', 'loss' (last), 'best_val_mAP', 'best_step', 'seconds', 'samples_per_s', 'state'}.

    Raises:
      NonFiniteLossError: with the step and pairs of the first non-finite loss.
      WorkdirLockedError: another live process trains in `workdir`.
      ConfigChangedError, CheckpointMismatchError: the workdir was trained with another config.
      ValueError: an argument missing or of the wrong kind (`check_train_arguments`).
    """
    check_train_arguments(config, workdir, data, graph)
    workdir = Path(workdir)
    if data is None:
        data, graph = load_data(config.data.root)
    with WorkdirLock(workdir):
        run = setup(config, workdir, data, graph, allow_config_change, progress)
        try:
            end = config.train.steps if stop_after is None else min(config.train.steps, stop_after)
            result = loop(run, end, progress)
        finally:
            run.log.close()
            run.ckpts.close()
    return {
        "step": int(run.state.step),
        "best_step": run.best.step,
        "best_val_mAP": run.best.val_map,
        "state": run.state,
        **result,
    }
