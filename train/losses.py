"""Training losses (SPEC §5): masked BCE on grasp logits and the affordance-centroid loss."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from train.metrics import affordance_centroid


def representative_point(centres: jax.Array, labels: jax.Array, mask: jax.Array):
    """Representative point of one object-task pair (SPEC §5).

    `j = argmin_i ||Gc_i - mean(Gc[y=1])|| - ||Gc_i - mean(Gc[y=0])||` over the valid grasps,
    `u = Gc_j`. We use the grasp centre (palm-to-tip midpoint, `jaxgrasp.gripper.grasp_centres`).

    Args:
      centres: [B, 3] grasp centres; labels: [B] {0, 1}; mask: [B] bool (True = real grasp).

    Returns:
      (u [3], has_rep [] bool). `has_rep` is False when the pair lacks a positive or a negative
      grasp; u is then zeros.
    """
    y = labels.astype(bool)
    pos = mask & y
    neg = mask & ~y
    n_pos, n_neg = pos.sum(), neg.sum()
    mean_pos = jnp.sum(centres * pos[:, None], 0) / jnp.maximum(n_pos, 1)
    mean_neg = jnp.sum(centres * neg[:, None], 0) / jnp.maximum(n_neg, 1)
    cost = jnp.linalg.norm(centres - mean_pos, axis=-1) - jnp.linalg.norm(centres - mean_neg, axis=-1)
    j = jnp.argmin(jnp.where(mask, cost, jnp.inf))
    has_rep = (n_pos > 0) & (n_neg > 0)
    return jnp.where(has_rep, centres[j], 0.0), has_rep


def masked_bce(logits: jax.Array, labels: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean binary cross-entropy with logits over the valid grasps of the batch.

    Args:
      logits, labels: [Bt, B]; mask: [Bt, B] bool.
    """
    per = optax.sigmoid_binary_cross_entropy(logits, labels.astype(logits.dtype))
    return jnp.sum(per * mask) / jnp.maximum(mask.sum(), 1)


def affordance_loss(affordance, affordance_points, rep_point, has_rep) -> jax.Array:
    """`||sum_i z''_i X''_i - u||^2` averaged over the pairs that have a representative point.

    Args:
      affordance: [Bt, N'']; affordance_points: [Bt, N'', 3]; rep_point: [Bt, 3]; has_rep: [Bt] bool.
      Pairs without one contribute nothing; a batch without any gives 0.
    """
    centroid = affordance_centroid(affordance, affordance_points)
    sq = jnp.sum((centroid - rep_point) ** 2, axis=-1)
    return jnp.sum(sq * has_rep) / jnp.maximum(has_rep.sum(), 1)
