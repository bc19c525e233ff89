"""The training loop: one jitted step (fixed shapes, compiled once), tqdm, JSONL metrics, checkpoints.

The state is a dict `{'step', 'params', 'batch_stats', 'opt_state'}`. The step's key is
`fold_in(data_key(seed), step)`: pair order, grasp and point subsets, augmentation and dropout are
all functions of (seed, step), so a run restored from a checkpoint continues exactly.
"""

from __future__ import annotations

import functools
import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from train import batches, scoring
from train.checkpoint import Checkpoints, write_metadata
from train.config import ExperimentConfig, TrainConfig
from train.losses import affordance_loss, masked_bce
from train.views import training_views


class NonFiniteLossError(RuntimeError):
    """The loss became NaN/inf. Attributes: step, pairs (the batch's (object, task) pairs)."""

    def __init__(self, step: int, pairs: list, loss: float):
        self.step, self.pairs, self.loss = step, pairs, loss
        super().__init__(
            f"loss is {loss} at step {step}; the batch held pairs {pairs}. The last good state "
            f"(step {step}, before this update) is kept in the checkpoints."
        )


# ---------------------------------------------------------------- model + state


def build_model(config: ExperimentConfig, graph):
    """GCNGraspV2 or GCNGraspV1 (`config.train.model`) over `graph`'s nodes."""
    return _model(config, graph.num_nodes)


def _model(config: ExperimentConfig, num_nodes: int):
    from jaxgrasp.models import GCNGraspV1, GCNGraspV2

    cls = {"v2": GCNGraspV2, "v1": GCNGraspV1}.get(config.train.model)
    if cls is None:
        raise ValueError(f"train.model: expected 'v2' or 'v1', got {config.train.model!r}")
    return cls(config.model, num_nodes=num_nodes)


def make_input(**kwargs):
    from jaxgrasp.models import ModelInput

    return ModelInput(**kwargs)


def init_variables(model, config: ExperimentConfig, graph, key) -> dict:
    from jaxgrasp.models.types import dummy_input

    batch = dummy_input(config.model.num_points, graph.num_nodes)
    variables = jax.jit(functools.partial(model.init, train=False))(key, batch)
    return {"params": variables["params"], "batch_stats": variables.get("batch_stats", {})}


def lr_schedule(t: TrainConfig) -> optax.Schedule:
    """'v1': lr x lr_decay every lr_decay_samples grasp samples (Bt x B per step), floor lr_floor;
    'cosine': linear warmup, cosine decay to lr_floor over `steps`."""
    if t.schedule == "v1":
        per_step = t.pairs_per_batch * t.grasps_per_pair
        every = max(1, math.ceil(t.lr_decay_samples / per_step))
        return optax.exponential_decay(t.lr, every, t.lr_decay, staircase=True, end_value=t.lr_floor)
    if t.schedule == "cosine":
        return optax.warmup_cosine_decay_schedule(
            0.0, t.lr, max(t.warmup_steps, 1), max(t.steps, t.warmup_steps + 1), t.lr_floor
        )
    raise ValueError(f"train.schedule: expected 'v1' or 'cosine', got {t.schedule!r}")


def make_optimizer(t: TrainConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(t.clip_norm), optax.adam(lr_schedule(t)))


def _keys(seed: int):
    init_key, data_key = jax.random.split(jax.random.PRNGKey(seed))
    return init_key, data_key


def init_state(model, config: ExperimentConfig, graph, key=None) -> dict:
    key = _keys(config.train.seed)[0] if key is None else key
    variables = init_variables(model, config, graph, key)
    return {
        "step": jnp.asarray(0, jnp.int32),
        "params": variables["params"],
        "batch_stats": variables["batch_stats"],
        "opt_state": make_optimizer(config.train).init(variables["params"]),
    }


@functools.lru_cache(maxsize=8)
def make_train_step(config: ExperimentConfig, num_nodes: int):
    """jit(state, arrays, adjacency) -> (state, metrics); sampling and augmentation inside.

    Cached per (config, K), so that runs of one config in a process (resume, tests) compile once.
    """
    model = _model(config, num_nodes)
    t = config.train
    tx = make_optimizer(t)
    data_key = _keys(t.seed)[1]
    use_aff = t.model == "v2" and t.omega > 0

    def loss_fn(params, batch_stats, batch, key):
        out, updates = model.apply(
            {"params": params, "batch_stats": batch_stats}, batch.inputs, train=True,
            rngs={"dropout": key}, mutable=["batch_stats"],
        )
        bce = masked_bce(out.logits, batch.labels, batch.inputs.grasp_mask)
        aff = jnp.zeros(())
        if use_aff and out.affordance is not None:
            aff = affordance_loss(out.affordance, out.affordance_points, batch.rep_point, batch.has_rep,
                                  batch.frame_scale)
        return bce + t.omega * aff, (updates.get("batch_stats", batch_stats), bce, aff)

    def step(state, arrays, adjacency):
        key = jax.random.fold_in(data_key, state["step"])
        k_batch, k_drop = jax.random.split(key)
        batch = batches.sample_batch(
            k_batch, arrays, adjacency, pairs_per_batch=t.pairs_per_batch,
            grasps_per_pair=t.grasps_per_pair, num_points=config.model.num_points,
            augment_cfg=config.augment, make_input=make_input, partial_prob=config.data.partial_prob,
        )
        (loss, (new_stats, bce, aff)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state["params"], state["batch_stats"], batch, k_drop
        )
        updates, opt_state = tx.update(grads, state["opt_state"], state["params"])
        new_state = {
            "step": state["step"] + 1,
            "params": optax.apply_updates(state["params"], updates),
            "batch_stats": new_stats,
            "opt_state": opt_state,
        }
        stats = {
            "loss": loss, "bce": bce, "aff": aff, "grad_norm": optax.tree.norm(grads),
            "grasps": batch.inputs.grasp_mask.sum(), "pairs": batch.pair,
        }
        return new_state, stats

    return jax.jit(step)


# ---------------------------------------------------------------- data


def check_data_root(root: str | Path) -> Path:
    """Fails early (before any compile) on a missing, empty or wrongly laid-out data folder."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"data root {root} does not exist (make one with `jaxgrasp make-dataset`)")
    needed = [
        "taskgrasp/task2_results.txt", "taskgrasp/task1_results.txt", "taskgrasp/misc.pkl",
        "taskgrasp/scans", "taskgrasp/splits_final", "knowledge_graph/kb2_task_wn_noi/graph_data.pkl",
    ]
    missing = [p for p in needed if not (root / p).exists()]
    if missing:
        what = "is empty" if not any(root.iterdir()) else "is not a TaskGrasp-format folder"
        raise FileNotFoundError(f"data root {root} {what}: missing {', '.join(missing)} (SPEC §6 layout)")
    return root


def load_data(root: str | Path):
    """(TaskGraspData, KnowledgeGraph) of a data folder, after `check_data_root`."""
    from jaxgrasp.data import load_taskgrasp
    from jaxgrasp.graph import from_networkx

    data = load_taskgrasp(check_data_root(root))
    graph = from_networkx(data.graph, tasks=data.tasks, classes=data.classes)
    return data, graph


def split_arrays(data, graph, config: ExperimentConfig):
    """(train, val) as (PairArrays, PairIndex) of the configured split and fold."""
    d, t = config.data, config.train
    train_recs, val_recs, _ = data.split(d.split, d.fold)
    if t.val_pairs:
        pair = lambda r: (batches.field(r, "obj"), batches.field(r, "task"))
        keep = list(dict.fromkeys(pair(r) for r in val_recs if not batches.is_synthetic(r)))
        keep = set(keep[: t.val_pairs])
        val_recs = [r for r in val_recs if pair(r) in keep]
    common = {"cloud_points": max(d.cloud_points, config.model.num_points), "seed": t.seed}
    if d.partial_views:
        objects = dict.fromkeys(batches.field(r, "obj") for r in train_recs)
        cache = Path(d.root) / "cache" / "partial_views"
        common_train = {"views": training_views(data, objects, d.partial_views, t.seed, progress=True, cache_dir=cache)}
    else:
        common_train = {}
    train = batches.build_pairs(data, train_recs, graph, balance_classes=t.balance_classes,
                                include_synthetic=d.synthetic_negatives, **common, **common_train)
    val = batches.build_pairs(data, val_recs, graph, include_synthetic=False, **common) if val_recs else None
    if train[0].grasps.shape[1] < t.grasps_per_pair:
        train = batches.build_pairs(data, train_recs, graph, balance_classes=t.balance_classes,
                                    include_synthetic=d.synthetic_negatives, max_grasps=t.grasps_per_pair,
                                    **common, **common_train)
    return train, val


# ---------------------------------------------------------------- loop


def _jsonable(d: dict) -> dict:
    return {k: (float(v) if isinstance(v, (np.floating, float, jax.Array, np.ndarray)) else v) for k, v in d.items()}


def train(config: ExperimentConfig, workdir: str | Path, *, data=None, graph=None, progress: bool = True,
          stop_after: int | None = None) -> dict:
    """Trains (or resumes) a run in `workdir`.

    Args:
      config: the experiment.
      workdir: run folder (config.json, graph.json, checkpoints/, metrics.jsonl); an existing one
        with checkpoints is resumed from its latest step.
      data, graph: optional preloaded (TaskGraspData, KnowledgeGraph), else from config.data.root.
      progress: show the tqdm bar.
      stop_after: stop (with a checkpoint) once this step is reached, as if interrupted.

    Returns:
      {'step', 'loss' (last), 'best_val_mAP', 'best_step', 'seconds', 'samples_per_s'}.

    Raises:
      NonFiniteLossError: with the step and pairs of the first non-finite loss.
    """
    workdir = Path(workdir)
    if data is None:
        data, graph = load_data(config.data.root)
    (train_arrays, train_index), val = split_arrays(data, graph, config)
    adjacency = jnp.asarray(graph.adjacency())
    model = build_model(config, graph)
    t = config.train

    ckpts = Checkpoints(workdir, config)
    ckpts.check_config()
    write_metadata(workdir, config, graph)
    state = init_state(model, config, graph)
    if ckpts.latest_step() is not None:
        state = ckpts.restore(state)
    start = int(state["step"])

    step_fn = make_train_step(config, graph.num_nodes)
    score_fn = scoring.make_score_fn(model)
    log = (workdir / "metrics.jsonl").open("a")
    best = (None, -1.0)
    if (b := ckpts.best_step()) is not None:
        best = (b, ckpts.manager.metrics(b)["val_mAP"])

    def validate(state):
        if val is None:
            return None
        arrays, index = val
        variables = {"params": state["params"], "batch_stats": state["batch_stats"]}
        s = scoring.score_pairs(score_fn, variables, arrays, adjacency, config.model.num_points, make_input)
        m = scoring.split_metrics(s.logits, arrays, index, data.object_class, getattr(data, "name2wn", None))
        m["E_peak"] = scoring.peak_error(s, arrays, index)
        m.pop("pairs")  # the per-(class, task) table is for `jaxgrasp evaluate`, not every log line
        return m

    end = t.steps if stop_after is None else min(t.steps, stop_after)
    bar = tqdm(total=t.steps, initial=start, disable=not progress, desc=f"train {t.model}", dynamic_ncols=True)
    t0, seen, last_loss = time.perf_counter(), 0, float("nan")
    tick, tick_seen = t0, 0
    try:
        for step in range(start, end):
            new_state, stats = step_fn(state, train_arrays, adjacency)
            loss = float(stats["loss"])
            if not math.isfinite(loss):
                pairs = [train_index.pairs[int(p)] for p in np.asarray(stats["pairs"])]
                if ckpts.latest_step() != step:
                    ckpts.save(step, state)
                log.write(json.dumps({"event": "non_finite_loss", "step": step, "loss": loss, "pairs": pairs}) + "\n")
                raise NonFiniteLossError(step, pairs, loss)
            state, last_loss = new_state, loss
            n = int(stats["grasps"])
            seen += n
            tick_seen += n
            done = step + 1
            if done % t.log_every == 0 or done == end:
                now = time.perf_counter()
                rate = tick_seen / max(now - tick, 1e-9)
                tick, tick_seen = now, 0
                rec = {"step": done, "lr": float(lr_schedule(t)(step)), "samples_per_s": rate}
                rec.update(_jsonable({k: stats[k] for k in ("loss", "bce", "aff", "grad_norm")}))
                log.write(json.dumps(rec) + "\n")
                log.flush()
                bar.set_postfix(loss=f"{loss:.4f}", samples_s=f"{rate:.0f}")
            bar.update(1)
            is_eval = done % t.eval_every == 0 or done == t.steps
            m = validate(state) if is_eval else None
            if m is not None:
                log.write(json.dumps({"step": done, "event": "val", **_jsonable(m)}) + "\n")
                log.flush()
                if m["mAP"] > best[1]:
                    best = (done, m["mAP"])
                ckpts.save(done, state, val_map=m["mAP"])
                bar.write(f"step {done}: val mAP_ins {m['mAP_ins']:.4f} cls {m['mAP_cls']:.4f} "
                          f"task {m['mAP_task']:.4f} E_peak {m['E_peak']:.4f}")
            elif done % t.checkpoint_every == 0 or done == end:
                ckpts.save(done, state)
            if is_eval or done % t.checkpoint_every == 0:
                tick, tick_seen = time.perf_counter(), 0  # samples/s counts training only
    finally:
        bar.close()
        log.close()
        ckpts.close()
    seconds = time.perf_counter() - t0
    return {"step": int(state["step"]), "loss": last_loss, "best_step": best[0], "best_val_mAP": best[1],
            "seconds": seconds, "samples_per_s": seen / max(seconds, 1e-9), "state": state}
