"""Training losses (docs/spec.md#5): masked BCE on grasp logits and the affordance-centroid loss."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from jaxgrasp.supervision import representative_point  # noqa: F401  (re-exported)
from train.metrics import affordance_centroid


def masked_bce(logits: jax.Array, labels: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean binary cross-entropy with logits over the valid grasps of the batch.

    Args:
      logits, labels: [Bt, B]; mask: [Bt, B] bool.
    """
    per = optax.sigmoid_binary_cross_entropy(logits, labels.astype(logits.dtype))
    return jnp.sum(per * mask) / jnp.maximum(mask.sum(), 1)


def affordance_loss(affordance, affordance_points, rep_point, has_rep, frame_scale) -> jax.Array:
    """`||sum_i z''_i X''_i - u||^2` in the model's unit frame, averaged over the pairs that have a
    representative point.

    The squared distance is multiplied by `frame_scale^2` (1 / the cloud's max radius, squared), so
    it is measured in the unit-radius frame the model normalises to: omega then means what it
    means in the paper (0.1), and a 30 cm kettle weighs the same as a 10 cm knife.

    Args:
      affordance: [Bt, N'']; affordance_points: [Bt, N'', 3] (metres); rep_point: [Bt, 3];
      has_rep: [Bt] bool; frame_scale: [Bt], the model's `normalize_cloud` scale of each input.
      Pairs without a representative point contribute nothing; a batch without any gives 0.
    """
    centroid = affordance_centroid(affordance, affordance_points)
    sq = jnp.sum((centroid - rep_point) ** 2, axis=-1) * frame_scale**2
    return jnp.sum(sq * has_rep) / jnp.maximum(has_rep.sum(), 1)
