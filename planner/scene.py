"""What the view planners read: a `Scene` (one observation of the object) and the `Views` that
Task-NBV scores, as pytrees (as mctx's `RootFnOutput`).

Per-scene functions take one `Scene` and vmap over a batch of them, config and candidates
shared:

    plans = jax.vmap(planner.plan, in_axes=(0, None, None))(scenes, candidates, config)

`check_scene` is the shape and dtype check of the public entry points (`plan`, `plan_batch`,
`task_gains`), naming the field (`scene.points: expected shape [*, 3], got [5, 2]`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxgrasp import validation


class Scene(NamedTuple):
    """One observation of the object to plan for, in one frame (leading axes [B] for a batch).

    Attributes:
      points: [N, 3] float32, the object cloud X, N >= 1.
      affordance: [N] float32, z >= 0 on X (see `planner.upsample_affordance`).
      mask: [N] bool, True = a real point (padding otherwise).
      obstacles: [M, 3] float32, points of the other objects S (M may be 0), or None: none. The
        cloud's own non-target points occlude too: `plan` scores against O = (X minus C*) and S.
      obstacle_mask: [M] bool, or None: every obstacle is real.
    """

    points: jax.Array
    affordance: jax.Array
    mask: jax.Array
    obstacles: jax.Array | None = None
    obstacle_mask: jax.Array | None = None


class Views(NamedTuple):
    """Candidate depth cameras, all aimed at one target box (what `planner.task_gains` scores).

    Attributes:
      positions: [R, 3] float32, the camera centres.
      target: [3] float32, the point every camera looks at.
      box_lo, box_hi: [3] float32, the target box: each view's rays cover it and only voxels
        inside it count.
      camera: `planner.DepthCamera`, the cameras' intrinsics.
    """

    positions: jax.Array
    target: jax.Array
    box_lo: jax.Array
    box_hi: jax.Array
    camera: Any


def check_scene(scene: Scene, name: str = "scene", batched: bool = False) -> Scene:
    """`scene` with float32 / bool arrays and its obstacles filled in (none: [0, 3]; no mask: all
    valid).

    Args:
      scene: a `Scene`; `batched`: every field has a leading axis [B].
      name: what the messages call it (`scene.points: ...`).

    Raises:
      ValueError: not a `Scene`, a shape or dtype that does not fit, or an empty cloud (N = 0),
        naming the field.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"{name}: expected a planner.Scene(points, affordance, mask, obstacles, "
                         f"obstacle_mask), got {type(scene).__name__}")
    lead = (None,) if batched else ()
    points = validation.check_array(f"{name}.points", scene.points, lead + (None, 3))
    if points.shape[-2] == 0:
        raise ValueError(f"{name}.points: the cloud is empty (N = 0)")
    cloud = points.shape[:-1]
    affordance = validation.check_array(f"{name}.affordance", scene.affordance, cloud)
    mask = validation.check_array(f"{name}.mask", scene.mask, cloud, kind="bool")
    obstacles, obstacle_mask = scene.obstacles, scene.obstacle_mask
    if obstacles is None:
        obstacles = jnp.zeros(points.shape[:-2] + (0, 3), jnp.float32)
        obstacle_mask = jnp.zeros(points.shape[:-2] + (0,), bool)
    obstacles = validation.check_array(f"{name}.obstacles", obstacles,
                                       points.shape[:-2] + (None, 3))
    if obstacle_mask is None:
        obstacle_mask = jnp.ones(obstacles.shape[:-1], bool)
    obstacle_mask = validation.check_array(f"{name}.obstacle_mask", obstacle_mask,
                                           obstacles.shape[:-1], kind="bool")
    return Scene(points, affordance, mask, obstacles, obstacle_mask)
