"""TaskGrasp lines -> fixed-shape per-(object, task) arrays, and on-device batch sampling.

One training example is an object-task *pair* with all its labelled grasps, so that one encoder pass
of GCNGrasp-v2 scores them all. Everything is padded to fixed shapes (masks mark real entries), so the
jitted train step compiles once:

- `clouds [O, C, 3]`, `cloud_mask [O, C]`: each object's centred cloud, a fixed random subset of at
  most C points (valid points first);
- per pair p: `obj [P]`, `class_node [P]`, `task_node [P]`, `grasps [P, G, 4, 4]`, `grasp_mask`,
  `labels [P, G]`, `rep_point [P, 3]`, `has_rep [P]` (SPEC §5, from the grasp centres of all the
  pair's grasps), `weight [P]` (sampling probability, class-balanced or uniform).

`sample_batch(key, arrays, ...)` draws Bt pairs, B grasp slots per pair and N points per object on
device, then applies the SPEC §4 augmentation.
"""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Sequence
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp import gripper
from jaxgrasp.models import ModelInput
from train.augment import AugmentConfig, augment
from train.losses import representative_point


@flax.struct.dataclass
class PairArrays:
    """Device-resident arrays of one split (shapes in the module docstring)."""

    clouds: jax.Array
    cloud_mask: jax.Array
    obj: jax.Array
    class_node: jax.Array
    task_node: jax.Array
    grasps: jax.Array
    grasp_mask: jax.Array
    labels: jax.Array
    rep_point: jax.Array
    has_rep: jax.Array
    weight: jax.Array

    @property
    def num_pairs(self) -> int:
        return int(self.obj.shape[0])


@dataclasses.dataclass(frozen=True)
class PairIndex:
    """Host-side names of the pairs of a `PairArrays` (same order) and of its grasp slots.

    Attributes:
      objects: object id of each cloud row; pairs: (object id, task) per pair; grasp_ids: [P, G]
        TaskGrasp grasp id per slot (-1 padding); stage2: [P] bool, the pair has Stage-2 labels
        (False for task1 synthetic negatives).
    """

    objects: tuple[str, ...]
    pairs: tuple[tuple[str, str], ...]
    grasp_ids: np.ndarray
    stage2: np.ndarray


def is_synthetic(rec) -> bool:
    return bool(rec.synthetic)


def subsample_cloud(cloud: np.ndarray, size: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A fixed random subset of `size` points (xyz), padded; returns (points [size,3], mask [size])."""
    xyz = np.asarray(cloud, np.float32)[:, :3]
    rng = np.random.default_rng(seed)
    idx = rng.permutation(len(xyz))[:size]
    out = np.zeros((size, 3), np.float32)
    out[: len(idx)] = xyz[idx]
    mask = np.zeros(size, bool)
    mask[: len(idx)] = True
    return out, mask


def build_pairs(
    data,
    records: Sequence[Any],
    graph,
    cloud_points: int,
    *,
    balance_classes: bool = True,
    include_synthetic: bool = True,
    max_grasps: int | None = None,
    seed: int = 0,
    clouds: dict[str, np.ndarray] | None = None,
) -> tuple[PairArrays, PairIndex]:
    """Groups TaskGrasp lines by (object, task) into fixed-shape arrays.

    Args:
      data: a `jaxgrasp.data.TaskGraspData` (`.cloud`, `.grasp_pose`, `.object_class`).
      records: lines of one split (with obj, grasp_id, task, label/positive, synthetic flag).
      graph: `jaxgrasp.graph.KnowledgeGraph`, for the class and task node indices.
      cloud_points: C, points kept per object.
      balance_classes: pair weights 1 / (#pairs of its object class), else uniform.
      include_synthetic: keep pairs made only of task1 synthetic negatives.
      max_grasps: G; default the largest number of grasps of a pair.
      seed: fixes each object's point subset.
      clouds: optional obj -> [M, >=3] cloud overriding `data.cloud(obj)` (partial views).

    Returns:
      (PairArrays on device, PairIndex).

    Raises:
      ValueError: no records, or a task / class that the graph lacks.
    """
    groups: dict[tuple[str, str], list] = collections.OrderedDict()
    synthetic: dict[tuple[str, str], bool] = {}
    for rec in records:
        syn = is_synthetic(rec)
        if syn and not include_synthetic:
            continue
        key = (str(rec.obj), str(rec.task))
        groups.setdefault(key, []).append(rec)
        synthetic[key] = synthetic.get(key, True) and syn
    if not groups:
        raise ValueError("no object-task pairs: the split has no lines")
    pairs = tuple(groups)
    objects = tuple(dict.fromkeys(o for o, _ in pairs))
    obj_row = {o: i for i, o in enumerate(objects)}
    g = max_grasps or max(len(v) for v in groups.values())

    cloud_arr = np.zeros((len(objects), cloud_points, 3), np.float32)
    cloud_mask = np.zeros((len(objects), cloud_points), bool)
    for i, o in enumerate(objects):
        src = clouds[o] if clouds is not None else data.cloud(o)
        cloud_arr[i], cloud_mask[i] = subsample_cloud(src, cloud_points, seed + i)

    n = len(pairs)
    grasps = np.tile(np.eye(4, dtype=np.float32), (n, g, 1, 1))
    gmask = np.zeros((n, g), bool)
    labels = np.zeros((n, g), np.float32)
    gids = np.full((n, g), -1, np.int64)
    class_node = np.zeros(n, np.int32)
    task_node = np.zeros(n, np.int32)
    classes = []
    for p, (o, t) in enumerate(pairs):
        recs = groups[(o, t)][:g]
        cls = data.object_class[o]
        classes.append(cls)
        class_node[p] = _node(graph, cls, "class")
        task_node[p] = _node(graph, t, "task")
        for s, rec in enumerate(recs):
            gid = int(rec.grasp_id)
            grasps[p, s] = data.grasp_pose(o, gid)
            gmask[p, s] = True
            labels[p, s] = float(bool(rec.positive))
            gids[p, s] = gid

    rep, has_rep = jax.vmap(representative_point)(
        gripper.grasp_centres(jnp.asarray(grasps)), jnp.asarray(labels), jnp.asarray(gmask)
    )
    if balance_classes:
        count = collections.Counter(classes)
        weight = np.array([1.0 / count[c] for c in classes], np.float64)
    else:
        weight = np.ones(n, np.float64)
    weight /= weight.sum()

    arrays = PairArrays(
        clouds=jnp.asarray(cloud_arr),
        cloud_mask=jnp.asarray(cloud_mask),
        obj=jnp.asarray([obj_row[o] for o, _ in pairs], jnp.int32),
        class_node=jnp.asarray(class_node),
        task_node=jnp.asarray(task_node),
        grasps=jnp.asarray(grasps),
        grasp_mask=jnp.asarray(gmask),
        labels=jnp.asarray(labels),
        rep_point=rep,
        has_rep=has_rep,
        weight=jnp.asarray(weight, jnp.float32),
    )
    stage2_pairs = getattr(data, "stage2_pairs", None)
    stage2 = np.array([k in stage2_pairs if stage2_pairs is not None else not synthetic[k] for k in pairs], bool)
    return arrays, PairIndex(objects, pairs, gids, stage2)


def _node(graph, name: str, what: str) -> int:
    try:
        return int(graph.index(name))
    except (KeyError, ValueError) as err:
        raise ValueError(f"{what} {name!r} is not a node of the knowledge graph") from err


def _top_k_valid(key, valid: jax.Array, k: int) -> jax.Array:
    """k random indices, valid entries first (in random order), as `top_k` of masked noise."""
    noise = jax.random.uniform(key, valid.shape) + valid.astype(jnp.float32) * 2.0
    return jax.lax.top_k(noise, k)[1]


@flax.struct.dataclass
class Batch:
    """One training batch: the model input plus what the losses need.

    inputs: the model's `ModelInput`; labels [Bt, B]; rep_point [Bt, 3]; has_rep [Bt];
    pair: [Bt] pair indices (to name the batch when a loss is not finite).
    """

    inputs: Any
    labels: jax.Array
    rep_point: jax.Array
    has_rep: jax.Array
    pair: jax.Array


def sample_batch(
    key: jax.Array,
    arrays: PairArrays,
    adjacency: jax.Array,
    *,
    pairs_per_batch: int,
    grasps_per_pair: int,
    num_points: int,
    augment_cfg: AugmentConfig,
) -> Batch:
    """Draws one augmented batch on device (jit-safe; shapes depend only on the static sizes).

    Args:
      key: PRNG key (the loop derives it from (seed, step), so the data order is reproducible).
      arrays: PairArrays of the training split.
      adjacency: [K, K] knowledge-graph adjacency.
      pairs_per_batch, grasps_per_pair, num_points: Bt, B, N.
      augment_cfg: SPEC §4 augmentation.
    """
    k_pair, k_grasp, k_point, k_aug = jax.random.split(key, 4)
    pair = jax.random.choice(k_pair, arrays.num_pairs, (pairs_per_batch,), p=arrays.weight)
    gmask_all = arrays.grasp_mask[pair]
    gidx = jax.vmap(_top_k_valid, in_axes=(0, 0, None))(
        jax.random.split(k_grasp, pairs_per_batch), gmask_all, grasps_per_pair
    )
    take = lambda a: jnp.take_along_axis(a[pair], gidx.reshape(gidx.shape + (1,) * (a.ndim - 2)), axis=1)
    poses = take(arrays.grasps)
    gmask = take(arrays.grasp_mask)
    labels = take(arrays.labels)

    obj = arrays.obj[pair]
    cmask = arrays.cloud_mask[obj]
    pidx = jax.vmap(_top_k_valid, in_axes=(0, 0, None))(
        jax.random.split(k_point, pairs_per_batch), cmask, num_points
    )
    points = jnp.take_along_axis(arrays.clouds[obj], pidx[..., None], axis=1)
    pmask = jnp.take_along_axis(cmask, pidx, axis=1)

    points, poses, rep = jax.vmap(augment, in_axes=(0, 0, 0, 0, None))(
        jax.random.split(k_aug, pairs_per_batch), points, poses, arrays.rep_point[pair], augment_cfg
    )
    inputs = ModelInput(
        points=points,
        point_mask=pmask,
        class_index=arrays.class_node[pair],
        task_index=arrays.task_node[pair],
        grasp_poses=poses,
        grasp_mask=gmask,
        adjacency=adjacency,
    )
    return Batch(inputs, labels, rep, arrays.has_rep[pair], pair)


def eval_inputs(arrays: PairArrays, adjacency: jax.Array, pairs: jax.Array, num_points: int):
    """Un-augmented model input of the given pairs, all grasp slots, the first N stored points.

    Args:
      pairs: [Bt] int pair indices (padding may repeat a pair).
    """
    obj = arrays.obj[pairs]
    return ModelInput(
        points=arrays.clouds[obj, :num_points],
        point_mask=arrays.cloud_mask[obj, :num_points],
        class_index=arrays.class_node[pairs],
        task_index=arrays.task_node[pairs],
        grasp_poses=arrays.grasps[pairs],
        grasp_mask=arrays.grasp_mask[pairs],
        adjacency=adjacency,
    )
