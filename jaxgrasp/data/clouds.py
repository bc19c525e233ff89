"""Fixed-size clouds: a random subset of at most `size` points, zero-padded, with a mask."""

from __future__ import annotations

import numpy as np


def subsample_and_pad(points, size: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """A random subset of at most `size` rows of `points`, zero-padded to `size` rows.

    Args:
      points: [N, D] array (N may be 0).
      size: rows of the result, >= 1.
      rng: a `np.random.Generator` or a seed for `np.random.default_rng`.

    Returns:
      (out [size, D] float32, mask [size] bool): row i < min(N, size) is `points[perm[i]]` for a
      random permutation `perm`, the rest are zeros with mask False.
    """
    points = np.asarray(points, np.float32)
    if points.ndim != 2:
        raise ValueError(f"points: expected shape [N, D], got {list(points.shape)}")
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
        raise ValueError(f"size: expected a positive int, got {size!r}")
    idx = np.random.default_rng(rng).permutation(len(points))[:size]
    out = np.zeros((size, points.shape[1]), np.float32)
    out[:len(idx)] = points[idx]
    return out, np.arange(size) < len(idx)
