"""Model inputs and outputs (pytrees) and the validation of a `ModelInput` at the public entry."""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp import validation


@flax.struct.dataclass
class ModelInput:
    """One batch of object-task pairs and their candidate grasps.

    Attributes:
      points: [Bt, N, 3] float32, object points in the object frame.
      point_mask: [Bt, N] bool, True = real point.
      class_index: [Bt] int32, knowledge-graph node of the object's class.
      task_index: [Bt] int32, knowledge-graph node of the task.
      grasp_poses: [Bt, B, 4, 4] float32, grasp poses in the frame of `points`.
      grasp_mask: [Bt, B] bool, True = real grasp.
      adjacency: [K, K] float32 symmetric 0/1 graph without self loops (shared by the batch).
    """

    points: jax.Array
    point_mask: jax.Array
    class_index: jax.Array
    task_index: jax.Array
    grasp_poses: jax.Array
    grasp_mask: jax.Array
    adjacency: jax.Array


@flax.struct.dataclass
class ModelOutput:
    """What both models return.

    Attributes:
      logits: [Bt, B] float32 grasp-task logits. Masked grasps get finite logits that carry no
        meaning: callers must ignore them (losses and metrics take `grasp_mask`).
      affordance_points: [Bt, N'', 3] float32 points X'' in the input frame, or None (v1).
      affordance: [Bt, N''] float32 softmax scores z'' (sum 1 over the valid N'' points), or None.
    """

    logits: jax.Array
    affordance_points: jax.Array | None = None
    affordance: jax.Array | None = None


def check_input(batch: ModelInput, num_nodes: int, min_points: int) -> ModelInput:
    """Checks shapes and dtypes (static, at trace time) and values (concrete arrays only).

    Args:
      batch: the input.
      num_nodes: K, the knowledge graph's node count.
      min_points: fewest valid points a cloud needs (the largest farthest-point-sampling count).

    Returns:
      The batch with arrays cast to float32 / int32 / bool.

    Raises:
      ValueError: naming the field, what it got and what was expected.
    """
    if not isinstance(batch, ModelInput):
        raise ValueError(f"batch: expected a ModelInput, got {type(batch).__name__}")
    points = validation.check_array("points", batch.points, (None, None, 3))
    bt, n = points.shape[:2]
    if n < min_points:
        raise ValueError(f"points: expected at least {min_points} points per cloud, got shape "
                         f"{list(points.shape)}")
    point_mask = validation.check_array("point_mask", batch.point_mask, (bt, n), kind="bool")
    class_index = validation.check_array("class_index", batch.class_index, (bt,), kind="int")
    task_index = validation.check_array("task_index", batch.task_index, (bt,), kind="int")
    grasp_poses = validation.check_array("grasp_poses", batch.grasp_poses, (bt, None, 4, 4))
    grasp_mask = validation.check_array("grasp_mask", batch.grasp_mask, (bt, grasp_poses.shape[1]),
                                        kind="bool")
    adjacency = validation.check_array("adjacency", batch.adjacency, (num_nodes, num_nodes))
    validation.check_finite("points", points, point_mask)
    validation.check_finite("grasp_poses", grasp_poses, grasp_mask)
    if validation.is_concrete(point_mask):
        counts = np.asarray(point_mask).sum(axis=1)
        if counts.min() < min_points:
            row = int(counts.argmin())
            raise ValueError(
                f"point_mask: cloud {row} has {int(counts[row])} valid points; "
                f"need at least {min_points}"
            )
    for name, idx in (("class_index", class_index), ("task_index", task_index)):
        if (validation.is_concrete(idx) and idx.size
                and not (0 <= int(idx.min()) and int(idx.max()) < num_nodes)):
            raise ValueError(f"{name}: expected node indices in [0, {num_nodes}), "
                             f"got {np.asarray(idx).tolist()}")
    return ModelInput(points, point_mask, class_index, task_index, grasp_poses, grasp_mask,
                      adjacency)


def dummy_input(num_points: int, num_nodes: int, batch: int = 1, grasps: int = 2,
                seed: int = 0) -> ModelInput:
    """A random valid input (for `model.init`, tests and benchmarks): a unit-scale blob, grasps
    near its surface, a path graph over the K nodes, class node 0 and task node K - 1."""
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(batch, num_points, 3)).astype(np.float32) * 0.05
    poses = np.tile(np.eye(4, dtype=np.float32), (batch, grasps, 1, 1))
    poses[..., :3, 3] = rng.normal(size=(batch, grasps, 3)) * 0.05
    adjacency = np.zeros((num_nodes, num_nodes), np.float32)
    adjacency[np.arange(num_nodes - 1), np.arange(1, num_nodes)] = 1.0
    adjacency = np.maximum(adjacency, adjacency.T)
    return ModelInput(
        points=jnp.asarray(points),
        point_mask=jnp.ones((batch, num_points), bool),
        class_index=jnp.zeros((batch,), jnp.int32),
        task_index=jnp.full((batch,), num_nodes - 1, jnp.int32),
        grasp_poses=jnp.asarray(poses),
        grasp_mask=jnp.ones((batch, grasps), bool),
        adjacency=jnp.asarray(adjacency),
    )
