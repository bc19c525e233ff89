"""Evaluation metrics of the TaskGrasp protocol (docs/spec.md#5, #6).

mAP: `sklearn.metrics.average_precision_score` per group (instance, class, task), groups without a
positive skipped (AP is undefined there), plain mean over the remaining groups.

E_peak: distance between the affordance field's weighted centroid and the representative point,
relative to the diagonal of the object's bounding box; averaged over pairs that have a
representative point.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from sklearn.metrics import average_precision_score


def grouped_ap(scores, labels, groups: Sequence[Hashable]) -> dict[Hashable, float]:
    """Average precision per group.

    Args:
      scores: [S] float, higher = more likely positive.
      labels: [S] {0, 1} (or bool).
      groups: [S] group key of each sample.

    Returns:
      {group: AP} for each group with at least one positive (the others are skipped).
    """
    scores = np.asarray(scores, np.float64)
    labels = np.asarray(labels).astype(bool)
    groups = np.asarray(groups, dtype=object)
    if not (scores.shape == labels.shape == groups.shape) or scores.ndim != 1:
        raise ValueError(
            f"scores, labels, groups: expected equal 1-d shapes, got {scores.shape}, "
            f"{labels.shape}, {groups.shape}"
        )
    out = {}
    for g in dict.fromkeys(groups.tolist()):
        sel = groups == g
        if labels[sel].any():
            out[g] = float(average_precision_score(labels[sel], scores[sel]))
    return out


def _mean_of(aps: dict) -> float:
    return float(np.mean(list(aps.values()))) if aps else float("nan")


def mean_ap(scores, labels, groups: Sequence[Hashable]) -> float:
    """Plain mean of `grouped_ap` over groups with a positive; NaN when there is none."""
    return _mean_of(grouped_ap(scores, labels, groups))


def pair_table(scores, labels, classes, tasks) -> dict[str, dict]:
    """Per-(class, task) AP next to its base rate, so that a pair at chance cannot hide in a mean.

    Args:
      scores, labels: [S]; classes, tasks: [S] the object class and task of each sample.

    Returns:
      {"class/task": {"AP", "base" (positive rate: a random ranking's expected AP), "lift"
      ((AP - base) / (1 - base): 0 at chance, 1 perfect), "samples"}} over the pairs with a
      positive, sorted by name.
    """
    keys = [f"{c}/{t}" for c, t in zip(classes, tasks)]
    aps = grouped_ap(scores, labels, keys)
    labels = np.asarray(labels).astype(bool)
    keys = np.asarray(keys, dtype=object)
    out = {}
    for k in sorted(aps):
        sel = keys == k
        base = float(labels[sel].mean())
        lift = (aps[k] - base) / (1.0 - base) if base < 1 else float("nan")
        out[k] = {"AP": aps[k], "base": base, "lift": lift, "samples": int(sel.sum())}
    return out


def low_lift_pairs(table: dict[str, dict], min_lift: float = 0.3) -> tuple[list[str], list[str]]:
    """(pairs whose lift is below `min_lift`, pairs with no negative grasp) of a `pair_table`.

    A pair whose grasps are all positive has no ranking to get wrong (AP 1 at any scores, lift
    undefined): it is reported apart, neither passed nor failed.
    """
    untestable = [k for k, v in table.items() if not v["base"] < 1.0]
    low = [k for k, v in table.items() if k not in untestable and not v["lift"] >= min_lift]
    return low, untestable


def taskgrasp_map(scores, labels, instances, classes, tasks) -> dict[str, float]:
    """mAP_ins, mAP_cls, mAP_task (docs/spec.md#6) of one set of scored test samples, in [0, 1].

    Args:
      scores, labels: [S].
      instances, classes, tasks: [S] the object id, its class (`name2wn`) and the task of each
        sample.

    Returns:
      {'mAP_ins', 'mAP_cls', 'mAP_task'} and the number of groups each mean is over.
    """
    out = {}
    for name, groups in (("ins", instances), ("cls", classes), ("task", tasks)):
        aps = grouped_ap(scores, labels, groups)
        out[f"mAP_{name}"] = _mean_of(aps)
        out[f"groups_{name}"] = len(aps)
    return out


def affordance_centroid(affordance: jax.Array, points: jax.Array) -> jax.Array:
    """Weighted centroid `sum_i z_i X_i` of an affordance field.

    Args:
      affordance: [..., N''] softmax scores (sum to 1 over N'').
      points: [..., N'', 3] the points they sit on.

    Returns:
      [..., 3].
    """
    return jnp.einsum("...n,...nc->...c", affordance, points)


def bbox_diagonal(points: jax.Array, mask: jax.Array) -> jax.Array:
    """Diagonal of the axis-aligned bounding box of the valid points.

    Args:
      points: [..., N, 3]; mask: [..., N] bool.

    Returns:
      [...] float32.
    """
    m = mask[..., None]
    hi = jnp.max(jnp.where(m, points, -jnp.inf), axis=-2)
    lo = jnp.min(jnp.where(m, points, jnp.inf), axis=-2)
    return jnp.linalg.norm(hi - lo, axis=-1)


def peak_errors(affordance, affordance_points, rep_point, points, point_mask) -> jax.Array:
    """Relative peak error of each pair (docs/spec.md#5), before the average.

    Args:
      affordance: [P, N''] softmax scores; affordance_points: [P, N'', 3].
      rep_point: [P, 3] representative points.
      points: [P, N, 3], point_mask: [P, N] the object cloud X whose bounding box normalises.

    Returns:
      [P] `||sum_i z_i X''_i - u|| / diag(bbox(X))`.
    """
    centroid = affordance_centroid(affordance, affordance_points)
    return jnp.linalg.norm(centroid - rep_point, axis=-1) / bbox_diagonal(points, point_mask)


def e_peak(affordance, affordance_points, rep_point, has_rep, points, point_mask) -> float:
    """E_peak: `peak_errors` averaged over pairs that have a representative point (`has_rep [P]`).

    NaN when no pair has one.
    """
    errs = np.asarray(peak_errors(affordance, affordance_points, rep_point, points, point_mask))
    has_rep = np.asarray(has_rep, bool)
    return float(errs[has_rep].mean()) if has_rep.any() else float("nan")
