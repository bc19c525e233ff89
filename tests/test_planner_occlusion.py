"""The occlusion query against float64 NumPy on adversarial scenes; the chunking helper."""

import jax
import numpy as np
import pytest

import planner
from jaxgrasp import chunking


def _numpy_d(positions, targets, obstacles, obstacle_mask, radius):
    """d [V, T] in float64: every triple, the SPEC 7.4 conditions written out."""
    p = positions[:, None, None, :]
    x = targets[None, :, None, :]
    o = obstacles[obstacle_mask][None, None, :, :]
    rel = x - p
    length = np.linalg.norm(rel, axis=-1, keepdims=True)
    u = np.divide(rel, length, out=np.zeros_like(rel), where=length > 0)
    d = o - p
    t = np.sum(u * d, axis=-1)
    perp = np.linalg.norm(d - t[..., None] * u, axis=-1)
    kept = (t > 0) & (t < length[..., 0]) & (perp < radius)
    return np.where(kept, perp, np.inf).min(axis=-1, initial=np.inf)


def _adversarial(seed, v=12, t=70, m=150, radius=0.03):
    rng = np.random.default_rng(seed)
    dirs = rng.normal(size=(v, 3))
    dirs[:, 2] = np.abs(dirs[:, 2]) + 0.1
    pos = 0.5 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    x = rng.normal(scale=0.03, size=(t, 3))
    x[1] = x[0]                                     # coincident targets
    a, b = rng.integers(0, v, m), rng.integers(0, t, m)
    s = rng.uniform(-0.3, 1.3, m)[:, None]          # also behind the camera and the target
    o = pos[a] + s * (x[b] - pos[a]) + rng.normal(scale=0.02, size=(m, 3))
    o[:10] = o[10:20]                               # coincident obstacles
    # Exactly at r_cyl from view 0's ray to target 2, midway (kept only if perp < r: never).
    u = (x[2] - pos[0]) / np.linalg.norm(x[2] - pos[0])
    side = np.cross(u, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    o[20] = pos[0] + 0.2 * u + radius * side
    o[21] = pos[0] + 0.2 * u + 0.999 * radius * side
    o[22] = pos[0]                                  # at the camera
    o[23] = x[3]                                    # on a target
    o[24] = pos[1] - 0.1 * (x[4] - pos[1])          # behind the camera on a line of sight
    o[25] = pos[1] + 0.01 * (x[4] - pos[1])         # just in front of the camera
    omask = rng.random(m) > 0.1
    tmask = rng.random(t) > 0.15
    f32 = lambda a: a.astype(np.float32)
    return f32(pos), f32(x), tmask, f32(o), omask


_brute = jax.jit(planner.brute_min_perp_distance, static_argnums=(5, 6))


@pytest.mark.parametrize("seed,view_chunk,obstacle_chunk", [(0, 5, 32), (1, 12, 7)])
def test_occlusion_query_matches_float64_on_adversarial_scenes(seed, view_chunk, obstacle_chunk):
    radius = 0.03
    pos, x, tmask, o, omask = _adversarial(seed, radius=radius)
    got = np.asarray(_brute(pos, x, o, omask, radius, view_chunk, obstacle_chunk))
    want = _numpy_d(pos.astype(np.float64), x.astype(np.float64), o.astype(np.float64), omask,
                    radius)
    # float32 vs float64 differ only at the planted tie t = ||x - p|| (obstacle 23 on target 3).
    close = np.isclose(got, want, rtol=0, atol=2e-5) | (np.isinf(got) & np.isinf(want))
    assert set(np.nonzero(~close)[1]) <= {3}
    assert np.isfinite(got).mean() > 0.1  # the scene exercises the cylinders
    # The planted obstacles, one at a time in their own scene: exactly at r_cyl is a float32
    # tie (inf, or r rounded down), just inside counts, at the camera (t = 0) never does.
    one = [float(_brute(pos[:1], x[2:3], o[20:23], np.eye(3, dtype=bool)[k], radius, 1, 1)[0, 0])
           for k in range(3)]
    assert np.isinf(one[0]) or one[0] == pytest.approx(radius, rel=1e-6)
    assert one[1] == pytest.approx(0.999 * radius, rel=1e-4) and np.isinf(one[2])


def test_chunked_map_and_chunks_match_direct():
    xs = (np.arange(23.0).reshape(23, 1), np.arange(23))
    for chunk in (1, 4, 23, 50):
        for strided in (False, True):
            out = chunking.chunked_map(lambda a: (a[0] * 2, a[1] + 1), xs, chunk,
                                       strided=strided)
            np.testing.assert_array_equal(out[0], xs[0] * 2)
            np.testing.assert_array_equal(out[1], xs[1] + 1)
    (chunks,), valid = chunking.to_chunks((np.arange(5),), 2, fill=-1)
    np.testing.assert_array_equal(chunks, [[0, 1], [2, 3], [4, -1]])
    np.testing.assert_array_equal(valid, [[True, True], [True, True], [True, False]])
    (strided,), valid = chunking.to_chunks((np.arange(5),), 2, fill=-1, strided=True)
    np.testing.assert_array_equal(strided, [[0, 3], [1, 4], [2, -1]])
    np.testing.assert_array_equal(valid, [[True, True], [True, True], [True, False]])
    with pytest.raises(ValueError, match="chunk"):
        chunking.to_chunks((np.arange(5),), 0)
