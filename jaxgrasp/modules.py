"""Flax Linen building blocks of GCNGrasp-v1/v2: PointNet++ layers, the GCN stack and the heads.

Every module takes a batch axis `Bt` (one cloud per row) and vmaps the per-cloud point ops over
it. Padded points are marked by a bool mask (True = real point): they are never sampled, never
grouped, never win a max-pool and never enter BatchNorm statistics. Modules are called inside the
models' jitted code, so they use the unchecked kernels of `jaxgrasp.ops` (`<op>_unchecked`);
shapes are validated once at the model entry.

BatchNorm follows PyTorch's defaults (momentum 0.1, i.e. Flax momentum 0.9; epsilon 1e-5).
`train=True` normalises with the (masked) batch statistics and updates the running averages in the
`batch_stats` collection; `train=False` uses the running averages, so outputs are then per-example.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxgrasp import ops

__all__ = [
    "BN_EPSILON",
    "BN_MOMENTUM",
    "GCN",
    "AffordanceHead",
    "ContactGraspHead",
    "FeaturePropagation",
    "GraphConv",
    "MLPHead",
    "SetAbstraction",
    "SharedMLP",
    "contact_query",
    "group_points",
    "masked_max",
    "masked_softmax",
]

BN_MOMENTUM = 0.9
BN_EPSILON = 1e-5


def _batch_norm(name: str | None = None) -> nn.BatchNorm:
    return nn.BatchNorm(momentum=BN_MOMENTUM, epsilon=BN_EPSILON, name=name)


def _broadcast_mask(mask: jax.Array | None, x: jax.Array) -> jax.Array | None:
    """Broadcasts a mask over the leading axes of `x` [..., C] to `x`'s rank."""
    if mask is None:
        return None
    return jnp.broadcast_to(mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)), x.shape)


class SharedMLP(nn.Module):
    """PointNet's shared MLP: per layer a 1x1 conv (Dense without bias), BatchNorm and ReLU.

    Attributes:
      features: output width of each layer.
    """

    features: Sequence[int]

    @nn.compact
    def __call__(self, x: jax.Array, mask: jax.Array | None = None, train: bool = False,
                 regroup=None) -> jax.Array:
        """Applies the layers to the last axis.

        Args:
          x: [..., C] float32.
          mask: optional bool broadcastable to x's leading axes (e.g. [Bt, S] for x [Bt, S, k, C]);
            only True entries enter the BatchNorm statistics in training.
          train: use (and update) batch statistics instead of the running averages.
          regroup: optional function applied right after the first (linear, bias-free) layer. It
            lets a caller run that layer on ungrouped rows and group its outputs instead of its
            inputs, which is exact because the layer is linear (see `ContactGraspHead`).

        Returns:
          [..., features[-1]] float32, >= 0.
        """
        for layer, width in enumerate(self.features):
            x = nn.Dense(width, use_bias=False)(x)
            if layer == 0 and regroup is not None:
                x = regroup(x)
            x = _batch_norm()(x, use_running_average=not train, mask=_broadcast_mask(mask, x))
            x = nn.relu(x)
        return x


class MLPHead(nn.Module):
    """Classifier MLP: hidden layers Dense(no bias) + BN + ReLU + dropout, then Dense to `out`.

    Attributes:
      hidden: widths of the hidden layers.
      out: width of the last (biased, linear) layer.
      dropout: dropout rate after each hidden layer (needs the 'dropout' rng in training).
    """

    hidden: Sequence[int]
    out: int = 1
    dropout: float = 0.0

    @nn.compact
    def __call__(
        self, x: jax.Array, mask: jax.Array | None = None, train: bool = False
    ) -> jax.Array:
        """x: [..., C] -> [..., out]; mask as in `SharedMLP`."""
        for width in self.hidden:
            x = nn.Dense(width, use_bias=False)(x)
            x = _batch_norm()(x, use_running_average=not train, mask=_broadcast_mask(mask, x))
            x = nn.relu(x)
            x = nn.Dropout(self.dropout, deterministic=not train)(x)
        return nn.Dense(self.out)(x)


def group_points(
    xyz: jax.Array,
    features: jax.Array | None,
    centres: jax.Array,
    idx: jax.Array,
    use_xyz: bool = True,
) -> jax.Array:
    """Grouped features `[xyz - centre, features]` (docs/spec.md#2) for one cloud.

    Args:
      xyz: [N, 3]; features: [N, C] or None; centres: [S, 3]; idx: [S, k] int indices into xyz.
      use_xyz: include the relative coordinates (always when `features` is None).

    Returns:
      [S, k, 3 + C] (or [S, k, C] without xyz).
    """
    parts = []
    if use_xyz or features is None:
        parts.append(ops.gather_points_unchecked(xyz, idx) - centres[:, None, :])
    if features is not None:
        parts.append(ops.gather_points_unchecked(features, idx))
    return jnp.concatenate(parts, axis=-1)


def masked_max(x: jax.Array, mask: jax.Array, axis: int) -> jax.Array:
    """Max over `axis` of post-ReLU features x (>= 0) ignoring masked entries.

    Masked entries are replaced by 0, which cannot beat a real entry because ReLU outputs are >= 0;
    an all-masked group gives 0 instead of -inf.
    """
    return jnp.max(jnp.where(_broadcast_mask(mask, x), x, 0.0), axis=axis)


class SetAbstraction(nn.Module):
    """PointNet++ set abstraction: single-scale (one radius), multi-scale (several) or group-all.

    Centres come from farthest point sampling over the valid points; each scale groups the first
    `nsample` points within its radius (ball query), applies its shared MLP to
    `[xyz - centre, features]` and max-pools over the group; scales are concatenated. Ball query
    only returns valid points (missing slots repeat the first hit), so padding never wins the max.
    Group-all (`npoint=None`) groups every valid point around the origin, as the reference does
    (absolute xyz, not relative), and returns one centre at the origin.

    Attributes:
      npoint: number of centres S, or None for group-all.
      radii: one radius per scale (unused for group-all).
      nsamples: one group size per scale (unused for group-all).
      mlps: one shared-MLP width list per scale (group-all: exactly one).
      use_xyz: concatenate relative xyz to the features.
    """

    npoint: int | None
    radii: Sequence[float]
    nsamples: Sequence[int]
    mlps: Sequence[Sequence[int]]
    use_xyz: bool = True

    @nn.compact
    def __call__(self, xyz, features, mask, train: bool = False):
        """Abstracts a batch of clouds.

        Args:
          xyz: [Bt, N, 3] float32.
          features: [Bt, N, C] float32 or None.
          mask: [Bt, N] bool.
          train: BatchNorm mode.

        Returns:
          (new_xyz [Bt, S, 3], new_features [Bt, S, sum of last MLP widths], new_mask [Bt, S]);
          S = 1 for group-all.
        """
        if self.npoint is None:
            parts = [xyz] if self.use_xyz or features is None else []
            grouped = jnp.concatenate(parts + ([] if features is None else [features]), axis=-1)
            h = SharedMLP(self.mlps[0])(grouped, mask, train)
            pooled = masked_max(h, mask, axis=1)[:, None, :]
            return jnp.zeros_like(xyz[:, :1]), pooled, jnp.any(mask, axis=1, keepdims=True)

        centre_idx = jax.vmap(
            lambda p, m: ops.farthest_point_sampling_unchecked(p, self.npoint, m)
        )(xyz, mask)
        new_xyz = ops.batched_gather_unchecked(xyz, centre_idx)
        new_mask = ops.batched_gather_unchecked(mask, centre_idx)
        outputs = []
        for radius, k, widths in zip(self.radii, self.nsamples, self.mlps, strict=True):
            idx = jax.vmap(lambda p, c, m: ops.ball_query_unchecked(p, c, radius, k, m))(
                xyz, new_xyz, mask
            )
            if features is None:
                grouped = jax.vmap(lambda p, c, i: group_points(p, None, c, i))(xyz, new_xyz, idx)
            else:
                grouped = jax.vmap(lambda p, f, c, i: group_points(p, f, c, i, self.use_xyz))(
                    xyz, features, new_xyz, idx
                )
            h = SharedMLP(widths)(grouped, new_mask, train)  # [Bt, S, k, C']
            outputs.append(jnp.max(h, axis=2))
        return new_xyz, jnp.concatenate(outputs, axis=-1), new_mask


class FeaturePropagation(nn.Module):
    """PointNet++ feature propagation: three-NN interpolation from a coarse level, concatenated as
    `[interpolated, skip]`, then a shared MLP. A single coarse point (group-all) is broadcast.

    Attributes:
      mlp: shared-MLP widths.
    """

    mlp: Sequence[int]

    @nn.compact
    def __call__(
        self, xyz, coarse_xyz, skip, coarse_features, mask, coarse_mask, train: bool = False
    ):
        """Propagates coarse features to the fine points.

        Args:
          xyz: [Bt, N, 3] fine points; coarse_xyz: [Bt, S, 3].
          skip: [Bt, N, C1] fine features or None.
          coarse_features: [Bt, S, C2].
          mask: [Bt, N] bool; coarse_mask: [Bt, S] bool.
          train: BatchNorm mode.

        Returns:
          [Bt, N, mlp[-1]] float32.
        """
        if coarse_xyz.shape[1] == 1:
            interpolated = jnp.broadcast_to(
                coarse_features, xyz.shape[:2] + coarse_features.shape[-1:]
            )
        else:
            interpolated = jax.vmap(ops.three_nn_interpolate_unchecked)(
                xyz, coarse_xyz, coarse_features, coarse_mask
            )
        h = interpolated if skip is None else jnp.concatenate([interpolated, skip], axis=-1)
        return SharedMLP(self.mlp)(h, mask, train)


class GraphConv(nn.Module):
    """One graph convolution `A_hat X W + b` over a dense normalised adjacency (Kipf & Welling).

    The bias is added after aggregation (as torch_geometric's GCNConv does), so the layer equals
    `normalized_adjacency(A) @ X @ W + b` exactly.
    """

    features: int

    @nn.compact
    def __call__(self, x: jax.Array, adj_norm: jax.Array) -> jax.Array:
        """x: [..., K, F], adj_norm: [..., K, K] -> [..., K, features]."""
        h = nn.Dense(self.features, use_bias=False)(x)
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        return jnp.einsum("...ij,...jf->...if", adj_norm, h) + bias


class GCN(nn.Module):
    """Stack of graph convolutions with BatchNorm, ReLU and dropout between layers (not after the
    last), as GCNGrasp's GCN.

    Attributes:
      features: width of each layer.
      dropout: dropout rate between layers.
    """

    features: Sequence[int]
    dropout: float = 0.0

    @nn.compact
    def __call__(self, x, adj_norm, graph_mask=None, train: bool = False):
        """Runs the stack on a batch of graphs.

        Args:
          x: [G, K, F] node features.
          adj_norm: [G, K, K] (or [K, K]) normalised adjacency.
          graph_mask: optional [G] bool; only valid graphs enter the BatchNorm statistics.
          train: BatchNorm and dropout mode.

        Returns:
          [G, K, features[-1]] float32.
        """
        for i, width in enumerate(self.features):
            x = GraphConv(width)(x, adj_norm)
            if i + 1 < len(self.features):
                x = _batch_norm()(
                    x, use_running_average=not train, mask=_broadcast_mask(graph_mask, x)
                )
                x = nn.relu(x)
                x = nn.Dropout(self.dropout, deterministic=not train)(x)
        return x


def contact_query(xyz: jax.Array, mask: jax.Array, control: jax.Array, k: int) -> jax.Array:
    """ContactQuery: the k nearest valid points of X' to each control point, for one cloud.

    Args:
      xyz: [N', 3]; mask: [N'] bool; control: [B, 6, 3] control points; k: static int <= N'.

    Returns:
      int32 [B, 6, k] indices into xyz, nearest first (ties: lower index), valid points only.
    """
    idx = ops.knn_unchecked(control.reshape(-1, 3), xyz, k, mask)[1]
    return idx.reshape(control.shape[:-1] + (k,))


class ContactGraspHead(nn.Module):
    """ContactQuery + SA_group + MLP: one logit per grasp from per-point features (GCNGrasp-v2).

    For each of the 6 control points the k nearest points of X' are grouped as
    `[xyz - control point, F]`, passed through a shared MLP and max-pooled; the 6 pooled vectors are
    concatenated (6 * C'') and an MLP maps them to one logit. In eval mode a grasp's logit depends
    only on that grasp; in training BatchNorm couples the (valid) grasps of the batch.

    Attributes:
      k: neighbours per control point.
      mlp: SA_group shared-MLP widths (C'' = mlp[-1]).
      hidden: hidden widths of the logit MLP.
      dropout: dropout of the logit MLP.
    """

    k: int
    mlp: Sequence[int]
    hidden: Sequence[int]
    dropout: float = 0.0

    @nn.compact
    def __call__(self, xyz, features, mask, control, grasp_mask, train: bool = False):
        """Scores grasps.

        Args:
          xyz: [Bt, N', 3]; features: [Bt, N', C']; mask: [Bt, N'] bool.
          control: [Bt, B, 6, 3] control points in the frame of xyz.
          grasp_mask: [Bt, B] bool; masked grasps are excluded from BatchNorm statistics.
          train: BatchNorm / dropout mode.

        Returns:
          logits [Bt, B] float32.
        """
        idx = jax.vmap(lambda p, m, c: contact_query(p, m, c, self.k))(xyz, mask, control)
        bt, b, n = control.shape[0], control.shape[1], xyz.shape[1]
        # The first shared-MLP layer W is linear, so W [x_j - c, F_j] = W [x_j, F_j] - W [c, 0]:
        # it runs once per point of X' and once per control point, not once per (grasp,
        # neighbour) pair, and only the grouped outputs are formed per grasp.
        control_rows = jnp.concatenate(
            [
                control.reshape(bt, 6 * b, 3),
                jnp.zeros((bt, 6 * b, features.shape[-1]), features.dtype),
            ],
            axis=-1,
        )
        rows = jnp.concatenate([jnp.concatenate([xyz, features], axis=-1), control_rows], axis=1)

        def regroup(y):  # [Bt, N' + 6B, W] -> [Bt, B, 6, k, W]
            per_point, per_control = y[:, :n], y[:, n:]
            grouped = ops.batched_gather_unchecked(per_point, idx.reshape(bt, -1)).reshape(
                idx.shape + y.shape[-1:]
            )
            return grouped - per_control.reshape(bt, b, 6, 1, -1)

        h = SharedMLP(self.mlp)(rows, grasp_mask, train, regroup=regroup)  # [Bt, B, 6, k, C'']
        pooled = jnp.max(h, axis=3).reshape(h.shape[:2] + (-1,))  # [Bt, B, 6 C'']
        return MLPHead(self.hidden, 1, self.dropout)(pooled, grasp_mask, train)[..., 0]


def masked_softmax(logits: jax.Array, mask: jax.Array) -> jax.Array:
    """Softmax over the last axis honouring a bool mask: masked entries get exactly 0."""
    logits = jnp.where(mask, logits, -jnp.inf)
    peak = jnp.max(logits, axis=-1, keepdims=True)
    e = jnp.where(mask, jnp.exp(logits - jnp.where(jnp.isfinite(peak), peak, 0.0)), 0.0)
    return e / jnp.maximum(jnp.sum(e, axis=-1, keepdims=True), 1e-30)


class AffordanceHead(nn.Module):
    """Affordance field: one SA layer over (X', F) to N'' points, an MLP to one score per point,
    softmax over the valid N'' points.

    Attributes:
      npoint: N''.
      radii, nsamples, mlps: the SA layer (see `SetAbstraction`).
      hidden: hidden widths of the score MLP.
    """

    npoint: int
    radii: Sequence[float]
    nsamples: Sequence[int]
    mlps: Sequence[Sequence[int]]
    hidden: Sequence[int]

    @nn.compact
    def __call__(self, xyz, features, mask, train: bool = False):
        """xyz [Bt,N',3], features [Bt,N',C'], mask [Bt,N'] -> (points [Bt,N'',3], z [Bt,N''],
        mask [Bt,N'']); z sums to 1 over the valid points of each row."""
        sa = SetAbstraction(self.npoint, self.radii, self.nsamples, self.mlps)
        new_xyz, h, new_mask = sa(xyz, features, mask, train)
        scores = MLPHead(self.hidden, 1)(h, new_mask, train)[..., 0]
        return new_xyz, masked_softmax(scores, new_mask), new_mask
