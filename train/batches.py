"""TaskGrasp lines -> fixed-shape per-(object, task) arrays, and on-device batch sampling.

One training example is an object-task *pair* with all its labelled grasps, so that one encoder
pass of GCNGrasp-v2 scores them all. Everything is padded to fixed shapes (masks mark real
entries), so the jitted train step compiles once:

- `clouds [O, C, 3]`, `cloud_mask [O, C]`: each object's centred cloud, a fixed random subset of at
  most C points (valid points first);
- `views [O, V, C, 3]`, `view_mask [O, V, C]`: V partial views of each object (rendered single
  views, in the frame of its cloud; V = 0 when training on complete shapes only);
- per pair p: `obj [P]`, `class_node [P]`, `task_node [P]`, `grasps [P, G, 4, 4]`, `grasp_mask`,
  `labels [P, G]`, `rep_point [P, 3]`, `has_rep [P]` (docs/spec.md#5, from the grasp centres of all
  the
  pair's grasps), `weight [P]` (sampling probability, class-balanced or uniform).

`sample_batch(key, arrays, ...)` draws Bt pairs, B grasp slots per pair, for each pair its complete
cloud or (with probability `partial_prob`) one of its partial views, N points of it, all on device,
then applies the docs/spec.md#4 augmentation in the model's unit frame (`train.augment`).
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
from jaxgrasp.data.clouds import subsample_and_pad
from jaxgrasp.models import ModelInput
from jaxgrasp.models.encoders import normalize_cloud
from train.augment import AugmentConfig, augment
from train.losses import representative_point


@flax.struct.dataclass
class PairArrays:
    """Device-resident arrays of one split (shapes in the module docstring)."""

    clouds: jax.Array
    cloud_mask: jax.Array
    views: jax.Array
    view_mask: jax.Array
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
    views: dict[str, Sequence[np.ndarray]] | None = None,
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
      views: optional obj -> V partial clouds [M_v, 3] of it (training on partial views); every
        object of the records needs the same number V.

    Returns:
      (PairArrays on device, PairIndex).

    Raises:
      ValueError: no records, or a task / class that the graph lacks.
    """
    groups: dict[tuple[str, str], list] = collections.OrderedDict()
    for rec in records:
        if is_synthetic(rec) and not include_synthetic:
            continue
        groups.setdefault((str(rec.obj), str(rec.task)), []).append(rec)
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
        cloud_arr[i], cloud_mask[i] = subsample_and_pad(src[:, :3], cloud_points, seed + i)

    num_views = max(len(v) for v in views.values()) if views else 0
    view_arr = np.zeros((len(objects), num_views, cloud_points, 3), np.float32)
    view_mask = np.zeros((len(objects), num_views, cloud_points), bool)
    for i, o in enumerate(objects):
        if num_views and len(views.get(o, ())) != num_views:
            raise ValueError(f"views: object {o!r} has {len(views.get(o, ()))} partial views, "
                             f"expected {num_views}")
        for v in range(num_views):
            view_arr[i, v], view_mask[i, v] = subsample_and_pad(
                views[o][v][:, :3], cloud_points, seed + 7919 * (v + 1) + i)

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
        views=jnp.asarray(view_arr),
        view_mask=jnp.asarray(view_mask),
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
    stage2 = np.array([k in data.stage2_pairs for k in pairs], bool)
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
    frame_scale: [Bt] the model's normalisation scale of each input cloud (1 / max radius), for the
    affordance loss in the unit frame; pair: [Bt] pair indices (to name the batch when a loss is not
    finite).
    """

    inputs: Any
    labels: jax.Array
    rep_point: jax.Array
    has_rep: jax.Array
    frame_scale: jax.Array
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
    partial_prob: float = 0.0,
) -> Batch:
    """Draws one augmented batch on device (jit-safe; shapes depend only on the static sizes).

    Args:
      key: PRNG key (the loop derives it from (seed, step), so the data order is reproducible).
      arrays: PairArrays of the training split.
      adjacency: [K, K] knowledge-graph adjacency.
      pairs_per_batch, grasps_per_pair, num_points: Bt, B, N.
      augment_cfg: docs/spec.md#4 augmentation.
      partial_prob: probability that a pair's cloud is one of its partial views instead of the
        complete cloud (ignored when `arrays` holds no views).
    """
    k_pair, k_grasp, k_point, k_aug, k_view = jax.random.split(key, 5)
    pair = jax.random.choice(k_pair, arrays.num_pairs, (pairs_per_batch,), p=arrays.weight)
    gmask_all = arrays.grasp_mask[pair]
    gidx = jax.vmap(_top_k_valid, in_axes=(0, 0, None))(
        jax.random.split(k_grasp, pairs_per_batch), gmask_all, grasps_per_pair
    )
    take = lambda a: jnp.take_along_axis(a[pair], gidx.reshape(gidx.shape + (1,) * (a.ndim - 2)),
                                         axis=1)
    poses = take(arrays.grasps)
    gmask = take(arrays.grasp_mask)
    labels = take(arrays.labels)

    obj = arrays.obj[pair]
    clouds, cmask = _pick_clouds(k_view, arrays, obj, partial_prob)
    pidx = jax.vmap(_top_k_valid, in_axes=(0, 0, None))(
        jax.random.split(k_point, pairs_per_batch), cmask, num_points
    )
    points = jnp.take_along_axis(clouds, pidx[..., None], axis=1)
    pmask = jnp.take_along_axis(cmask, pidx, axis=1)

    points, pmask, poses, rep = jax.vmap(augment, in_axes=(0, 0, 0, 0, 0, None))(
        jax.random.split(k_aug, pairs_per_batch), points, pmask, poses, arrays.rep_point[pair],
        augment_cfg
    )
    frame_scale = normalize_cloud(points, pmask)[1]
    inputs = ModelInput(
        points=points,
        point_mask=pmask,
        class_index=arrays.class_node[pair],
        task_index=arrays.task_node[pair],
        grasp_poses=poses,
        grasp_mask=gmask,
        adjacency=adjacency,
    )
    return Batch(inputs, labels, rep, arrays.has_rep[pair], frame_scale, pair)


def _pick_clouds(key, arrays: PairArrays, obj: jax.Array, partial_prob: float):
    """Each sample's complete cloud, or with probability `partial_prob` one of its object's partial
    views (uniformly): (points [Bt, C, 3], mask [Bt, C])."""
    clouds, cmask = arrays.clouds[obj], arrays.cloud_mask[obj]
    num_views = arrays.views.shape[1]
    if num_views == 0 or partial_prob <= 0:
        return clouds, cmask
    k_use, k_which = jax.random.split(key)
    use = jax.random.uniform(k_use, obj.shape) < partial_prob
    which = jax.random.randint(k_which, obj.shape, 0, num_views)
    views, vmask = arrays.views[obj, which], arrays.view_mask[obj, which]
    return jnp.where(use[:, None, None], views, clouds), jnp.where(use[:, None], vmask, cmask)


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
