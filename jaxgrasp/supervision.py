"""Affordance supervision (docs/spec.md#5): the representative point of an object-task pair.

One implementation, used by training (`train.losses`, vmapped over pairs on device) and by the
data reader (`TaskGraspData.representative_point`, one pair on the host).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def representative_point(centres: jax.Array, labels: jax.Array, mask: jax.Array):
    """Representative point of one object-task pair (docs/spec.md#5).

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
    cost = jnp.linalg.norm(centres - mean_pos, axis=-1) - jnp.linalg.norm(
        centres - mean_neg, axis=-1
    )
    j = jnp.argmin(jnp.where(mask, cost, jnp.inf))
    has_rep = (n_pos > 0) & (n_neg > 0)
    return jnp.where(has_rep, centres[j], 0.0), has_rep
