"""Test support: adversarial scenes for the occlusion (cylinder) query, shared by
tests/test_planner_occlusion.py and the multi-device checks of tests/test_planner_sharding.py.

The scenes plant the cases a float32 query or a pruning bound gets wrong first; the tests hold
the query to a float64 NumPy reference and the pruned query to the brute-force one.
"""

import numpy as np


def adversarial_scene(seed, v=12, t=70, m=150, radius=0.03):
    """(positions [v, 3], targets [t, 3], target_mask [t], obstacles [m, 3], obstacle_mask [m]),
    float32: random views on a half sphere of radius 0.5 around a target blob, obstacles near the
    lines of sight (also behind the camera and the target), coincident targets and obstacles,
    and obstacles planted at the cylinder radius `radius` and at the camera."""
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


def hard_scene(seed, v=9, t=40, m=120, radius=0.03):
    """(positions [v, 3], targets [t, 3], obstacles [m, 3], obstacle_mask [m]), float32: an
    `adversarial_scene` (all targets kept) plus the cases a pruning bound gets wrong first:
    obstacles exactly on rays, at t = 0 and t = ||x - p||, at perp = r, very close to the camera
    (huge angular footprint), targets spread over a wide angle (one behind a camera), duplicates."""
    pos, x, tmask, o, omask = adversarial_scene(seed, v, t, m, radius)
    rng = np.random.default_rng(seed + 100)
    x[-6:] = pos[0] + rng.normal(size=(6, 3)) * 0.4                 # all around camera 0
    x[-7] = pos[0]                                                  # a target at a camera
    for k, s in enumerate([0.0, 1.0, 0.5, 1e-4, 3e-3, 0.999]):      # on view 0's ray to x[5]
        o[30 + k] = pos[0] + s * (x[5] - pos[0])
    u = (x[6] - pos[2]) / np.linalg.norm(x[6] - pos[2])
    side = np.cross(u, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    o[40] = pos[2] + 0.3 * u + radius * side                        # perp = r exactly
    o[41] = pos[2] + 2e-3 * u + 0.9 * radius * side                 # near the camera, off axis
    o[42] = pos[2] + 1e-3 * rng.normal(size=3)                      # closer than r to a camera
    o[43:46] = o[41]                                                # duplicates
    omask[30:46] = True
    return pos, x.astype(np.float32), o.astype(np.float32), omask
