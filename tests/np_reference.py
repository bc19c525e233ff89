"""NumPy brute-force references the tests check against: docs/spec.md#2's point ops (shared by
the op and module tests) and average precision from its definition (the metric and evaluation
tests)."""

import numpy as np


def np_fps(points, n, mask):
    valid = np.flatnonzero(mask)
    chosen = [valid[0]]
    min_sq = np.full(len(points), np.inf)
    for _ in range(1, n):
        d = ((points - points[chosen[-1]]) ** 2).sum(-1)
        min_sq = np.minimum(min_sq, d)
        cand = np.where(mask, min_sq, -1.0)
        chosen.append(int(np.argmax(cand)))  # first max = lowest index
    return np.array(chosen)


def np_ball_query(points, centers, radius, k, mask):
    out = np.zeros((len(centers), k), int)
    for s, c in enumerate(centers):
        sq = ((points - c) ** 2).sum(-1)
        hits = [i for i in range(len(points)) if mask[i] and sq[i] < radius**2][:k]
        if not hits:
            hits = [int(np.argmin(np.where(mask, sq, np.inf)))]
        out[s] = hits + [hits[0]] * (k - len(hits))
    return out


def np_knn(query, points, k, mask):
    sq = ((query[:, None] - points[None]) ** 2).sum(-1)
    sq = np.where(mask[None], sq, np.inf)
    idx = np.argsort(sq, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(sq, idx, 1), idx


def np_three_nn(query, points, values, mask):
    sq, idx = np_knn(query.astype(np.float64), points.astype(np.float64), 3, mask)
    w = 1.0 / (np.sqrt(sq) + 1e-8)
    w /= w.sum(1, keepdims=True)
    return (values[idx] * w[..., None]).sum(1)


def np_average_precision(labels, scores):
    """Average precision from its definition, independently of sklearn: sum over the distinct
    score thresholds (descending) of (recall step) x (precision at that threshold)."""
    labels = np.asarray(labels, bool)
    scores = np.asarray(scores, np.float64)
    ap, prev_recall = 0.0, 0.0
    for t in np.unique(scores)[::-1]:
        sel = scores >= t
        recall = labels[sel].sum() / labels.sum()
        ap += (recall - prev_recall) * labels[sel].mean()
        prev_recall = recall
    return ap
