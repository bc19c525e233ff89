"""Affordance-VP, the paper's affordance-guided next-best-view planner (docs/spec.md#7), Task-NBV
(ours: the rear side of the seen task part, `planner.task_nbv`), and the voxel information-gain
planners they are compared with (docs/spec.md#10).

`__all__` is the user API. The planners read a `Scene` (points, affordance, mask, obstacles,
obstacle_mask: one observation, as a pytree) and candidate views: `plan(scene, candidates,
config)`, `plan_batch(scenes, candidates, config)`, `view_losses(targets, centroid, views,
config)`, `task_gains(scene, grid, views, config)` (`views` a `Views`: positions, look target,
target box, camera); `jax.vmap(plan, in_axes=(0, None, None))` plans a batch of scenes.

Every other name is used through its module: the cylinder queries (`planner.occlusion`), the
target-region steps (`planner.target`), the settings machinery (`planner.config`:
`COMPILER_OPTIONS`, `sweep_axes`, `traced_fields`), the field-of-view test (`planner.candidates`),
the steps of the voxel gains (`planner.voxels`) and the NumPy reference (`planner.reference`).
Unchecked, traceable kernels are a documented internal API named `<name>_unchecked` beside their
checked `<name>`: `planner.pipeline.plan_unchecked`, `planner.pipeline.plan_batch_unchecked`,
`planner.losses.view_losses_unchecked`, `planner.target.dbscan_unchecked`.
"""

from planner.candidates import candidate_views
from planner.config import PlannerConfig
from planner.losses import ViewLosses, view_losses
from planner.pipeline import PlanResult, plan, plan_batch
from planner.refine import RefineResult, refine
from planner.scene import Scene, Views
from planner.target import dbscan, upsample_affordance
from planner.task_grasps import NextView, TaskGrasps, grasps_for_task
from planner.task_nbv import TaskGains, TaskNBVConfig, task_gains, task_nbv_scores
from planner.voxels import (
    DepthCamera,
    OccupancyGrid,
    ViewGains,
    affordance_weights,
    depth_camera,
    empty_grid,
    integrate_depth,
    view_gains,
)

__all__ = [
    "DepthCamera", "NextView", "OccupancyGrid", "PlanResult", "PlannerConfig", "RefineResult",
    "Scene", "TaskGains", "TaskGrasps", "TaskNBVConfig", "ViewGains", "ViewLosses", "Views",
    "affordance_weights", "candidate_views", "dbscan", "depth_camera", "empty_grid",
    "grasps_for_task", "integrate_depth", "plan", "plan_batch", "refine", "task_gains",
    "task_nbv_scores", "upsample_affordance", "view_gains", "view_losses",
]
