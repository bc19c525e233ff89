"""Scoring whole splits with a model, in fixed-size chunks (one compile), and their metrics."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from train import metrics
from train.batches import PairArrays, PairIndex, eval_inputs


@dataclasses.dataclass(frozen=True)
class PairScores:
    """Model outputs for every pair of a split (host arrays).

    logits: [P, G]; affordance: [P, N''] or None; affordance_points: [P, N'', 3] or None.
    """

    logits: np.ndarray
    affordance: np.ndarray | None
    affordance_points: np.ndarray | None


@functools.lru_cache(maxsize=16)
def make_score_fn(model) -> Callable:
    """jit(variables, inputs) -> (logits, affordance, affordance_points) in inference mode.

    Cached per model (flax modules hash by their fields), so repeated evaluations compile once.
    """

    def score(variables, inputs):
        out = model.apply(variables, inputs, train=False)
        return out.logits, out.affordance, out.affordance_points

    return jax.jit(score)


def score_pairs(score_fn, variables, arrays: PairArrays, adjacency, num_points: int, chunk: int = 8) -> PairScores:
    """Scores all pairs of `arrays`, `chunk` pairs per call (the last chunk padded)."""
    n = arrays.num_pairs
    logits, aff, aff_pts = [], [], []
    for start in range(0, n, chunk):
        idx = np.arange(start, start + chunk) % n
        out = score_fn(variables, eval_inputs(arrays, adjacency, jnp.asarray(idx), num_points))
        keep = min(chunk, n - start)
        logits.append(np.asarray(out[0])[:keep])
        if out[1] is not None:
            aff.append(np.asarray(out[1])[:keep])
            aff_pts.append(np.asarray(out[2])[:keep])
    return PairScores(
        np.concatenate(logits),
        np.concatenate(aff) if aff else None,
        np.concatenate(aff_pts) if aff_pts else None,
    )


MIN_SELECTION_GROUPS = 3


def split_metrics(scores: np.ndarray, arrays: PairArrays, index: PairIndex, object_class: dict, name2wn: dict | None = None) -> dict:
    """SPEC §6 metrics of per-grasp scores [P, G] over the Stage-2 pairs of a split, the
    per-(class, task) table (`metrics.pair_table`, classes by `object_class`) and its mean
    `mAP_pair`, and `mAP`, the checkpoint-selection score.

    mAP_cls groups by `name2wn` when given (SPEC §6), else `object_class`. `mAP` is the mean of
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
    out["mAP_pair"] = float(np.mean([v["AP"] for v in out["pairs"].values()])) if out["pairs"] else float("nan")
    return out


def peak_error(pair_scores: PairScores, arrays: PairArrays, index: PairIndex) -> float:
    """E_peak over the Stage-2 pairs with a representative point; NaN for a model without affordance.

    The bounding box is that of the stored object cloud (all C points), the X the model observed.
    """
    if pair_scores.affordance is None:
        return float("nan")
    obj = np.asarray(arrays.obj)
    points = np.asarray(arrays.clouds)[obj]
    mask = np.asarray(arrays.cloud_mask)[obj]
    has = np.asarray(arrays.has_rep) & index.stage2
    return metrics.e_peak(
        pair_scores.affordance, pair_scores.affordance_points, np.asarray(arrays.rep_point), has, points, mask
    )
