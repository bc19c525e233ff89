"""Grasp scoring from Python: clouds and grasps in, logits and the affordance field out.

    model, variables, config, graph = load_model()
    scored = score_grasps(model, variables, graph, [cloud], [poses], 'pan.n.01', 'pour')
    scored[0].logits, scored[0].affordance_points, scored[0].affordance   # [G], [N'', 3], [N'']

`score_grasps` takes clouds and grasp sets of any sizes and node names; `score_batch` is the
fixed-shape core under it, for callers that hold a padded `ModelInput` with node indices (the
training and evaluation splits). Both run the model on blocks of `cloud_chunk` clouds x
`grasp_chunk` grasps (padded, with masks), so one compile serves any number of clouds and
grasps. In eval mode a grasp's logit depends on its cloud and itself alone, so how clouds and
grasps are packed into blocks does not change what they score.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import NamedTuple

import jax
import numpy as np

from jaxgrasp import chunking, validation
from jaxgrasp.data.clouds import subsample_and_pad
from jaxgrasp.graph import KnowledgeGraph
from jaxgrasp.models.types import ModelInput, ModelOutput


class GraspScores(NamedTuple):
    """Scores of grasps on clouds (leading axes: none for one cloud of `score_grasps`, [C] from
    `score_batch`).

    Attributes:
      logits: [..., G] float32 grasp-task logits (0 where a grasp is masked out).
      affordance_points: [..., N'', 3] float32 points X'' of the affordance field in the frame of
        the cloud, or None for a model without one (GCNGrasp-v1).
      affordance: [..., N''] float32 field values z'' (softmax over the N'' points), or None.
    """

    logits: np.ndarray
    affordance_points: np.ndarray | None
    affordance: np.ndarray | None


@functools.partial(jax.jit, static_argnums=0)
def _apply(model, variables, batch: ModelInput) -> ModelOutput:
    # Jitted once per model (flax modules compare by their fields) and block shape.
    return model.apply(variables, batch, train=False)


def score_batch(model, variables, batch: ModelInput, *, cloud_chunk: int = 8,
                grasp_chunk: int = 128) -> GraspScores:
    """Scores a padded batch in fixed blocks: the core of `score_grasps`.

    A cloud's grasps are split into blocks of `grasp_chunk`; each (cloud, block) with a valid
    grasp (and each cloud's first block, which carries its affordance field) is one row, and rows
    go `cloud_chunk` at a time through one jitted `model.apply` (the last chunk repeats row 0).
    A cloud with more than `grasp_chunk` grasps is encoded once per block.

    Args:
      model, variables: a GCNGrasp-v2 or -v1 model and its variables (`load_model`).
      batch: `ModelInput` with points [C, N, 3], point_mask [C, N], class_index / task_index [C],
        grasp_poses [C, G, 4, 4], grasp_mask [C, G] (any C >= 1, G >= 0) and the adjacency.
      cloud_chunk, grasp_chunk: the block shape [cloud_chunk, grasp_chunk] of every model call.

    Returns:
      `GraspScores` with logits [C, G], affordance_points [C, N'', 3], affordance [C, N''].
    """
    cloud_chunk = validation.check_positive_int("cloud_chunk", cloud_chunk)
    grasp_chunk = validation.check_positive_int("grasp_chunk", grasp_chunk)
    points = np.asarray(batch.points, np.float32)
    point_mask = np.asarray(batch.point_mask, bool)
    classes, tasks = np.asarray(batch.class_index), np.asarray(batch.task_index)
    c, g = np.shape(batch.grasp_mask)
    if c < 1:
        raise ValueError("batch: expected at least one cloud, got 0")
    poses, grasp_mask = _grasp_blocks(np.asarray(batch.grasp_poses, np.float32),
                                      np.asarray(batch.grasp_mask, bool), grasp_chunk)
    cloud, block = np.nonzero(grasp_mask.any(2) | (np.arange(grasp_mask.shape[1]) == 0))
    rows, _ = chunking.to_chunks(np.arange(len(cloud)), cloud_chunk)
    outputs = []
    for r in np.asarray(rows):
        i, b = cloud[r], block[r]
        out = _apply(model, variables, ModelInput(
            points[i], point_mask[i], classes[i], tasks[i], poses[i, b], grasp_mask[i, b],
            batch.adjacency))
        outputs.append(jax.tree.map(np.asarray, out))
    out = chunking.from_chunks(jax.tree.map(lambda *xs: np.stack(xs), *outputs), len(cloud))
    logits = np.zeros(grasp_mask.shape, np.float32)
    logits[cloud, block] = np.where(grasp_mask[cloud, block], out.logits, 0.0)
    first = block == 0
    field = (None if out.affordance is None else out.affordance_points[first],
             None if out.affordance is None else out.affordance[first])
    return GraspScores(logits.reshape(c, -1)[:, :g], *field)


def _grasp_blocks(poses: np.ndarray, mask: np.ndarray, chunk: int):
    """poses [C, G, 4, 4], mask [C, G] -> [C, blocks, chunk, 4, 4], [C, blocks, chunk]: the grasp
    axis in whole blocks, padded (mask False), at least one block per cloud."""
    c = len(mask)
    if not mask.shape[1]:
        return np.zeros((c, 1, chunk, 4, 4), np.float32), np.zeros((c, 1, chunk), bool)
    # `to_chunks` splits the leading axis: the grasp axis goes first and comes back second.
    (poses, mask), _ = chunking.to_chunks((poses.swapaxes(0, 1), mask.swapaxes(0, 1)), chunk)
    return np.asarray(poses).transpose(2, 0, 1, 3, 4), np.asarray(mask).transpose(2, 0, 1)


def score_grasps(model, variables, graph: KnowledgeGraph, clouds: Sequence, grasps: Sequence,
                 class_name: str | Sequence[str], task: str | Sequence[str], *,
                 seed: int | None = 0, cloud_chunk: int = 8,
                 grasp_chunk: int = 128) -> list[GraspScores]:
    """Scores grasp sets on clouds for (class, task) pairs of the knowledge graph.

    Each cloud is cut to the model's N = `model.config.num_points` points and zero-padded with a
    mask (`jaxgrasp.data.subsample_and_pad`, generator `(seed, c)` for cloud c), its grasps
    padded into blocks (`score_batch`): one compile for any number and size of clouds and sets.

    Args:
      model, variables, graph: as `load_model` returns them.
      clouds: C clouds [P_c, 3] float (P_c >= 1), each in its own frame (the model normalises).
      grasps: C grasp sets [G_c, 4, 4] (G_c >= 0), in the frame of their cloud.
      class_name, task: knowledge-graph node names (a class synset such as 'pan.n.01', a task
        such as 'pour'), one for every cloud or a sequence of C.
      seed: the subsampling seed; None keeps the first N points of each cloud in their order
        (for clouds stored in random order, as the data pipeline stores them).
      cloud_chunk, grasp_chunk: the block shape of every model call (`score_batch`).

    Returns:
      C `GraspScores`: logits [G_c], affordance_points [N'', 3] and affordance [N''] (None for
      GCNGrasp-v1).

    Raises:
      ValueError: mismatched lengths or shapes, an empty cloud, or a name not in the graph.
    """
    if len(clouds) != len(grasps) or not len(clouds):
        raise ValueError(f"clouds, grasps: expected one grasp set per cloud and at least one "
                         f"cloud, got {len(clouds)} clouds and {len(grasps)} grasp sets")
    c, n = len(clouds), model.config.num_points
    points, point_mask = np.zeros((c, n, 3), np.float32), np.zeros((c, n), bool)
    for i, cloud in enumerate(clouds):
        cloud = np.asarray(validation.check_points(f"clouds[{i}]", cloud))
        validation.check_finite(f"clouds[{i}]", cloud)
        if not len(cloud):
            raise ValueError(f"clouds[{i}]: expected at least one point, got shape [0, 3]")
        if seed is None:
            k = min(len(cloud), n)
            points[i, :k], point_mask[i, :k] = cloud[:k], True
        else:
            points[i], point_mask[i] = subsample_and_pad(cloud, n, (seed, i))
    sets = [np.asarray(validation.check_array(f"grasps[{i}]", p, (None, 4, 4)))
            for i, p in enumerate(grasps)]
    for i, p in enumerate(sets):
        validation.check_finite(f"grasps[{i}]", p)
    g = max(len(p) for p in sets)
    poses, grasp_mask = np.zeros((c, g, 4, 4), np.float32), np.zeros((c, g), bool)
    for i, p in enumerate(sets):
        poses[i, :len(p)], grasp_mask[i, :len(p)] = p, True
    batch = ModelInput(points, point_mask, _node_indices(graph, "class_name", class_name, c),
                       _node_indices(graph, "task", task, c), poses, grasp_mask,
                       graph.adjacency())
    out = score_batch(model, variables, batch, cloud_chunk=cloud_chunk, grasp_chunk=grasp_chunk)
    return [GraspScores(out.logits[i, :len(p)],
                        None if out.affordance is None else out.affordance_points[i],
                        None if out.affordance is None else out.affordance[i])
            for i, p in enumerate(sets)]


def _node_indices(graph: KnowledgeGraph, name: str, nodes, count: int) -> np.ndarray:
    """[count] int32 graph rows of one node name or of `count` names."""
    nodes = [nodes] * count if isinstance(nodes, str) else list(nodes)
    if len(nodes) != count:
        raise ValueError(f"{name}: expected one node name or {count}, got {len(nodes)}")
    try:
        return np.array([graph.index(node) for node in nodes], np.int32)
    except KeyError as err:
        raise ValueError(f"{name}: {err.args[0]}") from None
