"""FPS (4096 -> 512), ball query (512 centres, r = 0.1, k = 32) and the contact-query kNN
(6 x 1024 control points against 512 points, k = 16) against plain NumPy.

Run: python -m benchmarks.bench_ops
Prints one table with both implementations timed in the same run and their ratio.
"""

from __future__ import annotations

import jax
import numpy as np

from benchmarks.common import machine_line, print_table, time_call
from jaxgrasp import ops


def numpy_fps(points: np.ndarray, n: int) -> np.ndarray:
    chosen = np.zeros(n, np.int64)
    min_sq = np.full(len(points), np.inf, np.float32)
    for i in range(1, n):
        d = ((points - points[chosen[i - 1]]) ** 2).sum(-1)
        np.minimum(min_sq, d, out=min_sq)
        chosen[i] = np.argmax(min_sq)
    return chosen


def numpy_ball_query(points: np.ndarray, centers: np.ndarray, radius: float, k: int) -> np.ndarray:
    sq = ((centers[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    out = np.empty((len(centers), k), np.int64)
    for s in range(len(centers)):
        hits = np.flatnonzero(sq[s] < radius * radius)[:k]
        if len(hits) == 0:
            hits = np.array([np.argmin(sq[s])])
        out[s, : len(hits)] = hits
        out[s, len(hits) :] = hits[0]
    return out


def numpy_knn(query: np.ndarray, points: np.ndarray, k: int) -> np.ndarray:
    sq = ((query[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    return np.argsort(sq, axis=1, kind="stable")[:, :k]


def main() -> None:
    print(machine_line())
    rng = np.random.default_rng(0)
    points = (rng.normal(size=(4096, 3)) * 0.1).astype(np.float32)
    fps = jax.jit(lambda p: ops.farthest_point_sampling_unchecked(p, 512, np.ones(4096, bool)))
    centers = points[numpy_fps(points, 512)]
    bq = jax.jit(lambda p, c: ops.ball_query_unchecked(p, c, 0.1, 32, np.ones(4096, bool)))
    np.testing.assert_array_equal(np.asarray(fps(points)), numpy_fps(points, 512))
    np.testing.assert_array_equal(np.asarray(bq(points, centers)),
                                  numpy_ball_query(points, centers, 0.1, 32))

    query = (rng.normal(size=(6 * 1024, 3)) * 0.1).astype(np.float32)
    knn = jax.jit(lambda q, p: ops.knn_unchecked(q, p, 16, np.ones(512, bool))[1])
    np.testing.assert_array_equal(np.asarray(knn(query, centers)), numpy_knn(query, centers, 16))

    rows = []
    for name, jax_fn, np_fn in [
        ("FPS 4096 -> 512", lambda: fps(points), lambda: numpy_fps(points, 512)),
        ("ball query 512 x 4096, k=32", lambda: bq(points, centers),
         lambda: numpy_ball_query(points, centers, 0.1, 32)),
        ("kNN 6144 x 512, k=16", lambda: knn(query, centers),
         lambda: numpy_knn(query, centers, 16)),
    ]:
        t_jax = time_call(jax_fn, repeats=7)
        t_np = time_call(np_fn, repeats=3)
        rows.append([name, f"{t_jax * 1e3:.2f}", f"{t_np * 1e3:.2f}", f"{t_np / t_jax:.1f}x"])
    print_table(["op", "jax jit (ms)", "numpy (ms)", "speedup"], rows)


if __name__ == "__main__":
    main()
