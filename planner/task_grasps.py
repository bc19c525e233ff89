"""Point cloud to task grasps in one call: propose -> score for the task -> rank (-> next view).

    import planner
    result = planner.grasps_for_task(cloud, "mug", "drink", top=5)     # the shipped models
    result.poses[0], result.task_scores[0]                             # the best task grasp
    result = planner.grasps_for_task(cloud, "mug", "drink", next_view=True)
    result.next_view.position                                          # Affordance-VP's view
    result = planner.grasps_for_task(cloud, "mug", "drink", obstacles=others)   # in clutter

The proposal network (`jaxgrasp.models.propose_grasps`) proposes task-agnostic grasps on the
segmented object's points; GCNGrasp-v2 (`jaxgrasp.models.score_grasps`) scores each for the
(class, task) pair and predicts the affordance field; the grasps come back sorted by task score.
With `next_view=True`, Affordance-VP (`planner.plan`) picks the next camera among candidate views
on the planner's spherical band around the cloud's centroid; the band assumes the cloud's frame
has z up (the table's normal), so a cloud in a camera's frame must be moved first. With
`obstacles` (the scene's other observed points), grasps that would meet them are ruled out and
they occlude the candidate views.
"""

from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

import jax
import numpy as np

from jaxgrasp.data.cloud_files import check_cloud_points
from jaxgrasp.models import load_model, score_grasps
from jaxgrasp.models.proposing import (
    GRIPPER_REACH,
    check_cloud,
    load_proposal_model,
    obstacle_collisions,
    propose_grasps,
)
from jaxgrasp.world import catalog
from planner.candidates import candidate_views
from planner.config import PlannerConfig
from planner.pipeline import plan
from planner.scene import Scene
from planner.target import upsample_affordance

__all__ = ["NextView", "TaskGrasps", "check_obstacles", "grasps_for_task", "obstacle_ruled_out",
           "resolve_class"]

#: Affordance-VP plans on at most this many of the cloud's points (an even stride over them): its
#: cylinder queries grow with the points, and the benchmark's clouds are of this size.
PLAN_POINTS = 2048
#: ... and against at most this many of the scene's other points (an even stride; padded, so one
#: compile however many there are).
PLAN_OBSTACLES = 4096
#: Scene points wider than this (m) are taken for millimetres.
MAX_SCENE_EXTENT = 20.0


class NextView(NamedTuple):
    """Affordance-VP's choice: position [3], rotation [3, 3] (OpenCV camera columns), index into
    candidates [V, 3], and the total loss of every candidate [V]."""

    position: np.ndarray
    rotation: np.ndarray
    index: int
    candidates: np.ndarray
    losses: np.ndarray


class TaskGrasps(NamedTuple):
    """K grasps for the task, best first (in the cloud's frame): by task score, those the observed
    points rule out (proposal score 0) after every other.

    Attributes:
      poses: [K, 4, 4] gripper poses (`jaxgrasp.gripper` convention).
      widths: [K] predicted contact distances (m); execute from the full opening
        (`jaxgrasp.models.proposing.EXECUTION_OPENING`), as the proposals' checks assume.
      task_scores: [K] GCNGrasp-v2's probability that the grasp suits the task.
      proposal_scores: [K] the proposal network's success probability.
      contacts: [K, 3] the +y finger's contact.
      next_view: `NextView`, or None unless asked for.
    """

    poses: np.ndarray
    widths: np.ndarray
    task_scores: np.ndarray
    proposal_scores: np.ndarray
    contacts: np.ndarray
    next_view: NextView | None = None


def resolve_class(name: str, argument: str = "class_name") -> str:
    """The knowledge-graph node of a class: a catalog name ('mug') or its synset ('mug.n.04').

    Raises:
      ValueError naming class_name and listing the known classes.
    """
    if isinstance(name, str):
        if name in catalog.CLASS_BY_NAME:
            return catalog.CLASS_BY_NAME[name].synset
        if name in {c.synset for c in catalog.CLASSES}:
            return name
    raise ValueError(f"{argument}: unknown class {name!r}; expected one of "
                     f"{sorted(catalog.CLASS_BY_NAME)} (or their synsets)")


def check_task(task: str, argument: str = "task") -> str:
    """`task` when the knowledge graph knows it; ValueError naming `argument` otherwise."""
    if not isinstance(task, str) or task not in catalog.TASKS:
        raise ValueError(
            f"{argument}: unknown task {task!r}; expected one of {list(catalog.TASKS)}"
        )
    return task


@functools.cache
def _shipped_models():
    return load_proposal_model(), load_model()


def grasps_for_task(cloud, class_name: str, task: str, *, top: int = 10, count: int = 128,
                    mask=None, obstacles=None, seed: int = 0, table_z: float | None = None,
                    next_view: bool = False, num_views: int = 256,
                    proposal_model=None, grasp_model=None,
                    planner_config: PlannerConfig | None = None) -> TaskGrasps:
    """Task grasps on a segmented object's observed points.

    Args:
      cloud: [P, 3] float points in metres.
      class_name: a catalog class ('mug') or its knowledge-graph node ('mug.n.04').
      task: a task of the knowledge graph ('drink').
      top: grasps returned (at most the proposals the cloud yields).
      count: proposals scored.
      mask: optional [P] bool, True = real point.
      obstacles: optional [M, 3] the scene's other observed points (other objects, clutter), in
        the cloud's frame: a grasp whose open hand meets one, or that would close on one, is
        ruled out (`jaxgrasp.models.proposing.obstacle_collisions`), and with `next_view` they
        occlude Affordance-VP's views (at most `PLAN_OBSTACLES` of them, an even stride).
      seed: the random subsets of the cloud (proposals and scoring).
      table_z: the table's height in the cloud's frame, if known (grasps below it are ruled out).
      next_view: also run Affordance-VP over `num_views` candidate views (z-up frame).
      proposal_model: (model, variables) of a proposal network; default the shipped one.
      grasp_model: (model, variables, graph) of GCNGrasp-v2; default the shipped one.
      planner_config: Affordance-VP's settings (default `PlannerConfig()`).

    Raises:
      ValueError naming the argument: a bad cloud (empty, NaN, millimetres, too sparse), bad
      obstacles (not floating [M, 3], NaN, millimetres), an unknown class or task, `top` < 1.
    """
    if proposal_model is None or grasp_model is None:
        shipped = _shipped_models()
        proposal_model = proposal_model or shipped[0][:2]
        grasp_model = grasp_model or shipped[1][:2] + (shipped[1][3],)
    net, net_variables = proposal_model[:2]
    model, variables, graph = grasp_model[:3]
    node = resolve_class(class_name)
    task = check_task(task)
    if isinstance(top, bool) or not isinstance(top, (int, np.integer)) or top < 1:
        raise ValueError(f"top: expected a positive int, got {top!r}")
    points = check_cloud("cloud", cloud, mask)
    others = check_obstacles(obstacles)
    props = propose_grasps(net, net_variables, points, count=count, key=jax.random.PRNGKey(seed),
                           table_z=table_z)
    keep = np.flatnonzero(np.asarray(props.mask))
    poses = np.asarray(props.poses)[keep]
    centre = points.mean(0)
    shifted = poses.copy()
    shifted[:, :3, 3] -= centre
    scored = score_grasps(
        model, variables, graph, [points - centre], [shifted], node, task, seed=seed
    )[0]
    task_scores = 1 / (1 + np.exp(-np.asarray(scored.logits, np.float64)))
    proposal_scores = np.asarray(props.scores)[keep].copy()
    proposal_scores[obstacle_ruled_out(poses, others)] = 0.0
    # Proposals that the observed points rule out (proposal score 0) come after every other.
    ruled_out = proposal_scores <= 0
    order = np.lexsort((-task_scores, ruled_out))[:top]
    view = None
    if next_view:
        view = _next_view(points, others, scored, centre, num_views,
                          planner_config or PlannerConfig())
    return TaskGrasps(
        poses[order],
        np.asarray(props.widths)[keep][order],
        task_scores[order].astype(np.float32),
        proposal_scores[order],
        np.asarray(props.contacts)[keep][order],
        view,
    )


def check_obstacles(obstacles, argument: str = "obstacles") -> np.ndarray:
    """The scene's other points [M, 3] float32 (M may be 0; None: none), checked as a cloud file's
    points are (`jaxgrasp.data.cloud_files.check_cloud_points`).

    Raises:
      ValueError naming `argument`: not floating [M, 3], NaN or inf, or wider than
      `MAX_SCENE_EXTENT` (a scene in millimetres).
    """
    if obstacles is None or np.shape(obstacles) == (0, 3):
        return np.zeros((0, 3), np.float32)
    return check_cloud_points(obstacles, argument=argument, min_points=1,
                              max_extent=MAX_SCENE_EXTENT)


def obstacle_ruled_out(poses, obstacles) -> np.ndarray:
    """[K] bool: the grasps [K, 4, 4] that the points `obstacles` [M, 3] rule out
    (`obstacle_collisions` on each grasp's points within `GRIPPER_REACH`, padded to a power of
    two so that a few sizes compile)."""
    poses = np.asarray(poses, np.float32).reshape(-1, 4, 4)
    if len(obstacles) == 0 or len(poses) == 0:
        return np.zeros(len(poses), bool)
    from scipy.spatial import cKDTree  # the [world] extra's; `import planner` needs no scipy

    near = cKDTree(obstacles).query_ball_point(poses[:, :3, 3], GRIPPER_REACH)
    counts = np.array([len(n) for n in near])
    size = 1 << (max(1, int(counts.max())) - 1).bit_length()
    row = np.repeat(np.arange(len(poses)), counts)
    col = np.arange(len(row)) - np.repeat(np.cumsum(counts) - counts, counts)
    index = np.fromiter(itertools.chain.from_iterable(near), np.int64, len(row))
    points = np.zeros((len(poses), size, 3), np.float32)
    mask = np.zeros((len(poses), size), bool)
    points[row, col], mask[row, col] = obstacles[index], True
    return np.asarray(_obstacle_collisions(poses, points, mask))


_obstacle_collisions = jax.jit(obstacle_collisions)


def _next_view(points, obstacles, scored, centre, num_views: int,
               config: PlannerConfig) -> NextView:
    if scored.affordance is None:
        raise ValueError("grasp_model: the next view needs GCNGrasp-v2's affordance field "
                         "(a v2 model)")
    points = points[np.linspace(0, len(points) - 1, min(len(points), PLAN_POINTS)).astype(int)]
    affordance = upsample_affordance(points, np.asarray(scored.affordance_points) + centre,
                                     np.asarray(scored.affordance))
    views = np.asarray(candidate_views(num_views, config.view_radius, config.min_elevation_deg,
                                       config.max_elevation_deg)) + centre
    scene = Scene(points, affordance, np.ones(len(points), bool))
    if len(obstacles):
        others = obstacles[np.linspace(0, len(obstacles) - 1,
                                       min(len(obstacles), PLAN_OBSTACLES)).astype(int)]
        padded = np.zeros((PLAN_OBSTACLES, 3), np.float32)
        padded[:len(others)] = others
        scene = scene._replace(obstacles=padded,
                               obstacle_mask=np.arange(PLAN_OBSTACLES) < len(others))
    result = plan(scene, views, config)
    return NextView(
        np.asarray(result.position),
        np.asarray(result.rotation),
        int(result.best_index),
        views,
        np.asarray(result.losses.total),
    )
