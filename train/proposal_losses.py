"""Labels and losses of the grasp-proposal network (Contact-GraspNet's, docs/spec.md#11).

Labels live at the network's S predicted points (its FPS points, chosen inside the network), so
they are made in the loss: a point is positive when a seen contact of a valid grasp lies within
`radius` of it, and takes that nearest contact's baseline (toward the grasp's other contact),
approach and width. The losses, per cloud:

    success   binary cross-entropy over the top k = S / 4 points by loss (hard examples)
    width     cross-entropy of the width bins on positives
    control   on positives, the smallest distance between the predicted grasp's control points
              (with the label's width) and those of any valid grasp with a seen contact, or its
              finger-swapped copy; weighted by the predicted confidence (held constant)
    baseline  1 - cos(predicted, label baseline) on positives

Distances are taken relative to the cloud's centre, never from the world origin.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from jaxgrasp import gripper, ops
from jaxgrasp.models.proposer import ProposalOutput, grasp_poses

#: The control points with the fingers swapped (left base/tip <-> right base/tip).
SWAP = jnp.array([0, 1, 4, 5, 2, 3])


class GraspLabels(NamedTuple):
    """The valid grasps of one cloud's object (padded to G), in the cloud's frame.

    Attributes:
      poses: [G, 4, 4]; contacts: [G, 2, 3] (finger +y, finger -y); widths: [G];
      visible: [G, 2] bool, contact seen in the cloud; mask: [G] bool, real grasp.
    """

    poses: jax.Array
    contacts: jax.Array
    widths: jax.Array
    visible: jax.Array
    mask: jax.Array


class PointLabels(NamedTuple):
    """Labels at the S predicted points: positive [S] bool, baseline [S, 3], approach [S, 3],
    width [S] (zeros where not positive)."""

    positive: jax.Array
    baseline: jax.Array
    approach: jax.Array
    width: jax.Array


def _unit(v):
    return v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def point_labels(points: jax.Array, mask: jax.Array, grasps: GraspLabels,
                 radius: float) -> PointLabels:
    """Labels of predicted points [S, 3] (mask [S]) from the seen contacts of `grasps`."""
    c0, c1 = grasps.contacts[:, 0], grasps.contacts[:, 1]
    contacts = jnp.concatenate([c0, c1])                                  # [2G, 3]
    seen = (grasps.visible & grasps.mask[:, None]).T.reshape(-1)          # [2G]
    baseline = jnp.concatenate([_unit(c1 - c0), _unit(c0 - c1)])
    approach = jnp.tile(grasps.poses[:, :3, 0], (2, 1))
    width = jnp.tile(grasps.widths, 2)
    d2 = jnp.where(seen[None], ops.sq_distances_unchecked(points, contacts), jnp.inf)
    nearest = jnp.argmin(d2, axis=1)
    positive = mask & (jnp.min(d2, axis=1) <= radius**2)
    pick = lambda x: jnp.where(positive[:, None] if x.ndim > 1 else positive, x[nearest], 0.0)
    return PointLabels(positive, pick(baseline), pick(approach), pick(width))


def control_distances(points, baseline, approach, widths, grasps: GraspLabels, centre) -> jax.Array:
    """[S] distance (m, over the 18 coordinates of the six control points) from each predicted
    grasp to the nearest valid grasp with a seen contact, either finger order; +inf when none."""
    pred = gripper.transform_points(grasp_poses(points - centre, baseline, approach, widths),
                                    jnp.asarray(gripper.CONTROL_POINTS))          # [S, 6, 3]
    poses = grasps.poses.at[:, :3, 3].add(-centre)
    truth = gripper.transform_points(poses, jnp.asarray(gripper.CONTROL_POINTS))  # [G, 6, 3]
    truth = jnp.concatenate([truth, truth[:, SWAP]]).reshape(-1, 18)              # [2G, 18]
    in_view = jnp.tile(grasps.mask & grasps.visible.any(1), 2)
    p = pred.reshape(-1, 18)
    d2 = (jnp.sum(p**2, -1)[:, None] + jnp.sum(truth**2, -1)[None] - 2 * p @ truth.T)
    d2 = jnp.where(in_view[None], jnp.maximum(d2, 0.0), jnp.inf)
    return jnp.sqrt(jnp.min(d2, axis=1) + 1e-10)


class LossWeights(NamedTuple):
    width: float = 1.0
    control: float = 10.0
    baseline: float = 1.0


def cloud_losses(out: ProposalOutput, grasps: GraspLabels, radius: float, width_bins: int,
                 max_width: float) -> dict:
    """The four losses of one cloud's predictions (`out` without its batch axis)."""
    labels = point_labels(out.points, out.mask, grasps, radius)
    pos = labels.positive.astype(jnp.float32)
    s = out.logits.shape[0]
    per = optax.sigmoid_binary_cross_entropy(out.logits, pos)
    k = max(1, s // 4)
    top = jax.lax.top_k(jnp.where(out.mask, per, -1.0), k)[0]
    success = jnp.sum(jnp.maximum(top, 0.0)) / jnp.maximum(jnp.sum(top >= 0), 1)
    n_pos = jnp.maximum(jnp.sum(pos), 1.0)
    bins = jnp.clip(jnp.floor(labels.width / max_width * width_bins), 0, width_bins - 1)
    width_ce = optax.softmax_cross_entropy_with_integer_labels(out.width_logits,
                                                               bins.astype(jnp.int32))
    width = jnp.sum(width_ce * pos) / n_pos
    centre = jnp.sum(out.points * out.mask[:, None], 0) / jnp.maximum(jnp.sum(out.mask), 1)
    dist = control_distances(out.points, out.baseline, out.approach, labels.width, grasps, centre)
    conf = jax.lax.stop_gradient(jax.nn.sigmoid(out.logits)) * pos
    control = jnp.sum(jnp.where(pos > 0, dist, 0.0) * conf) / jnp.maximum(jnp.sum(conf), 1e-6)
    baseline = jnp.sum((1.0 - jnp.sum(out.baseline * labels.baseline, -1)) * pos) / n_pos
    return {"success": success, "width": width, "control": control, "baseline": baseline,
            "positives": jnp.sum(pos),
            "control_mean": jnp.sum(jnp.where(pos > 0, dist, 0.0)) / n_pos}


def batch_loss(out: ProposalOutput, grasps: GraspLabels, radius: float, width_bins: int,
               max_width: float, weights: LossWeights):
    """(total, per-term means) over a batch: out and grasps with a leading batch axis."""
    terms = jax.vmap(lambda o, g: cloud_losses(o, g, radius, width_bins, max_width))(out, grasps)
    terms = {k: jnp.mean(v) for k, v in terms.items()}
    total = (terms["success"] + weights.width * terms["width"] + weights.control * terms["control"]
             + weights.baseline * terms["baseline"])
    return total, terms
