"""GCNGrasp-v1/v2: configs, call contract, O(1) decoupling, task dependence, masks, validation."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.models import (
    DEFAULT_MODEL_DIR,
    GCNGraspV1,
    GCNGraspV2,
    ModelConfig,
    SAConfig,
    check_input,
    dummy_input,
    load_model,
    paper_config,
    small_config,
    tiny_config,
)
from jaxgrasp.models.config import MAX_CHUNK, MAX_POINTS, MAX_RADIUS, MAX_WIDTH

K = 5
CONFIG = tiny_config()


@pytest.fixture(scope="module")
def v2():
    model = GCNGraspV2(CONFIG, num_nodes=K)
    variables = jax.jit(model.init)(jax.random.key(0), dummy_input(CONFIG.num_points, K, grasps=2))
    return model, variables


def apply_fn(model):
    return jax.jit(lambda v, b: model.apply(v, b))


@pytest.mark.parametrize("preset", [paper_config, small_config, tiny_config])
def test_config_json_round_trip(preset):
    config = preset()
    assert ModelConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


def _sa(layer: int, **changes):
    """tiny_config's SA layers with layer `layer` changed."""
    sa = list(CONFIG.sa)
    sa[layer] = SAConfig(**{**dataclasses.asdict(sa[layer]), **changes})
    return tuple(sa)


# (changes to tiny_config (128 points, dense_points 64), the message they must give)
BAD_SIZES = [
    (dict(num_points=0), f"model.num_points: expected an integer in [1, {MAX_POINTS}], got 0"),
    (dict(num_points=-128), "model.num_points: expected an integer in [1, 524288], got -128"),
    (dict(num_points=2_000_000_000),
     "model.num_points: expected an integer in [1, 524288], got 2000000000"),
    (dict(num_points=2e9),
     "model.num_points: expected an integer in [1, 524288], got 2000000000.0"),
    (dict(num_points=128.0), "model.num_points: expected an integer in [1, 524288], got 128.0"),
    (dict(num_points=True), "model.num_points: expected an integer in [1, 524288], got True"),
    (dict(num_points=float("nan")),
     "model.num_points: expected an integer in [1, 524288], got nan"),
    (dict(num_points=16), "model.sa[0].npoint: expected an integer in [1, 16], got 32"),
    (dict(sa=_sa(0, npoint=None)),
     "model.sa[0].npoint: expected an integer in [1, 128], got None (group-all)"),
    (dict(sa=_sa(0, npoint=0)), "model.sa[0].npoint: expected an integer in [1, 128], got 0"),
    (dict(sa=_sa(0, radii=(0.3, 0.0))), "model.sa[0].radii[1]: expected a number in (0, 2], got 0"),
    (dict(sa=_sa(0, radii=(0.3, float("nan")))),
     "model.sa[0].radii[1]: expected a number in (0, 2], got nan"),
    (dict(sa=_sa(0, radii=(0.3, MAX_RADIUS + 1))),
     "model.sa[0].radii[1]: expected a number in (0, 2], got 3"),
    (dict(sa=_sa(0, nsamples=(8, 129))),
     "model.sa[0].nsamples[1]: expected an integer in [1, 128], got 129"),
    (dict(sa=_sa(0, nsamples=(8, 8.0))),
     "model.sa[0].nsamples[1]: expected an integer in [1, 128], got 8.0"),
    (dict(sa=_sa(0, nsamples=(8,))),
     "model.sa[0]: radii, nsamples and mlps need one entry per scale"),
    (dict(sa=_sa(0, mlps=((8,), ()))),
     "model.sa[0].mlps[1]: expected at least one layer width, got ()"),
    (dict(sa=_sa(0, mlps=((8,), (8, -16)))),
     "model.sa[0].mlps[1][1]: expected an integer in [1, 16384], got -16"),
    (dict(sa=_sa(1, mlps=((16, MAX_WIDTH + 1),))),
     "model.sa[1].mlps[0][1]: expected an integer in [1, 16384], got 16385"),
    (dict(sa=()), "model.sa: expected a tuple of at least one SAConfig, got ()"),
    (dict(embed_mlp=(16, 0)), "model.embed_mlp[1]: expected an integer in [1, 16384], got 0"),
    (dict(embed_mlp=16), "model.embed_mlp: expected a tuple of layer widths, got 16"),
    (dict(embedding_dim=10**9),
     "model.embedding_dim: expected an integer in [1, 16384], got 1000000000"),
    (dict(gcn_layers=(16, False)),
     "model.gcn_layers[1]: expected an integer in [1, 16384], got False"),
    (dict(gcn_layers=()), "model.gcn_layers: expected at least one layer width, got ()"),
    (dict(gcn_dropout=1.0), "model.gcn_dropout: expected a number in [0, 1), got 1"),
    (dict(head_dropout=-0.1), "model.head_dropout: expected a number in [0, 1), got -0.1"),
    (dict(head_dropout=float("nan")), "model.head_dropout: expected a number in [0, 1), got nan"),
    (dict(dense_points=129), "model.dense_points: expected an integer in [1, 128], got 129"),
    (dict(dense_points=0), "model.dense_points: expected an integer in [1, 128], got 0"),
    (dict(fp_mlps=((16,), (0,))), "model.fp_mlps[1][0]: expected an integer in [1, 16384], got 0"),
    (dict(contact_k=65), "model.contact_k: expected an integer in [1, 64], got 65"),
    (dict(contact_mlp=()), "model.contact_mlp: expected at least one layer width, got ()"),
    (dict(head_mlp=(16.5,)), "model.head_mlp[0]: expected an integer in [1, 16384], got 16.5"),
    (dict(affordance_sa=SAConfig(65, (0.4,), (8,), ((8,),))),
     "model.affordance_sa.npoint: expected an integer in [1, 64], got 65"),
    (dict(affordance_mlp=(-8,)),
     "model.affordance_mlp[0]: expected an integer in [1, 16384], got -8"),
    (dict(score_chunk=0), f"model.score_chunk: expected an integer in [1, {MAX_CHUNK}], got 0"),
    (dict(v1_chunk=MAX_CHUNK + 1), "model.v1_chunk: expected an integer in [1, 65536], got 65537"),
]


@pytest.mark.parametrize("changes, message", BAD_SIZES, ids=[m.split(":")[0] for _, m in BAD_SIZES])
def test_model_sizes_out_of_range_name_the_field(changes, message):
    with pytest.raises(ValueError) as err:
        CONFIG.replace(**changes)
    assert str(err.value).startswith(message)


def test_a_config_json_with_an_absurd_size_is_refused_when_read():
    d = json.loads(json.dumps(CONFIG.to_dict()))
    d["num_points"] = 2e9
    with pytest.raises(ValueError, match=r"model\.num_points: expected an integer in "
                                         r"\[1, 524288\], got 2000000000.0"):
        ModelConfig.from_dict(d)
    d = json.loads(json.dumps(CONFIG.to_dict()))
    d["sa"][0]["nsamples"][0] = 8.5
    with pytest.raises(ValueError, match=r"model\.sa\[0\]\.nsamples\[0\]: expected an integer"):
        ModelConfig.from_dict(d)


def test_a_model_folder_asking_for_an_absurd_size_is_refused_before_building(tmp_path):
    config = json.loads((DEFAULT_MODEL_DIR / "config.json").read_text())
    config["model"]["num_points"] = 2e9
    (tmp_path / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match=r"not a readable model config: model\.num_points: "
                                         r"expected an integer"):
        load_model(tmp_path)


def test_the_largest_sizes_are_accepted():
    """Each bound is inclusive: a config at the limits builds (nothing is allocated)."""
    CONFIG.replace(num_points=MAX_POINTS, embedding_dim=MAX_WIDTH, head_mlp=(MAX_WIDTH,),
                   score_chunk=MAX_CHUNK, v1_chunk=MAX_CHUNK, dense_points=64, contact_k=64)
    CONFIG.replace(sa=_sa(0, radii=(MAX_RADIUS, MAX_RADIUS), nsamples=(128, 128)))


def test_bad_config_and_input_raise():
    with pytest.raises(ValueError, match="fp_mlps"):
        CONFIG.replace(fp_mlps=((4,),))
    batch = dummy_input(CONFIG.num_points, K)
    with pytest.raises(ValueError,
                       match=r"points: expected shape \[\*, \*, 3\], got \[1, 128, 2\]"):
        check_input(batch.replace(points=batch.points[..., :2]), K, 32)
    with pytest.raises(ValueError, match="grasp_mask"):
        check_input(batch.replace(grasp_mask=batch.grasp_mask.astype(jnp.int32)), K, 32)
    with pytest.raises(ValueError, match="adjacency"):
        check_input(batch, K + 1, 32)
    with pytest.raises(ValueError, match="point_mask: cloud 0 has 0 valid"):
        check_input(batch.replace(point_mask=jnp.zeros_like(batch.point_mask)), K, 32)
    with pytest.raises(ValueError, match="task_index"):
        check_input(batch.replace(task_index=jnp.array([K])), K, 32)
    with pytest.raises(ValueError, match="NaN"):
        check_input(batch.replace(points=batch.points.at[0, 3, 0].set(jnp.nan)), K, 32)


def test_v2_outputs_and_training_mode(v2):
    model, variables = v2
    batch = dummy_input(CONFIG.num_points, K, batch=2, grasps=3, seed=1)
    out = apply_fn(model)(variables, batch)
    assert out.logits.shape == (2, 3) and np.isfinite(np.asarray(out.logits)).all()
    n2 = CONFIG.affordance_sa.npoint
    assert out.affordance_points.shape == (2, n2, 3) and out.affordance.shape == (2, n2)
    np.testing.assert_allclose(np.asarray(out.affordance.sum(-1)), 1.0, rtol=1e-5)

    def train_step(v, b, key):
        return model.apply(v, b, train=True, rngs={"dropout": key}, mutable=["batch_stats"])

    out_t, updates = jax.jit(train_step)(variables, batch, jax.random.key(2))
    assert np.isfinite(np.asarray(out_t.logits)).all()
    changed = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), updates["batch_stats"],
                           variables["batch_stats"])
    assert all(jax.tree.leaves(changed))


def test_v2_score_is_decoupled_from_other_grasps(v2):
    """The O(1) decoupling: one encoding, a grasp's logit ignores its companions (eval mode),
    including across the chunked path (B > score_chunk)."""
    model, variables = v2
    batch = dummy_input(CONFIG.num_points, K, batch=1, grasps=9, seed=3)
    enc = jax.jit(lambda v, b: model.apply(v, b, method=GCNGraspV2.encode))(variables, batch)
    score = jax.jit(lambda v, e, p, m: model.apply(v, e, p, m, method=GCNGraspV2.score))
    many = score(variables, enc, batch.grasp_poses, batch.grasp_mask)  # 9 > score_chunk: chunked
    few = score(variables, enc, batch.grasp_poses[:, :2], batch.grasp_mask[:, :2])
    np.testing.assert_allclose(np.asarray(many[:, :2]), np.asarray(few), rtol=1e-5, atol=1e-6)
    assert CONFIG.score_chunk < 9


def test_v2_depends_on_task(v2):
    model, variables = v2
    batch = dummy_input(CONFIG.num_points, K, batch=2, grasps=2, seed=4)
    same_cloud = batch.replace(
        points=jnp.broadcast_to(batch.points[:1], batch.points.shape),
        grasp_poses=jnp.broadcast_to(batch.grasp_poses[:1], batch.grasp_poses.shape),
        task_index=jnp.array([K - 1, K - 2], jnp.int32),
    )
    out = apply_fn(model)(variables, same_cloud)
    assert np.abs(np.asarray(out.logits[0] - out.logits[1])).max() > 1e-4
    assert np.abs(np.asarray(out.affordance[0] - out.affordance[1])).max() > 1e-6


def pad_with_garbage(batch, extra):
    bt, n = batch.point_mask.shape
    garbage = jnp.asarray(np.random.default_rng(5).uniform(-30, 30, (bt, extra, 3)), jnp.float32)
    return batch.replace(
        points=jnp.concatenate([batch.points, garbage], axis=1),
        point_mask=jnp.concatenate([batch.point_mask, jnp.zeros((bt, extra), bool)], axis=1),
    )


def test_v2_padding_points_never_change_outputs(v2):
    model, variables = v2
    batch = dummy_input(CONFIG.num_points, K, batch=1, grasps=3, seed=6)
    # Mask the last 20 real points: they become padding too, mixed with appended garbage.
    batch = batch.replace(point_mask=batch.point_mask.at[:, -20:].set(False))
    reference = apply_fn(model)(variables, batch)
    padded = apply_fn(model)(variables, pad_with_garbage(batch, 24))
    for a, b in zip(jax.tree.leaves(reference), jax.tree.leaves(padded)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)


def test_v1_contract_chunking_and_padding():
    emb = np.random.default_rng(7).normal(size=(K, CONFIG.embedding_dim)).astype(np.float32)
    model = GCNGraspV1(CONFIG, num_nodes=K, node_embeddings=emb)
    batch = dummy_input(CONFIG.num_points, K, batch=1, grasps=5, seed=8)  # 5 > v1_chunk: scanned
    variables = jax.jit(model.init)(jax.random.key(1), batch)
    assert "node_embedding" not in variables["params"]["grasp_net"]["KnowledgeGCN_0"]  # frozen
    out = apply_fn(model)(variables, batch)
    assert out.logits.shape == (1, 5) and out.affordance is None and out.affordance_points is None
    assert np.isfinite(np.asarray(out.logits)).all()
    padded = pad_with_garbage(batch, 8).replace(grasp_poses=batch.grasp_poses[:, :2],
                                                grasp_mask=batch.grasp_mask[:, :2])
    direct = apply_fn(model)(variables, padded)  # 2 grasps: unchunked path, padded cloud
    np.testing.assert_allclose(np.asarray(direct.logits), np.asarray(out.logits[:, :2]),
                               rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("model_cls", [GCNGraspV2, GCNGraspV1])
def test_paper_config_builds_and_its_shapes_flow(model_cls):
    # Traced only (`jax.eval_shape`): the paper preset's 4096-point MSG model is too large to run
    # in the suite; its arithmetic is that of the tiny presets tested above.
    config = paper_config()
    model = model_cls(config, num_nodes=K)
    batch = dummy_input(config.num_points, K, batch=1, grasps=2)
    out = jax.eval_shape(lambda key, b: model.apply(model.init(key, b), b), jax.random.key(0),
                         batch)
    assert out.logits.shape == (1, 2) and out.logits.dtype == np.float32
