"""GCNGrasp-v2 (docs/spec.md#5): encode an (object, task) pair once, score any number of grasps.

    h2      = GCN(PN++_down(X), I)            the latent node's output (KnowledgeGCN)
    X', F   = PN++_up(X, h2)                  feature propagation down to N' points of X,
                                              h2 concatenated to the skip features of every level
    logit_b = MLP(SA_group(ContactQuery(g_b, X', k), F))  per grasp, 6 control points
    X'', z''= SA(X', F) -> MLP -> softmax     the affordance field

The cloud is centred on its valid-point mean and scaled by 1 / max radius before the encoder (the
docs/spec.md#5's radii are in that frame); control points are mapped the same way, and `X''` is
mapped back,
so every input and output is in the caller's frame.

Usage (one encoder pass, many grasps):

    enc = model.apply(variables, batch, method=GCNGraspV2.encode)
    logits = model.apply(variables, enc, poses, mask, method=GCNGraspV2.score)   # [Bt, B]
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

from jaxgrasp import chunking, gripper, modules, ops, validation
from jaxgrasp.models.config import ModelConfig
from jaxgrasp.models.encoders import KnowledgeGCN, PointNetEncoder, normalize_cloud
from jaxgrasp.models.types import ModelInput, ModelOutput, check_input


@flax.struct.dataclass
class Encoding:
    """Per-(object, task) result of `GCNGraspV2.encode`; `score` needs only this.

    Attributes:
      xyz: [Bt, N', 3] X' in the normalised frame.
      features: [Bt, N', C'] per-point task-oriented features F.
      mask: [Bt, N'] bool.
      centre: [Bt, 3] and scale: [Bt], the normalisation (`(p - centre) * scale`).
      affordance_points: [Bt, N'', 3] X'' in the input frame.
      affordance: [Bt, N''] z'', softmax over the valid N'' points.
    """

    xyz: jax.Array
    features: jax.Array
    mask: jax.Array
    centre: jax.Array
    scale: jax.Array
    affordance_points: jax.Array
    affordance: jax.Array


class _HeadChunk(nn.Module):
    """`ContactGraspHead` in `nn.scan`'s (carry, xs) form, so chunked and direct calls share
    params."""

    config: ModelConfig
    train: bool

    @nn.compact
    def __call__(self, carry, xs, cloud):
        control, grasp_mask = xs
        c = self.config
        head = modules.ContactGraspHead(c.contact_k, c.contact_mlp, c.head_mlp, c.head_dropout)
        return carry, head(*cloud, control, grasp_mask, self.train)


class GraspScorer(nn.Module):
    """Scores grasps against an encoding; in eval mode it runs `config.score_chunk` grasps at a
    time (`nn.scan`), so memory is bounded at any B. Training scores all grasps in one call so
    that BatchNorm sees the whole (masked) batch."""

    config: ModelConfig

    @nn.compact
    def __call__(self, cloud, control, grasp_mask, train: bool = False):
        """cloud: (xyz [Bt,N',3], features [Bt,N',C'], mask [Bt,N']); control [Bt,B,6,3];
        grasp_mask [Bt,B] -> logits [Bt,B]."""
        b = grasp_mask.shape[1]
        chunk = self.config.score_chunk
        if train or b <= chunk:
            return _HeadChunk(self.config, train, name="head")(None, (control, grasp_mask),
                                                               cloud)[1]
        # Grasp axis first, chunked, then back behind Bt: [n_chunks, Bt, chunk, ...].
        xs, _ = chunking.to_chunks((control.swapaxes(0, 1), grasp_mask.swapaxes(0, 1)), chunk)
        xs = jax.tree.map(lambda x: x.swapaxes(1, 2), xs)
        scan = nn.scan(
            _HeadChunk,
            variable_broadcast=("params", "batch_stats"),
            split_rngs={"params": False},
            in_axes=(0, nn.broadcast),
        )
        _, logits = scan(self.config, False, name="head")(None, xs, cloud)  # [n_chunks, Bt, chunk]
        return chunking.from_chunks(logits.swapaxes(1, 2), b).swapaxes(0, 1)


class GCNGraspV2(nn.Module):
    """The paper's segmentation-style model; cost is flat in the number of grasps B.

    Attributes:
      config: sizes (`paper_config()`, `small_config()`, `tiny_config()`).
      num_nodes: K, knowledge-graph nodes.
      node_embeddings: optional frozen [K, E] node vectors; None = learnable.
    """

    config: ModelConfig
    num_nodes: int
    node_embeddings: Any = None

    def setup(self):
        c = self.config
        self.encoder = PointNetEncoder(c)
        self.knowledge = KnowledgeGCN(c, self.num_nodes, self.node_embeddings)
        self.decoder = [modules.FeaturePropagation(m) for m in c.fp_mlps]
        self.scorer = GraspScorer(c)
        a = c.affordance_sa
        self.affordance_head = modules.AffordanceHead(a.npoint, a.radii, a.nsamples, a.mlps,
                                                      c.affordance_mlp)

    def encode(self, batch: ModelInput, train: bool = False) -> Encoding:
        """Encodes each (object, task) pair once; `batch.grasp_poses` is only shape-checked.

        Returns:
          An `Encoding` (see its fields).
        """
        c = self.config
        batch = check_input(batch, self.num_nodes, max(c.sa[0].npoint, c.dense_points))
        centre, scale = normalize_cloud(batch.points, batch.point_mask)
        xyz = (batch.points - centre[:, None]) * scale[:, None, None]
        mask = batch.point_mask
        levels, embedding = self.encoder(xyz, None, mask, train)
        h2 = self.knowledge(embedding, batch.class_index, batch.task_index, batch.adjacency, None,
                            train)

        dense_idx = jax.vmap(
            lambda p, m: ops.farthest_point_sampling_unchecked(p, c.dense_points, m))(xyz, mask)
        dense = (ops.batched_gather(xyz, dense_idx), None, ops.batched_gather(mask, dense_idx))
        fine_levels = [dense] + levels[:-1]
        coarse_xyz, features, coarse_mask = levels[-1]
        for fp, (fine_xyz, fine_features, fine_mask) in reversed(list(zip(self.decoder,
                                                                          fine_levels))):
            glob = jnp.broadcast_to(h2[:, None, :], fine_xyz.shape[:2] + h2.shape[-1:])
            skip = (glob if fine_features is None
                    else jnp.concatenate([fine_features, glob], axis=-1))
            features = fp(fine_xyz, coarse_xyz, skip, features, fine_mask, coarse_mask, train)
            coarse_xyz, coarse_mask = fine_xyz, fine_mask

        aff_xyz, affordance, _ = self.affordance_head(dense[0], features, dense[2], train)
        aff_points = aff_xyz / scale[:, None, None] + centre[:, None]
        return Encoding(dense[0], features, dense[2], centre, scale, aff_points, affordance)

    def score(self, encoding: Encoding, grasp_poses, grasp_mask=None,
              train: bool = False) -> jax.Array:
        """Logits of any number of grasps against an encoding.

        Args:
          encoding: from `encode`.
          grasp_poses: [Bt, B, 4, 4] float32 in the input frame.
          grasp_mask: optional [Bt, B] bool (default all True); masked grasps get meaningless
            finite logits and stay out of the BatchNorm statistics.
          train: BatchNorm / dropout mode (eval: a grasp's logit depends on that grasp alone).

        Returns:
          [Bt, B] float32 logits.
        """
        bt = encoding.xyz.shape[0]
        grasp_poses = validation.check_array("grasp_poses", grasp_poses, (bt, None, 4, 4))
        b = grasp_poses.shape[1]
        if grasp_mask is None:
            grasp_mask = jnp.ones((bt, b), bool)
        grasp_mask = validation.check_array("grasp_mask", grasp_mask, (bt, b), kind="bool")
        control = gripper.control_points(grasp_poses)  # [Bt, B, 6, 3]
        control = (control - encoding.centre[:, None, None]) * encoding.scale[:, None, None, None]
        cloud = (encoding.xyz, encoding.features, encoding.mask)
        return self.scorer(cloud, control, grasp_mask, train)

    def __call__(self, batch: ModelInput, train: bool = False) -> ModelOutput:
        """Encode and score: the model call contract of docs/DESIGN.md."""
        encoding = self.encode(batch, train)
        logits = self.score(encoding, batch.grasp_poses, batch.grasp_mask, train)
        return ModelOutput(logits, encoding.affordance_points, encoding.affordance)
