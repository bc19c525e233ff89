"""Pieces shared by GCNGrasp-v1 and v2: cloud normalisation, the PointNet++ down path and the
knowledge-graph GCN with the latent shape node."""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxgrasp import modules
from jaxgrasp.graph import normalized_adjacency
from jaxgrasp.models.config import ModelConfig


def normalize_cloud(points: jax.Array, mask: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Centre (mean of the valid points) and scale (1 / max radius) of each cloud.

    Args:
      points: [Bt, N, 3]; mask: [Bt, N] bool.

    Returns:
      (centre [Bt, 3], scale [Bt]); the normalised cloud is `(points - centre) * scale`.
    """
    w = mask[..., None].astype(points.dtype)
    centre = jnp.sum(points * w, axis=1) / jnp.maximum(jnp.sum(w, axis=1), 1.0)
    radius = jnp.linalg.norm(points - centre[:, None], axis=-1)
    max_radius = jnp.max(jnp.where(mask, radius, 0.0), axis=1)
    return centre, 1.0 / jnp.maximum(max_radius, 1e-6)


Level = tuple[jax.Array, jax.Array, jax.Array]  # (xyz [Bt,S,3], features [Bt,S,C], mask [Bt,S])


class PointNetEncoder(nn.Module):
    """PointNet++ down path (`config.sa`) and the embedding MLP (docs/spec.md#4: 1024 -> 512 -> E).

    The embedding reads the last level, which is a group-all layer in every preset.
    """

    config: ModelConfig

    @nn.compact
    def __call__(self, xyz, features, mask, train: bool = False) -> tuple[list[Level], jax.Array]:
        """Encodes normalised clouds.

        Args:
          xyz: [Bt, N, 3]; features: [Bt, N, C] or None; mask: [Bt, N] bool.

        Returns:
          (levels, embedding): one (xyz, features, mask) per SA layer, and [Bt, E] float32.
        """
        levels = []
        for sa in self.config.sa:
            xyz, features, mask = modules.SetAbstraction(sa.npoint, sa.radii, sa.nsamples, sa.mlps)(
                xyz, features, mask, train
            )
            levels.append((xyz, features, mask))
        pooled = jnp.max(jnp.where(mask[..., None], features, 0.0), axis=1)  # [Bt, C], >= 0
        sample_mask = jnp.any(mask, axis=1)
        embedding = modules.MLPHead(self.config.embed_mlp, self.config.embedding_dim)(
            pooled, sample_mask, train)
        return levels, embedding


def latent_adjacency(adjacency: jax.Array, class_index: jax.Array,
                     task_index: jax.Array) -> jax.Array:
    """Appends the latent shape node (index K) linked to each sample's class and task node.

    Args:
      adjacency: [K, K]; class_index, task_index: [G] int.

    Returns:
      [G, K + 1, K + 1] float32 symmetric adjacency.
    """
    k = adjacency.shape[0]
    link = jnp.maximum(jax.nn.one_hot(class_index, k), jax.nn.one_hot(task_index, k))  # [G, K]
    top = jnp.concatenate([jnp.broadcast_to(adjacency, link.shape[:1] + adjacency.shape),
                           link[:, :, None]], 2)
    bottom = jnp.concatenate([link, jnp.zeros_like(link[:, :1])], axis=1)[:, None, :]
    return jnp.concatenate([top, bottom], axis=1)


class KnowledgeGCN(nn.Module):
    """GCN over the knowledge graph plus one latent node per sample carrying the shape embedding.

    Node features are `[node embedding (E), latent flag]`; the latent node gets
    `[shape embedding, 1]` and is linked to the sample's class node and task node. The class link is
    GCNGrasp's; the task link is ours: without it, and with the output read at the latent node, the
    result could not depend on the task, because the graph is otherwise the same for every task.

    Attributes:
      config: sizes (embedding_dim, gcn_layers, gcn_dropout).
      num_nodes: K.
      node_embeddings: optional [K, E] array of frozen vectors (e.g. ConceptNet numberbatch);
        None makes them a learnable param `node_embedding` [K, E].
    """

    config: ModelConfig
    num_nodes: int
    node_embeddings: Any = None

    @nn.compact
    def __call__(self, latent, class_index, task_index, adjacency, graph_mask=None,
                 train: bool = False):
        """Runs the GCN and returns the latent node's output.

        Args:
          latent: [G, E] shape embeddings; class_index, task_index: [G] int.
          adjacency: [K, K] 0/1 graph; graph_mask: optional [G] bool for BatchNorm statistics.

        Returns:
          [G, gcn_layers[-1]] float32.
        """
        e = self.config.embedding_dim
        if self.node_embeddings is None:
            table = self.param("node_embedding", nn.initializers.normal(1.0), (self.num_nodes, e))
        else:
            table = jax.lax.stop_gradient(jnp.asarray(self.node_embeddings, jnp.float32))
            if table.shape != (self.num_nodes, e):
                raise ValueError(f"node_embeddings: expected shape [{self.num_nodes}, {e}], "
                                 f"got {list(table.shape)}")
        g = latent.shape[0]
        nodes = jnp.concatenate([table, jnp.zeros((self.num_nodes, 1))], axis=1)
        shape_node = jnp.concatenate([latent, jnp.ones((g, 1))], axis=1)[:, None, :]
        x = jnp.concatenate([jnp.broadcast_to(nodes, (g,) + nodes.shape), shape_node], axis=1)
        adj = normalized_adjacency(latent_adjacency(adjacency, class_index, task_index))
        out = modules.GCN(self.config.gcn_layers, self.config.gcn_dropout)(x, adj, graph_mask,
                                                                           train)
        return out[:, -1]
