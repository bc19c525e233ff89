"""View-selection policies behind one signature (as mctx's policies share one):

    choice = POLICIES['affordance_vp'](key, observation, config)    # -> ViewChoice

Every policy picks one of the episode's recorded views that has not been taken yet (except
'initial', which keeps the initial view): the score of each view is in `ViewChoice.scores`
(higher is better; -inf for views already taken) and ties go to the lowest index. `seconds` is the
wall time of the decision (until its arrays are ready), compile included on a first call.

Policies: 'initial' (no new view), 'random', 'top' (the recorded view nearest straight above the
cloud), 'affordance_vp' (`planner.plan`, score -L_nbv), 'entropy_ig' (occupancy-entropy gain,
Isler et al. 2016), 'rear_side_ig' (rear-side voxel gain, as in active_grasp), 'affordance_ig'
(ours: the entropy gain weighted by the affordance field) and 'oracle' (the best recorded view by
its tabulated outcome; an upper bound, not a planner).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

import planner
from planner import voxels
from planner.config import PlannerConfig


@dataclasses.dataclass(frozen=True)
class Observation:
    """What a policy sees after the views taken so far. One frame for every position: the object
    frame (origin at the mean of the initial view's target points, z up).

    Attributes:
      points: [N, 3] float32 observed target cloud; affordance [N] float32 z >= 0; mask [N] bool.
      obstacles: [M, 3] float32 other objects' observed points; obstacle_mask [M] bool.
      view_positions: [R, 3] float32 recorded camera centres; look_target [3] the point they face.
      visited: [R] bool, recorded views already taken; initial: the initial view's index.
      grid: `voxels.OccupancyGrid` integrated from the depth views taken so far.
      box_lo, box_hi: [3] the target box (observed target bounds, padded).
      camera: `voxels.DepthCamera` of the recorded views.
      view_outcomes: [R] float32 outcome of each view (oracle only), or None.
    """

    points: np.ndarray
    affordance: np.ndarray
    mask: np.ndarray
    obstacles: np.ndarray
    obstacle_mask: np.ndarray
    view_positions: np.ndarray
    look_target: np.ndarray
    visited: np.ndarray
    initial: int
    grid: voxels.OccupancyGrid
    box_lo: np.ndarray
    box_hi: np.ndarray
    camera: voxels.DepthCamera
    view_outcomes: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class ViewChoice:
    """A policy's decision.

    Attributes:
      index: [] int, the chosen recorded view.
      position: [3] its camera centre (object frame).
      scores: [R] float32 per-view scores (higher is better, -inf where not eligible).
      seconds: wall time of the decision.
    """

    index: int
    position: np.ndarray
    scores: np.ndarray
    seconds: float


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Settings of the policies.

    Attributes:
      planner: `PlannerConfig` of Affordance-VP.
      affordance_sigma: length scale (m) of the affordance field at voxel centres.
    """

    planner: PlannerConfig = PlannerConfig(target_capacity=256)
    affordance_sigma: float = 0.03


def _pick(obs: Observation, scores, start: float) -> ViewChoice:
    """The best eligible view of `scores` [R] (unvisited; ties: lowest index), timed from `start`."""
    scores = np.where(obs.visited, -np.inf, np.asarray(jax.block_until_ready(scores), np.float32))
    scores = np.where(np.isnan(scores), -np.inf, scores)
    index = int(np.argmax(scores))
    return ViewChoice(index, obs.view_positions[index], scores, time.perf_counter() - start)


def initial_view(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """No new view: the initial one again (n = 1 in the tables)."""
    start = time.perf_counter()
    scores = np.full(len(obs.view_positions), -np.inf, np.float32)
    scores[obs.initial] = 0.0
    return ViewChoice(obs.initial, obs.view_positions[obs.initial], scores,
                      time.perf_counter() - start)


def random_view(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """A uniformly random unvisited view (scores are i.i.d. uniform draws from `key`)."""
    start = time.perf_counter()
    return _pick(obs, jax.random.uniform(key, (len(obs.view_positions),)), start)


def top_view(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """The unvisited view nearest to straight above the cloud's centroid at the views' distance
    (the free-form top pose snapped to the recorded views); score -distance."""
    start = time.perf_counter()
    centroid = obs.points[obs.mask].mean(0)
    radius = np.median(np.linalg.norm(obs.view_positions - obs.look_target, axis=1))
    above = centroid + np.array([0.0, 0.0, radius], np.float32)
    return _pick(obs, -np.linalg.norm(obs.view_positions - above, axis=1), start)


def affordance_vp(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """Affordance-VP: `planner.plan` over the recorded views, score -L_nbv."""
    start = time.perf_counter()
    result = planner.plan(obs.points, obs.affordance, obs.mask, obs.obstacles, obs.obstacle_mask,
                          obs.view_positions, config.planner)
    return _pick(obs, -result.losses.total, start)


def _gains(obs: Observation, weights=None):
    if weights is None:
        weights = np.zeros(obs.grid.log_odds.size, np.float32)
    return voxels.view_gains(obs.grid, obs.view_positions, obs.look_target, obs.box_lo,
                             obs.box_hi, obs.camera, weights)


def entropy_ig(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """Occupancy-entropy information gain (Isler et al. 2016), target box only."""
    start = time.perf_counter()
    return _pick(obs, _gains(obs)[0], start)


def rear_side_ig(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """Rear-side voxel information gain (`voxels.rear_side_gain`)."""
    start = time.perf_counter()
    return _pick(obs, _gains(obs)[2], start)


def affordance_ig(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """Ours: the entropy gain with each voxel weighted by the affordance field at its centre (the
    field says where the task is, the grid what is still unseen there)."""
    start = time.perf_counter()
    weights = voxels.affordance_weights(obs.grid, obs.points, obs.affordance, obs.mask,
                                        config.affordance_sigma)
    return _pick(obs, _gains(obs, weights)[1], start)


def oracle(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """The unvisited view with the best tabulated outcome (needs `obs.view_outcomes`)."""
    start = time.perf_counter()
    if obs.view_outcomes is None:
        raise ValueError("oracle: the observation has no view_outcomes")
    return _pick(obs, obs.view_outcomes, start)


#: Name -> policy, in table order.
POLICIES = {
    "initial": initial_view, "random": random_view, "top": top_view,
    "entropy_ig": entropy_ig, "rear_side_ig": rear_side_ig, "affordance_vp": affordance_vp,
    "affordance_ig": affordance_ig, "oracle": oracle,
}
#: Name -> what the tables print.
TITLES = {
    "initial": "initial view only", "random": "random view", "top": "top view",
    "entropy_ig": "occupancy-entropy IG", "rear_side_ig": "rear-side voxel IG",
    "affordance_vp": "Affordance-VP", "affordance_ig": "affordance-weighted IG (ours)",
    "oracle": "oracle best view",
}
