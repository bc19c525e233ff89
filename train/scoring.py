"""Scoring whole splits with a model (`jaxgrasp.models.score_batch`: fixed blocks, one compile),
and their metrics."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxgrasp.models import GraspScores, score_batch
from train import metrics
from train.batches import PairArrays, PairIndex, eval_inputs


def score_pairs(model, variables, arrays: PairArrays, adjacency, num_points: int,
                chunk: int = 8) -> GraspScores:
    """Scores every pair of `arrays` (un-augmented, the first `num_points` stored points),
    `chunk` pairs per model call.

    Returns:
      `GraspScores`: logits [P, G] (0 on padded grasp slots), affordance_points [P, N'', 3] and
      affordance [P, N''] (None for GCNGrasp-v1).
    """
    batch = eval_inputs(arrays, adjacency, jnp.arange(arrays.num_pairs), num_points)
    return score_batch(model, variables, batch, cloud_chunk=chunk,
                       grasp_chunk=max(1, arrays.grasps.shape[1]))


MIN_SELECTION_GROUPS = 3


def split_metrics(scores: np.ndarray, arrays: PairArrays, index: PairIndex, object_class: dict,
                  name2wn: dict | None = None) -> dict:
    """docs/spec.md#6 metrics of per-grasp scores [P, G] over the Stage-2 pairs of a split, the
    per-(class, task) table (`metrics.pair_table`, classes by `object_class`) and its mean
    `mAP_pair`, and `mAP`, the checkpoint-selection score.

    mAP_cls groups by `name2wn` when given (docs/spec.md#6), else `object_class`. `mAP` is the mean
    of
    those of mAP_ins / mAP_cls / mAP_task that average over at least `MIN_SELECTION_GROUPS` groups:
    the t-split's validation set holds a single task, and a one-group mAP_task would let one
    task's ranking pick the checkpoint.
    """
    gmask = np.asarray(arrays.grasp_mask) & index.stage2[:, None]
    labels = np.asarray(arrays.labels)
    p_idx, g_idx = np.nonzero(gmask)
    objs = [index.pairs[p][0] for p in p_idx]
    tasks = [index.pairs[p][1] for p in p_idx]
    cls_of = (lambda o: name2wn.get(o, object_class[o])) if name2wn else (lambda o: object_class[o])
    s, y = scores[p_idx, g_idx], labels[p_idx, g_idx]
    out = metrics.taskgrasp_map(s, y, objs, [cls_of(o) for o in objs], tasks)
    out["samples"] = len(p_idx)
    kinds = [k for k in ("ins", "cls", "task") if out[f"groups_{k}"] >= MIN_SELECTION_GROUPS]
    kinds = kinds or ["ins", "cls", "task"]
    out["mAP"] = float(np.mean([out[f"mAP_{k}"] for k in kinds]))
    out["pairs"] = metrics.pair_table(s, y, [object_class[o] for o in objs], tasks)
    out["mAP_pair"] = (float(np.mean([v["AP"] for v in out["pairs"].values()])) if out["pairs"]
                       else float("nan"))
    return out


def peak_error(pair_scores: GraspScores, arrays: PairArrays, index: PairIndex) -> float:
    """E_peak over the Stage-2 pairs with a representative point; NaN for a model without
    affordance.

    The bounding box is that of the stored object cloud (all C points), the X the model observed.
    """
    if pair_scores.affordance is None:
        return float("nan")
    obj = np.asarray(arrays.obj)
    points = np.asarray(arrays.clouds)[obj]
    mask = np.asarray(arrays.cloud_mask)[obj]
    has = np.asarray(arrays.has_rep) & index.stage2
    return metrics.e_peak(
        pair_scores.affordance, pair_scores.affordance_points, np.asarray(arrays.rep_point), has,
        points, mask
    )
