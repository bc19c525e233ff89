"""`plan_batch` over scenes sharded across devices equals the unsharded call (SPEC 9).

CI has one CPU device, so the check runs in a subprocess with 4 host devices forced through
XLA_FLAGS (the flag must be set before JAX initialises).
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
    import planner

    assert len(jax.devices()) == 4, jax.devices()
    rng = np.random.default_rng(0)
    b, n, m = 8, 96, 64
    points = (rng.normal(size=(b, n, 3)) * 0.05).astype(np.float32)
    points -= points.mean(1, keepdims=True)
    affordance = np.exp(-((points - points[:, :1]) ** 2).sum(-1) / 0.002).astype(np.float32)
    mask = rng.random((b, n)) > 0.1
    mask[:, 0] = True
    scene = (rng.normal(size=(b, m, 3)) * 0.03 + [0.15, 0.0, 0.05]).astype(np.float32)
    scene_mask = np.ones((b, m), bool)
    config = planner.PlannerConfig(dbscan_eps=0.05)
    candidates = planner.candidate_views(32, config.view_radius, config.min_elevation, config.max_elevation)
    args = (points, affordance, mask, scene, scene_mask)

    expected = planner.plan_batch(*args, candidates, config)
    mesh = Mesh(np.array(jax.devices()), ("scenes",))
    by_scene = NamedSharding(mesh, P("scenes"))
    sharded = planner.plan_batch(*(jax.device_put(a, by_scene) for a in args), candidates, config)
    assert len(sharded.best_index.sharding.device_set) == 4, sharded.best_index.sharding
    np.testing.assert_array_equal(np.asarray(sharded.best_index), np.asarray(expected.best_index))
    np.testing.assert_allclose(np.asarray(sharded.losses.total), np.asarray(expected.losses.total), rtol=1e-5, atol=1e-6)
    print("ok")
    """
)


def test_plan_batch_sharded_over_host_devices_matches_unsharded():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    root = Path(__file__).resolve().parents[1]
    env["PYTHONPATH"] = os.pathsep.join([str(root), env.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]
