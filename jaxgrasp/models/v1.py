"""GCNGrasp-v1 (docs/spec.md#4): the classifier-style baseline, one encoder pass per grasp (O(B)).

Per grasp: the object points plus the 7 gripper points, centred on their joint (valid-point)
centroid and scaled by 1 / max radius, with a 4th input channel flagging gripper points; the
PointNet++ MSG encoder gives a shape embedding that joins the knowledge graph as a latent node
(linked to the class node and, as in `KnowledgeGCN`, the task node); the latent node's GCN output
goes through an MLP to one logit.

Grasps are flattened over the batch (G = Bt * B). In eval mode they are encoded `config.v1_chunk`
at a time with `nn.scan`, so memory stays bounded while time grows linearly with B; in training all
grasps go through at once so BatchNorm sees the whole batch (keep training batches small).
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxgrasp import chunking, gripper, modules, ops
from jaxgrasp.models.config import ModelConfig
from jaxgrasp.models.encoders import KnowledgeGCN, PointNetEncoder, normalize_cloud
from jaxgrasp.models.types import ModelInput, ModelOutput, check_input


def grasp_cloud(points, mask, pose):
    """v1's input for one grasp: object [N, 3] + gripper points [7, 3], normalised, with a flag.

    Args:
      points: [N, 3]; mask: [N] bool; pose: [4, 4].

    Returns:
      (xyz [N + 7, 3] normalised, flag [N + 7, 1] (0 object, 1 gripper), mask [N + 7] bool).
    """
    grip = gripper.v1_control_points(pose)
    xyz = jnp.concatenate([points, grip], axis=0)
    full_mask = jnp.concatenate([mask, jnp.ones((grip.shape[0],), bool)])
    flag = jnp.concatenate([jnp.zeros((points.shape[0], 1)), jnp.ones((grip.shape[0], 1))])
    centre, scale = normalize_cloud(xyz[None], full_mask[None])
    return (xyz - centre) * scale[:, None], flag, full_mask


class _GraspChunk(nn.Module):
    """Encoder + GCN + MLP for a chunk of grasps, in `nn.scan`'s (carry, xs) form."""

    config: ModelConfig
    num_nodes: int
    node_embeddings: Any
    train: bool

    @nn.compact
    def __call__(self, carry, xs, scene):
        poses, pair, valid = xs  # [C, 4, 4], [C] int (row of the batch), [C] bool
        points, point_mask, class_index, task_index, adjacency = scene
        pts, pmask = ops.gather_points(points, pair), ops.gather_points(point_mask, pair)
        xyz, flag, mask = jax.vmap(grasp_cloud)(pts, pmask, poses)
        # Invalid grasps get an all-masked cloud: finite garbage that stays out of BatchNorm stats.
        mask = mask & valid[:, None]
        c = self.config
        _, embedding = PointNetEncoder(c)(xyz, flag, mask, self.train)
        knowledge = KnowledgeGCN(c, self.num_nodes, self.node_embeddings)
        h = knowledge(embedding, class_index[pair], task_index[pair], adjacency, valid, self.train)
        logits = modules.MLPHead(c.head_mlp, 1, c.head_dropout)(h, valid, self.train)[:, 0]
        return carry, logits


class GCNGraspV1(nn.Module):
    """The GCNGrasp-v1 baseline behind the same call as GCNGraspV2 (affordance fields None).

    Attributes:
      config: sizes (the encoder, GCN and head fields; the v2 decoder fields are unused).
      num_nodes: K.
      node_embeddings: optional frozen [K, E] node vectors; None = learnable.
    """

    config: ModelConfig
    num_nodes: int
    node_embeddings: Any = None

    @nn.compact
    def __call__(self, batch: ModelInput, train: bool = False) -> ModelOutput:
        """Scores every grasp of every pair; returns `ModelOutput(logits [Bt, B], None, None)`."""
        c = self.config
        batch = check_input(batch, self.num_nodes, c.sa[0].npoint)
        bt, b = batch.grasp_mask.shape
        g = bt * b
        xs = (
            batch.grasp_poses.reshape(g, 4, 4),
            jnp.repeat(jnp.arange(bt, dtype=jnp.int32), b),
            batch.grasp_mask.reshape(g),
        )
        scene = (batch.points, batch.point_mask, batch.class_index, batch.task_index,
                 batch.adjacency)
        chunk = c.v1_chunk
        if train or g <= chunk:
            net = _GraspChunk(c, self.num_nodes, self.node_embeddings, train, name="grasp_net")
            return ModelOutput(net(None, xs, scene)[1].reshape(bt, b))
        (poses, owner, grasp_mask), valid = chunking.to_chunks(xs, chunk)
        # padded slots: identity poses, masked
        xs = (jnp.where(valid[..., None, None], poses, jnp.eye(4, dtype=poses.dtype)), owner,
              grasp_mask)
        scan = nn.scan(
            _GraspChunk,
            variable_broadcast=("params", "batch_stats"),
            split_rngs={"params": False},
            in_axes=(0, nn.broadcast),
        )
        net = scan(c, self.num_nodes, self.node_embeddings, False, name="grasp_net")
        logits = chunking.from_chunks(net(None, xs, scene)[1], g)
        return ModelOutput(logits.reshape(bt, b))
