"""Training the grasp-proposal network: the experiment, the batches, the step and the loop.

The machinery is GCNGrasp's (`train.loop`): config-as-code (`configs/proposals.py`), orbax
checkpoints of the whole state (`train.checkpoint.Checkpoints`: the latest step and the best by
validation), the workdir lock, `metrics.jsonl`, and exact resume (the step's key is
`fold_in(data key, step)`: batch, point subsets, augmentation are functions of (seed, step)).

    jaxgrasp train-proposals --config configs/proposals.py --export jaxgrasp/assets/models/proposals
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import json
import math
import time
import typing
from pathlib import Path
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from jaxgrasp.files import read_json, write_text_atomic
from jaxgrasp.models.proposer import ProposalConfig, ProposalNet
from jaxgrasp.models.proposing import save_proposal_model
from jaxgrasp.validation import check_range
from train import proposal_data
from train.checkpoint import Checkpoints, ConfigChangedError, WorkdirLock, _config_diff
from train.config import _from_dict
from train.loop import METRICS, truncate_metrics
from train.proposal_data import ProposalDataConfig
from train.proposal_losses import (
    GraspLabels,
    LossWeights,
    batch_loss,
    control_distances,
    point_labels,
)


@dataclasses.dataclass(frozen=True)
class ProposalTrainConfig:
    """The `train` section: optimisation, augmentation and the loop's periods.

    Attributes:
      steps, batch: optimiser steps and clouds per step.
      lr, warmup_steps, lr_floor: Adam's peak rate, its linear warmup, the cosine's end.
      clip_norm: global gradient-norm clip.
      width_weight, control_weight, baseline_weight: the loss weights (success has 1).
      jitter: std of the Gaussian noise added to each point (m); the yaw is always random.
      seed, log_every, checkpoint_every, eval_every: as GCNGrasp's.
    """

    SECTION: typing.ClassVar[str] = "train"
    steps: int = 4000
    batch: int = 8
    lr: float = 1e-3
    warmup_steps: int = 100
    lr_floor: float = 1e-5
    clip_norm: float = 1.0
    width_weight: float = 1.0
    control_weight: float = 10.0
    baseline_weight: float = 1.0
    jitter: float = 0.001
    seed: int = 0
    log_every: int = 20
    checkpoint_every: int = 100
    eval_every: int = 250

    def __post_init__(self):
        for name in ("steps", "batch", "log_every", "checkpoint_every", "eval_every"):
            check_range(f"train.{name}", getattr(self, name), 1, integer=True)
        check_range("train.warmup_steps", self.warmup_steps, 0, integer=True)
        check_range("train.lr", self.lr, 0.0, 1.0, low_open=True)
        for name in ("lr_floor", "clip_norm", "width_weight", "control_weight", "baseline_weight",
                     "jitter"):
            check_range(f"train.{name}", getattr(self, name), 0.0)

    @property
    def weights(self) -> LossWeights:
        return LossWeights(self.width_weight, self.control_weight, self.baseline_weight)


@dataclasses.dataclass(frozen=True)
class ProposalExperiment:
    """model: the network's sizes; train; data (the cached world data)."""

    model: ProposalConfig
    train: ProposalTrainConfig = dataclasses.field(default_factory=ProposalTrainConfig)
    data: ProposalDataConfig = dataclasses.field(default_factory=ProposalDataConfig)

    def to_dict(self) -> dict:
        return {"kind": "proposals", "model": self.model.to_dict(),
                "train": dataclasses.asdict(self.train), "data": dataclasses.asdict(self.data)}

    @classmethod
    def from_dict(cls, d: dict) -> ProposalExperiment:
        return cls(ProposalConfig.from_dict(d["model"]),
                   _from_dict(ProposalTrainConfig, d["train"], "train"),
                   _from_dict(ProposalDataConfig, d["data"], "data"))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


# ---------------------------------------------------------------- data on device


class Arrays(typing.NamedTuple):
    """Every cloud of a split (M) and its object's grasps (padded to G)."""

    clouds: jax.Array     # [M, P, 3]
    counts: jax.Array     # [M]
    grasps: GraspLabels   # each [M, G, ...]


def load_arrays(paths, val_instances: int, max_grasps: int) -> tuple[Arrays, Arrays | None]:
    """(train, val) arrays from instance files; the last `val_instances` of each class validate."""
    parts = {"train": [], "val": []}
    names = [Path(p).stem.rsplit("-", 1) for p in paths]            # (class, instance)
    per_class = collections.Counter(c for c, _ in names)
    for path, (c, k) in zip(paths, names):
        a = proposal_data.read_instance(path)
        if a is None:
            raise ValueError(f"{path}: missing or damaged; run the data build again")
        parts["val" if int(k) >= per_class[c] - val_instances else "train"].append(a)
    return (_stack(parts["train"], max_grasps),
            _stack(parts["val"], max_grasps) if parts["val"] else None)


def _stack(instances, g: int) -> Arrays:
    clouds, counts, poses, contacts, widths, visible, mask = [], [], [], [], [], [], []
    for a in instances:
        c, n = len(a["clouds"]), len(a["poses"])
        pad = lambda x: np.concatenate([x, np.zeros((g - len(x),) + x.shape[1:], x.dtype)])
        for i in range(c):
            clouds.append(a["clouds"][i])
            counts.append(a["counts"][i])
            poses.append(pad(a["poses"][:g]))
            contacts.append(pad(a["contacts"][:g]))
            widths.append(pad(a["widths"][:g]))
            visible.append(np.concatenate([a["visible"][i, :g],
                                           np.zeros((max(g - n, 0), 2), bool)]))
            mask.append(np.arange(g) < n)
    j = lambda x: jnp.asarray(np.stack(x))
    return Arrays(j(clouds), j(counts),
                  GraspLabels(j(poses), j(contacts), j(widths), j(visible), j(mask)))


def _yaw(theta):
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _one_cloud(key, points, count, grasps: GraspLabels, n: int, jitter: float):
    """A random subset of n of the cloud's points, turned about the vertical through its centre."""
    k_sub, k_yaw, k_jit = jax.random.split(key, 3)
    valid = jnp.arange(points.shape[0]) < count
    order = jnp.argsort(jnp.where(valid, jax.random.uniform(k_sub, valid.shape), 2.0))[:n]
    pts, mask = points[order], valid[order]
    centre = jnp.sum(pts * mask[:, None], 0) / jnp.maximum(mask.sum(), 1)
    centre = centre.at[2].set(0.0)
    rot = _yaw(jax.random.uniform(k_yaw, (), minval=0.0, maxval=2 * jnp.pi))
    pts = (pts - centre) @ rot.T + centre + jitter * jax.random.normal(k_jit, pts.shape)
    poses = grasps.poses.at[:, :3, :3].set(rot @ grasps.poses[:, :3, :3])
    poses = poses.at[:, :3, 3].set((grasps.poses[:, :3, 3] - centre) @ rot.T + centre)
    contacts = (grasps.contacts - centre) @ rot.T + centre
    return pts * mask[:, None], mask, grasps._replace(poses=poses, contacts=contacts)


@functools.partial(jax.jit, static_argnames=("batch", "n", "jitter"))
def draw_batch(key, arrays: Arrays, batch: int, n: int, jitter: float):
    """(points [B, n, 3], mask [B, n], GraspLabels [B, ...]) of B random clouds."""
    k_pick, k_each = jax.random.split(key)
    pick = jax.random.randint(k_pick, (batch,), 0, arrays.counts.shape[0])
    grasps = jax.tree.map(lambda x: x[pick], arrays.grasps)
    return jax.vmap(lambda k, p, c, g: _one_cloud(k, p, c, g, n, jitter))(
        jax.random.split(k_each, batch), arrays.clouds[pick], arrays.counts[pick], grasps)


# ---------------------------------------------------------------- state and step


@flax.struct.dataclass
class ProposalState:
    step: jax.Array
    params: Any
    batch_stats: Any
    opt_state: Any
    model: Any = flax.struct.field(pytree_node=False)
    experiment: ProposalExperiment = flax.struct.field(pytree_node=False)

    @property
    def variables(self) -> dict:
        return {"params": self.params, "batch_stats": self.batch_stats}


def make_optimizer(t: ProposalTrainConfig) -> optax.GradientTransformation:
    schedule = optax.warmup_cosine_decay_schedule(0.0, t.lr, max(t.warmup_steps, 1),
                                                  max(t.steps, t.warmup_steps + 1), t.lr_floor)
    return optax.chain(optax.clip_by_global_norm(t.clip_norm), optax.adam(schedule))


def init_state(experiment: ProposalExperiment) -> ProposalState:
    model = ProposalNet(experiment.model)
    n = experiment.model.num_points
    key = jax.random.split(jax.random.PRNGKey(experiment.train.seed))[0]
    variables = model.init(key, jnp.zeros((1, n, 3)), jnp.ones((1, n), bool))
    return ProposalState(jnp.asarray(0, jnp.int32), variables["params"], variables["batch_stats"],
                         make_optimizer(experiment.train).init(variables["params"]), model,
                         experiment)


def _loss(params, state: ProposalState, points, mask, grasps):
    e = state.experiment
    out, updates = state.model.apply({"params": params, "batch_stats": state.batch_stats},
                                     points, mask, train=True, mutable=["batch_stats"])
    total, terms = batch_loss(out, grasps, e.data.label_radius, e.model.width_bins,
                              e.model.max_width, e.train.weights)
    return total, (updates["batch_stats"], terms)


@jax.jit
def train_step(state: ProposalState, arrays: Arrays, key: jax.Array):
    """One optimiser step on the batch that `key` draws from `arrays`."""
    e = state.experiment
    points, mask, grasps = draw_batch(key, arrays, e.train.batch, e.model.num_points,
                                      e.train.jitter)
    (loss, (batch_stats, terms)), grads = jax.value_and_grad(_loss, has_aux=True)(
        state.params, state, points, mask, grasps)
    updates, opt_state = make_optimizer(e.train).update(grads, state.opt_state, state.params)
    new = state.replace(step=state.step + 1, params=optax.apply_updates(state.params, updates),
                        batch_stats=batch_stats, opt_state=opt_state)
    return new, {"loss": loss, **terms, "grad_norm": optax.tree.norm(grads)}


# ---------------------------------------------------------------- validation


#: A top prediction is a hit when it is a positive and its control points lie within this
#: distance (m, over the 18 coordinates: about 1.2 cm per point) of a valid grasp's.
HIT_DISTANCE = 0.03


@functools.partial(jax.jit, static_argnames=("n",))
def _val_batch(state: ProposalState, arrays: Arrays, index, n: int):
    """Scores of fixed subsets of the clouds `index`: (probs, positive, distance) [V, S]."""
    e = state.experiment
    key = jax.random.PRNGKey(1234)
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(index)
    grasps = jax.tree.map(lambda x: x[index], arrays.grasps)
    points, mask, grasps = jax.vmap(lambda k, p, c, g: _one_cloud(k, p, c, g, n, 0.0))(
        keys, arrays.clouds[index], arrays.counts[index], grasps)
    out = state.model.apply(state.variables, points, mask, train=False)

    def one(o, g):
        labels = point_labels(o.points, o.mask, g, e.data.label_radius)
        centre = jnp.sum(o.points * o.mask[:, None], 0) / jnp.maximum(jnp.sum(o.mask), 1)
        dist = control_distances(o.points, o.baseline, o.approach, o.widths, g, centre)
        return jnp.where(o.mask, jax.nn.sigmoid(o.logits), -1.0), labels.positive, dist

    return jax.vmap(one)(out, grasps)


def validate(state: ProposalState, arrays: Arrays | None, chunk: int = 16) -> dict | None:
    """{'val_ap' (success AP over every predicted point), 'val_top10' (share of hits among each
    cloud's 10 best-scored predictions)} over the validation clouds."""
    if arrays is None:
        return None
    from sklearn.metrics import average_precision_score

    m = arrays.counts.shape[0]
    probs, pos, dist = [], [], []
    for lo in range(0, m, chunk):
        index = jnp.minimum(jnp.arange(lo, lo + chunk), m - 1)
        p, y, d = (np.asarray(x)[: min(chunk, m - lo)] for x in
                   _val_batch(state, arrays, index, state.experiment.model.num_points))
        probs.append(p), pos.append(y), dist.append(d)
    probs, pos, dist = np.concatenate(probs), np.concatenate(pos), np.concatenate(dist)
    valid = probs >= 0
    ap = (float(average_precision_score(pos[valid], probs[valid])) if pos[valid].any()
          else float("nan"))
    top = np.argsort(-probs, axis=1, kind="stable")[:, :10]
    hit = np.take_along_axis(pos & (dist <= HIT_DISTANCE), top, 1)
    return {"val_ap": ap, "val_top10": float(hit.mean())}


# ---------------------------------------------------------------- the loop


def check_resume(workdir: Path, experiment: ProposalExperiment, allow_change: bool) -> None:
    """A workdir's recorded experiment must be this one (but for `train.steps`).

    Raises:
      ConfigChangedError naming the fields that differ; ValueError: config.json does not read.
    """
    path = workdir / "config.json"
    if not path.is_file():
        return
    recorded = read_json(path)
    now = json.loads(experiment.to_json())
    for d in (recorded, now):
        if isinstance(d.get("train"), dict):
            d["train"].pop("steps", None)
    diff = _config_diff(recorded, now)
    if diff and not allow_change:
        raise ConfigChangedError(f"{workdir} was trained with another config ({'; '.join(diff)}); "
                                 "use another --workdir, or --allow-config-change")


@functools.partial(jax.jit, static_argnums=(0,))
def _step_key(seed: int, step):
    return jax.random.fold_in(jax.random.split(jax.random.PRNGKey(seed))[1], step)


def train(experiment: ProposalExperiment, workdir: str | Path, *, progress: bool = True,
          stop_after: int | None = None, allow_config_change: bool = False) -> dict:
    """Builds (or completes) the data, then trains (or resumes) a run in `workdir`.

    Returns:
      {'step', 'loss' (last), 'seconds', 'best_step', 'best_val_top10', 'state'}.
    """
    workdir = Path(workdir)
    e = experiment
    with WorkdirLock(workdir):
        check_resume(workdir, e, allow_config_change)
        paths = proposal_data.build(e.data, progress)
        train_arrays, val_arrays = load_arrays(paths, e.data.val_instances, e.data.max_grasps)
        ckpts = Checkpoints(workdir)
        try:
            state = init_state(e)
            state = ckpts.restore_intact(state) or state
            write_text_atomic(workdir / "config.json", e.to_json())
            truncate_metrics(workdir / METRICS, int(state.step))
            result = _loop(state, e, workdir, ckpts, train_arrays, val_arrays, progress, stop_after)
        finally:
            ckpts.close()
    return result


def _loop(state, e, workdir, ckpts, train_arrays, val_arrays, progress, stop_after) -> dict:
    t = e.train
    end = t.steps if stop_after is None else min(t.steps, stop_after)
    best = ckpts.best_step()
    best_val = ckpts.manager.metrics(best)["val_mAP"] if best is not None else -1.0
    log = (workdir / METRICS).open("a")
    bar = tqdm(total=t.steps, initial=int(state.step), disable=not progress, desc="train proposals",
               dynamic_ncols=True)
    t0, loss = time.perf_counter(), float("nan")
    try:
        for step in range(int(state.step), end):
            new, stats = train_step(state, train_arrays, _step_key(t.seed, step))
            loss = float(stats["loss"])
            if not math.isfinite(loss):
                ckpts.save(step, state)
                raise RuntimeError(f"loss is {loss} at step {step}; the state before it is saved")
            state, done = new, step + 1
            bar.update(1)
            if done % t.log_every == 0 or done == end:
                rec = {"step": done, **{k: float(v) for k, v in stats.items()}}
                log.write(json.dumps(rec) + "\n"), log.flush()
                bar.set_postfix(loss=f"{loss:.3f}", ctrl=f"{float(stats['control_mean']):.3f}")
            if done % t.eval_every == 0 or done == t.steps:
                m = validate(state, val_arrays)
                if m is not None:
                    log.write(json.dumps({"step": done, "event": "val", **m}) + "\n"), log.flush()
                    bar.write(f"step {done}: val AP {m['val_ap']:.3f} "
                              f"top-10 hits {m['val_top10']:.3f}")
                    if m["val_top10"] > best_val:
                        best, best_val = done, m["val_top10"]
                    ckpts.save(done, state, val_map=m["val_top10"])
                    continue
            if done % t.checkpoint_every == 0 or done == end:
                ckpts.save(done, state)
    finally:
        bar.close()
        log.close()
    return {"step": int(state.step), "loss": loss, "seconds": time.perf_counter() - t0,
            "best_step": best, "best_val_top10": best_val, "state": state}


def export(workdir: str | Path, out_dir: str | Path) -> Path:
    """Writes the best (else latest) weights of a proposal workdir as a model folder."""
    from jaxgrasp.models.loading import chosen_step

    workdir = Path(workdir)
    e = ProposalExperiment.from_dict(read_json(workdir / "config.json"))
    ckpts = Checkpoints(workdir)
    try:
        step = chosen_step(ckpts.manager)
        if step is None:
            raise FileNotFoundError(f"{workdir}: no checkpoint to export")
        state = ckpts.restore(init_state(e), step)
    finally:
        ckpts.close()
    return save_proposal_model(out_dir, e.model, state.variables,
                               {"source": str(workdir), "step": int(step),
                                "experiment": e.to_dict()})
