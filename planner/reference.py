"""Plain NumPy docs/spec.md#7, the yardstick for tests and `benchmarks/bench_planner.py`.

A loop over views, vectorised over points, in the dtype of the inputs (float64 for accuracy
checks). Written for clarity, not speed: it is what the jitted planner is measured against.
"""

from __future__ import annotations

import numpy as np
from sklearn.cluster import DBSCAN


def normalized_weights(weights, mask):
    w = np.where(mask, weights, 0.0)
    if w.sum() > 0:
        return w / w.sum()
    return mask / max(mask.sum(), 1)


def view_losses(positions, targets, weights, target_mask, obstacles, obstacle_mask, centroid,
                w1=0.6, w2=0.2, radius=0.03, scale=1000.0):
    """Returns (orient, occ, elev, total), each [V], with the semantics of `planner.view_losses`."""
    w = normalized_weights(weights, target_mask)[target_mask]
    x = targets[target_mask]
    o = obstacles[obstacle_mask]
    to_c = centroid - x
    n = np.linalg.norm(to_c, axis=1, keepdims=True)
    dirs = np.divide(to_c, n, out=np.zeros_like(to_c), where=n > 0)
    out = np.zeros((4, len(positions)), positions.dtype)
    for j, p in enumerate(positions):
        v = (centroid - p) / np.linalg.norm(centroid - p)
        orient = 1.0 - np.sum(w * (dirs @ v))
        rel = x - p
        length = np.linalg.norm(rel, axis=1)
        u = rel / length[:, None]
        d = o - p                                              # [M, 3]
        t = u @ d.T                                            # [T, M]
        r = d[None, :, :] - t[:, :, None] * u[:, None, :]      # [T, M, 3]
        perp = np.linalg.norm(r, axis=2)
        kept = (t > 0) & (t < length[:, None]) & (perp < radius)
        dist = np.where(kept, perp, np.inf).min(axis=1, initial=np.inf)
        occ = np.sum(w / (1.0 + scale * dist))
        q = p - centroid
        rho = np.hypot(q[0], q[1])
        elev = abs(q[2]) / rho if rho > 0 else np.inf
        total = orient + w1 * occ + (w2 * elev if w2 != 0 else 0.0)
        out[:, j] = orient, occ, elev, total
    return tuple(out)


def target_region(points, affordance, mask, percentile=90.0, eps=0.03, min_samples=5):
    """(high [N] bool, target [N] bool) via np.percentile and sklearn's DBSCAN."""
    z = np.where(mask, affordance, 0.0)
    high = mask & (z >= np.percentile(z[mask], percentile))
    idx = np.flatnonzero(high)
    labels = DBSCAN(eps=eps, min_samples=min_samples).fit(points[idx]).labels_
    target = high.copy()
    if (labels >= 0).any():
        sizes = np.bincount(labels[labels >= 0])
        target[:] = False
        target[idx[labels == np.argmax(sizes)]] = True
    return high, target
