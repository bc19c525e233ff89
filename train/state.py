"""The training state, the optimiser, and one pure training step (as in the Flax examples).

`TrainState` is a pytree of the arrays that change (step, params, batch_stats, opt_state); the
model and the `TrainConfig` ride along as static fields, so `train_step(state, batch, key)` is a
module-level function jitted once: a second run of the same config in a process (resume, tests)
reuses its compile, since flax modules and frozen configs compare by value.
"""

from __future__ import annotations

import math
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax

from jaxgrasp.models import init_variables
from train.batches import Batch
from train.config import TrainConfig
from train.losses import affordance_loss, masked_bce


@flax.struct.dataclass
class TrainState:
    """step [] int32; params, batch_stats: the model's variables; opt_state: the optimiser's.

    Static: model (GCNGraspV1 / V2 module), config (the TrainConfig that builds the optimiser).
    """

    step: jax.Array
    params: Any
    batch_stats: Any
    opt_state: Any
    model: Any = flax.struct.field(pytree_node=False)
    config: TrainConfig = flax.struct.field(pytree_node=False)

    @property
    def variables(self) -> dict:
        return {"params": self.params, "batch_stats": self.batch_stats}


def lr_schedule(t: TrainConfig) -> optax.Schedule:
    """'v1': lr x lr_decay every lr_decay_samples grasp samples (Bt x B per step), floor lr_floor;
    'cosine': linear warmup, cosine decay to lr_floor over `steps`."""
    if t.schedule == "v1":
        every = max(1, math.ceil(t.lr_decay_samples / (t.pairs_per_batch * t.grasps_per_pair)))
        return optax.exponential_decay(t.lr, every, t.lr_decay, staircase=True,
                                       end_value=t.lr_floor)
    return optax.warmup_cosine_decay_schedule(
        0.0, t.lr, max(t.warmup_steps, 1), max(t.steps, t.warmup_steps + 1), t.lr_floor
    )


def make_optimizer(t: TrainConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(t.clip_norm), optax.adam(lr_schedule(t)))


def run_keys(seed: int) -> tuple[jax.Array, jax.Array]:
    """(init key, data key) of a run: the step's key is `fold_in(data key, step)`."""
    init_key, data_key = jax.random.split(jax.random.PRNGKey(seed))
    return init_key, data_key


def init_state(model, config: TrainConfig, key: jax.Array | None = None) -> TrainState:
    """Step 0: fresh variables (from `run_keys(config.seed)` unless `key`) and optimiser state."""
    key = run_keys(config.seed)[0] if key is None else key
    variables = init_variables(model, key)
    return TrainState(
        step=jnp.asarray(0, jnp.int32),
        params=variables["params"],
        batch_stats=variables["batch_stats"],
        opt_state=make_optimizer(config).init(variables["params"]),
        model=model,
        config=config,
    )


def _loss(params, state: TrainState, batch: Batch, key: jax.Array):
    """BCE (+ omega x affordance loss for v2), with the new batch statistics."""
    out, updates = state.model.apply(
        {"params": params, "batch_stats": state.batch_stats}, batch.inputs, train=True,
        rngs={"dropout": key}, mutable=["batch_stats"],
    )
    bce = masked_bce(out.logits, batch.labels, batch.inputs.grasp_mask)
    aff = jnp.zeros(())
    if out.affordance is not None and state.config.omega > 0:
        aff = affordance_loss(out.affordance, out.affordance_points, batch.rep_point, batch.has_rep,
                              batch.frame_scale)
    return bce + state.config.omega * aff, (updates.get("batch_stats", state.batch_stats), bce, aff)


@jax.jit
def train_step(state: TrainState, batch: Batch, key: jax.Array) -> tuple[TrainState, dict]:
    """One optimiser step on `batch` with dropout key `key`.

    Returns:
      (new state, {'loss', 'bce', 'aff', 'grad_norm', 'grasps'} scalars).
    """
    (loss, (batch_stats, bce, aff)), grads = jax.value_and_grad(_loss, has_aux=True)(
        state.params, state, batch, key
    )
    updates, opt_state = make_optimizer(state.config).update(grads, state.opt_state, state.params)
    new_state = state.replace(
        step=state.step + 1,
        params=optax.apply_updates(state.params, updates),
        batch_stats=batch_stats,
        opt_state=opt_state,
    )
    stats = {"loss": loss, "bce": bce, "aff": aff, "grad_norm": optax.tree.norm(grads),
             "grasps": batch.inputs.grasp_mask.sum()}
    return new_state, stats
