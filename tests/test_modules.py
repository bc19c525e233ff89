"""Flax building blocks against NumPy brute force with the same parameters (tiny shapes)."""

import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads
from np_reference import np_ball_query, np_fps

from jaxgrasp import graph, modules

EPS = modules.BN_EPSILON


def randomize_stats(variables, seed=0):
    """Non-trivial running averages, so eval-mode BatchNorm is checked for real."""
    rng = np.random.default_rng(seed)
    stats = jax.tree.map(lambda x: jnp.asarray(rng.uniform(0.5, 1.5, x.shape), jnp.float32),
                         variables["batch_stats"])
    stats = jax.tree_util.tree_map_with_path(
        lambda path, x: x - 1.0 if path[-1].key == "mean" else x, stats
    )
    return {**variables, "batch_stats": stats}


def np_shared_mlp(params, stats, x):
    """Eval-mode SharedMLP by hand."""
    for i in range(len([k for k in params if k.startswith("Dense")])):
        x = x @ np.asarray(params[f"Dense_{i}"]["kernel"])
        bn, st = params[f"BatchNorm_{i}"], stats[f"BatchNorm_{i}"]
        x = (x - st["mean"]) / np.sqrt(st["var"] + EPS) * bn["scale"] + bn["bias"]
        x = np.maximum(x, 0.0)
    return x


def cloud(n, c=2, seed=0, pad=0):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-1, 1, (1, n, 3)).astype(np.float32)
    feats = rng.normal(size=(1, n, c)).astype(np.float32)
    mask = np.ones((1, n), bool)
    if pad:
        mask[0, -pad:] = False
        xyz[0, -pad:] = 50.0  # garbage far away: would be picked first by an unmasked FPS
    return xyz, feats, mask


def test_shared_mlp_batchnorm_train_vs_eval_and_mask():
    mlp = modules.SharedMLP((4,))
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, 5, 3)).astype(np.float32)
    mask = np.ones((2, 5), bool)
    mask[1, 3:] = False
    variables = randomize_stats(jax.jit(mlp.init)(jax.random.key(0), x, mask))

    def train_step(x):
        return mlp.apply(variables, x, mask, train=True, mutable=["batch_stats"])

    y, updates = jax.jit(train_step)(x)
    garbage = x.copy()
    garbage[1, 3:] = 1e3
    y_garbage, updates_garbage = jax.jit(train_step)(garbage)
    # Masked points change neither the statistics nor the valid outputs.
    np.testing.assert_allclose(np.asarray(y_garbage)[mask], np.asarray(y)[mask], rtol=1e-5,
                               atol=1e-5)
    stats = jax.tree.map(np.asarray, updates["batch_stats"])
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5), stats,
                 jax.tree.map(np.asarray, updates_garbage["batch_stats"]))

    h = x[mask] @ np.asarray(variables["params"]["Dense_0"]["kernel"])  # valid rows only
    old = variables["batch_stats"]["BatchNorm_0"]
    np.testing.assert_allclose(
        stats["BatchNorm_0"]["mean"], 0.9 * np.asarray(old["mean"]) + 0.1 * h.mean(0), rtol=1e-5,
        atol=1e-6)
    np.testing.assert_allclose(
        stats["BatchNorm_0"]["var"], 0.9 * np.asarray(old["var"]) + 0.1 * h.var(0), rtol=1e-4,
        atol=1e-6)
    # Train mode normalises with the batch statistics, eval mode with the running averages.
    np.testing.assert_allclose(np.asarray(y)[mask],
                               np.maximum((h - h.mean(0)) / np.sqrt(h.var(0) + EPS), 0),
                               rtol=1e-4, atol=1e-4)
    y_eval = mlp.apply(variables, x, mask, train=False)
    expected = np_shared_mlp(variables["params"], variables["batch_stats"], x)
    np.testing.assert_allclose(np.asarray(y_eval), expected, rtol=1e-5, atol=1e-5)


def test_set_abstraction_msg_matches_numpy():
    xyz, feats, mask = cloud(24, pad=4)
    sa = modules.SetAbstraction(6, (0.5, 0.9), (4, 5), ((4,), (3, 5)))
    variables = randomize_stats(jax.jit(sa.init)(jax.random.key(1), xyz, feats, mask))
    new_xyz, new_feats, new_mask = jax.jit(lambda v: sa.apply(v, xyz, feats, mask))(variables)

    p, f, m = xyz[0].astype(np.float64), feats[0], mask[0]
    centres_idx = np_fps(p, 6, m)
    np.testing.assert_allclose(np.asarray(new_xyz[0]), xyz[0, centres_idx])
    assert np.asarray(new_mask).all()
    outs = []
    for s, (r, k) in enumerate(((0.5, 4), (0.9, 5))):
        idx = np_ball_query(p, p[centres_idx], r, k, m)
        grouped = np.concatenate([xyz[0][idx] - xyz[0, centres_idx][:, None], f[idx]], -1)
        name = f"SharedMLP_{s}"
        h = np_shared_mlp(variables["params"][name], variables["batch_stats"][name], grouped)
        outs.append(h.max(1))
    np.testing.assert_allclose(np.asarray(new_feats[0]), np.concatenate(outs, -1), rtol=1e-4,
                               atol=1e-5)


def test_set_abstraction_group_all_ignores_padding():
    xyz, feats, mask = cloud(10, pad=3)
    sa = modules.SetAbstraction(None, (), (), ((4, 6),))
    variables = randomize_stats(jax.jit(sa.init)(jax.random.key(2), xyz, feats, mask))
    new_xyz, pooled, new_mask = sa.apply(variables, xyz, feats, mask)
    grouped = np.concatenate([xyz[0], feats[0]], -1)[mask[0]]
    expected = np_shared_mlp(variables["params"]["SharedMLP_0"],
                             variables["batch_stats"]["SharedMLP_0"], grouped)
    np.testing.assert_allclose(np.asarray(pooled[0, 0]), expected.max(0), rtol=1e-5, atol=1e-5)
    assert new_xyz.shape == (1, 1, 3) and bool(new_mask[0, 0])


def test_feature_propagation_matches_numpy():
    xyz, skip, mask = cloud(12, c=2, seed=3, pad=2)
    coarse, coarse_feats, coarse_mask = cloud(6, c=3, seed=4, pad=1)
    fp = modules.FeaturePropagation((4,))
    args = (xyz, coarse, skip, coarse_feats, mask, coarse_mask)
    variables = randomize_stats(jax.jit(fp.init)(jax.random.key(3), *args))
    out = fp.apply(variables, *args)

    q, src, valid = xyz[0].astype(np.float64), coarse[0].astype(np.float64), coarse_mask[0]
    d = np.sqrt(((q[:, None] - src[None]) ** 2).sum(-1))
    d = np.where(valid[None], d, np.inf)
    nn3 = np.argsort(d, axis=1, kind="stable")[:, :3]
    w = 1.0 / (np.take_along_axis(d, nn3, 1) + 1e-8)
    w /= w.sum(1, keepdims=True)
    interp = (w[..., None] * coarse_feats[0][nn3]).sum(1)
    h = np.concatenate([interp, skip[0]], -1)
    expected = np_shared_mlp(variables["params"]["SharedMLP_0"],
                             variables["batch_stats"]["SharedMLP_0"], h)
    np.testing.assert_allclose(np.asarray(out[0])[mask[0]], expected[mask[0]], rtol=1e-4, atol=1e-5)


def test_graph_conv_matches_kipf_welling():
    rng = np.random.default_rng(5)
    adj = (rng.uniform(size=(6, 6)) < 0.4).astype(np.float32)
    adj = np.triu(adj, 1)
    adj = adj + adj.T
    x = rng.normal(size=(2, 6, 3)).astype(np.float32)
    layer = modules.GraphConv(4)
    a_hat = graph.normalized_adjacency(adj)
    variables = jax.jit(layer.init)(jax.random.key(4), x, a_hat)
    variables = jax.tree.map(lambda v: v + 0.3, variables)  # non-zero bias
    out = layer.apply(variables, x, a_hat)
    a = adj + np.eye(6)
    d = np.diag(a.sum(1) ** -0.5)
    w = np.asarray(variables["params"]["Dense_0"]["kernel"])
    b = np.asarray(variables["params"]["bias"])
    np.testing.assert_allclose(np.asarray(out), d @ a @ d @ x @ w + b, rtol=1e-5, atol=1e-5)


def test_gcn_stack_train_mode_and_dropout_match_numpy():
    # Train mode by hand: graph conv, batch-statistics BatchNorm, ReLU, then dropout, whose output
    # must be 0 or relu / keep entrywise, drop about half, differ between keys and feed the next
    # layer.
    rng = np.random.default_rng(12)
    x = rng.normal(size=(3, 5, 4)).astype(np.float32)
    adj = np.zeros((5, 5), np.float32)
    for a, b in ((0, 1), (1, 2), (3, 4)):
        adj[a, b] = adj[b, a] = 1
    a_hat = np.asarray(graph.normalized_adjacency(jnp.asarray(adj)), np.float64)
    gcn = modules.GCN((8, 8, 2), dropout=0.5)
    variables = jax.jit(gcn.init)(jax.random.key(0), x, a_hat)
    params = jax.tree.map(np.asarray, variables["params"])

    def run(key):
        out, state = gcn.apply(variables, x, a_hat, None, True, rngs={"dropout": key},
                               mutable=["batch_stats", "intermediates"], capture_intermediates=True)
        drops = [np.asarray(state["intermediates"][f"Dropout_{i}"]["__call__"][0]) for i in (0, 1)]
        return np.asarray(out), drops

    def conv(h, i):
        p = params[f"GraphConv_{i}"]
        return a_hat @ h @ p["Dense_0"]["kernel"] + p["bias"]

    out, drops = run(jax.random.key(1))
    h, dropped_share = x.astype(np.float64), []
    for i in (0, 1):
        h = conv(h, i)
        bn = params[f"BatchNorm_{i}"]
        mean, var = h.mean((0, 1)), h.var((0, 1))
        relu = np.maximum((h - mean) / np.sqrt(var + EPS) * bn["scale"] + bn["bias"], 0.0)
        kept = np.isclose(drops[i], 2.0 * relu, rtol=1e-4, atol=1e-5)
        dropped = np.isclose(drops[i], 0.0, atol=1e-7)
        assert (kept | dropped).all()
        dropped_share.append(dropped[relu > 1e-3].mean())
        h = drops[i].astype(np.float64)
    np.testing.assert_allclose(out, conv(h, 2), rtol=1e-4, atol=1e-5)
    assert all(0.25 < share < 0.75 for share in dropped_share)   # 120 Bernoulli(0.5) draws each
    _, other = run(jax.random.key(2))
    assert not np.array_equal(drops[0] == 0, other[0] == 0)
    assert set(variables["params"]) == {"GraphConv_0", "GraphConv_1", "GraphConv_2",
                                        "BatchNorm_0", "BatchNorm_1"}


def test_contact_query_matches_numpy():
    rng = np.random.default_rng(6)
    xyz = rng.uniform(-1, 1, (20, 3)).astype(np.float32)
    mask = np.ones(20, bool)
    mask[::5] = False
    control = rng.uniform(-1, 1, (2, 6, 3)).astype(np.float32)
    idx = np.asarray(modules.contact_query(xyz, mask, control, 3))
    assert idx.shape == (2, 6, 3)
    d = ((control.reshape(-1, 1, 3).astype(np.float64) - xyz[None]) ** 2).sum(-1)
    d = np.where(mask[None], d, np.inf)
    expected = np.argsort(d, axis=1, kind="stable")[:, :3].reshape(2, 6, 3)
    np.testing.assert_array_equal(idx, expected)


def test_contact_grasp_head_padding_grasps_do_not_matter_in_eval():
    xyz, feats, mask = cloud(16, c=3, seed=7, pad=3)
    control = np.random.default_rng(8).uniform(-1, 1, (1, 3, 6, 3)).astype(np.float32)
    head = modules.ContactGraspHead(k=4, mlp=(5,), hidden=(6,))
    gmask = np.array([[True, True, False]])
    variables = randomize_stats(jax.jit(head.init)(jax.random.key(5), xyz, feats, mask, control,
                                                   gmask))
    logits = head.apply(variables, xyz, feats, mask, control, gmask)
    single = head.apply(variables, xyz, feats, mask, control[:, :1], gmask[:, :1])
    assert logits.shape == (1, 3)
    np.testing.assert_allclose(np.asarray(logits[:, :1]), np.asarray(single), rtol=1e-5, atol=1e-6)


def np_mlp_head(params, stats, x):
    """Eval-mode MLPHead by hand (dropout is off in eval)."""
    hidden = len([k for k in params if k.startswith("BatchNorm")])
    for i in range(hidden):
        x = x @ np.asarray(params[f"Dense_{i}"]["kernel"])
        bn, st = params[f"BatchNorm_{i}"], stats[f"BatchNorm_{i}"]
        x = np.maximum((x - st["mean"]) / np.sqrt(st["var"] + EPS) * bn["scale"] + bn["bias"], 0.0)
    last = params[f"Dense_{hidden}"]
    return x @ np.asarray(last["kernel"]) + np.asarray(last["bias"])


def test_contact_grasp_head_matches_numpy():
    # Brute force of docs/spec.md#5's head: group [x_j - c, F_j] around each control point's k
    # nearest
    # valid points, shared MLP, max-pool, concatenate the 6, MLP to a logit.
    xyz, feats, mask = cloud(24, c=3, seed=11, pad=4)
    control = np.random.default_rng(12).uniform(-1, 1, (1, 5, 6, 3)).astype(np.float32)
    head = modules.ContactGraspHead(k=4, mlp=(5, 7), hidden=(6,))
    gmask = np.ones((1, 5), bool)
    variables = randomize_stats(jax.jit(head.init)(jax.random.key(3), xyz, feats, mask, control,
                                                   gmask), seed=4)
    logits = np.asarray(head.apply(variables, xyz, feats, mask, control, gmask))
    params, stats = variables["params"], variables["batch_stats"]
    expected = []
    for grasp in control[0]:
        d = ((grasp[:, None].astype(np.float64) - xyz[0][None]) ** 2).sum(-1)
        idx = np.argsort(np.where(mask[0][None], d, np.inf), axis=1, kind="stable")[:, :4]
        # [6, k, 6]
        grouped = np.concatenate([xyz[0][idx] - grasp[:, None], feats[0][idx]], axis=-1)
        pooled = np_shared_mlp(params["SharedMLP_0"], stats["SharedMLP_0"], grouped).max(axis=1)
        expected.append(np_mlp_head(params["MLPHead_0"], stats["MLPHead_0"], pooled.reshape(-1))[0])
    np.testing.assert_allclose(logits[0], expected, rtol=1e-4, atol=1e-5)


def test_affordance_softmax_sums_to_one_over_valid_points():
    xyz, feats, mask = cloud(20, c=3, seed=9, pad=8)
    head = modules.AffordanceHead(16, (0.5,), (4,), ((4,),), (4,))
    variables = jax.jit(head.init)(jax.random.key(6), xyz, feats, mask)
    points, z, zmask = head.apply(variables, xyz, feats, mask)
    assert points.shape == (1, 16, 3) and z.shape == (1, 16)
    # Only 12 valid points: FPS repeats chosen ones, which stay valid; the sum is still 1.
    np.testing.assert_allclose(float(jnp.sum(z)), 1.0, rtol=1e-5)
    assert np.all(np.asarray(z) >= 0)
    np.testing.assert_array_equal(np.asarray(modules.masked_softmax(
        jnp.array([1.0, 5.0, 2.0]), jnp.array([True, False, True])))[1], 0.0)


def test_feature_propagation_gradients():
    xyz, skip, mask = cloud(8, c=2, seed=10)
    coarse, coarse_feats, coarse_mask = cloud(4, c=2, seed=11)
    fp = modules.FeaturePropagation((3,))
    variables = randomize_stats(jax.jit(fp.init)(jax.random.key(7), xyz, coarse, skip,
                                                 coarse_feats, mask, coarse_mask))

    def f(query, values):
        out = fp.apply(variables, query, coarse, skip, values, mask, coarse_mask)
        return jnp.sum(jnp.tanh(out))

    check_grads(f, (jnp.asarray(xyz), jnp.asarray(coarse_feats)), order=1, modes=("rev",),
                atol=5e-2, rtol=5e-2, eps=1e-3)
