"""View-selection policies behind one signature (as mctx's policies share one):

    choice = POLICIES['affordance_vp'].choose(key, observation, config)    # -> ViewChoice

Every policy is a pure function of its inputs that picks one of the episode's recorded views not
taken yet (except those that take no view, which keep the initial one): the score of each view is
in `ViewChoice.scores` (higher is better; -inf for views already taken) and ties between the
best views are broken at random with the policy's key (the recorded views are listed top view
first, so a lowest-index rule would favour it). A `Policy` entry of the registry says what the
harness must know about a policy (its title, whether it reads the tabulated view outcomes,
whether it takes a view), so the harness never asks for a policy by name; the harness also times
each decision.

Policies: 'initial' (no new view), the blind baselines 'random', 'top' (the recorded view nearest
straight above the cloud), 'opposite' (the initial view's ring, opposite azimuth) and 'farthest'
(the direction farthest from every view taken), 'affordance_vp' (`planner.plan`, score -L_nbv),
'entropy_ig' (occupancy-entropy gain, Isler et al. 2016), 'rear_side_ig' (rear-side voxel gain,
as in active_grasp), 'affordance_ig' (ours: the entropy gain weighted by the affordance field),
'task_nbv' (ours: the rear side of the seen task part, `planner.task_nbv`) and 'oracle' (the best
recorded view by its tabulated outcome; an upper bound, not a planner).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import numpy as np

import planner
from planner import voxels
from planner.config import PlannerConfig
from planner.scene import Scene, Views
from planner.task_nbv import TaskNBVConfig, task_gains, task_nbv_scores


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
      view_outcomes: [R] float32 tabulated outcome of each view (for the policies that read it,
        `Policy.needs_view_outcomes`), or None.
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

    @property
    def scene(self) -> Scene:
        """The observed `planner.Scene` (what `planner.plan` and `planner.task_gains` read)."""
        return Scene(self.points, self.affordance, self.mask, self.obstacles, self.obstacle_mask)

    @property
    def views(self) -> Views:
        """The recorded views as `planner.Views` (what `planner.task_gains` scores)."""
        return Views(self.view_positions, self.look_target, self.box_lo, self.box_hi, self.camera)


@dataclasses.dataclass(frozen=True)
class ViewChoice:
    """A policy's decision.

    Attributes:
      index: [] int, the chosen recorded view.
      position: [3] its camera centre (object frame).
      scores: [R] float32 per-view scores (higher is better, -inf where not eligible).
    """

    index: int
    position: np.ndarray
    scores: np.ndarray


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Settings of the policies.

    Attributes:
      planner: `PlannerConfig` of Affordance-VP.
      affordance_sigma: length scale (m) of the affordance field at voxel centres.
      task_nbv: `TaskNBVConfig` of Task-NBV (its `view_devices` splits its views).
      view_devices: the local devices the voxel IG planners split their views over
        (`voxels.view_gains`' `devices`; the gains are bitwise those of one device).
    """

    planner: PlannerConfig = PlannerConfig(target_capacity=256)
    affordance_sigma: float = 0.03
    task_nbv: TaskNBVConfig = TaskNBVConfig()
    view_devices: int = 1


def _pick(key, obs: Observation, scores) -> ViewChoice:
    """The best eligible view of `scores` [R] (unvisited; NaN never wins); ties between the best
    are broken uniformly at random with `key`."""
    scores = np.where(obs.visited, -np.inf, np.asarray(scores, np.float32))
    scores = np.where(np.isnan(scores), -np.inf, scores)
    best = np.flatnonzero(scores == scores.max())
    index = int(best[jax.random.randint(key, (), 0, len(best))]) if len(best) > 1 else int(best[0])
    return ViewChoice(index, obs.view_positions[index], scores)


def initial_view(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """No new view: the initial one again (n = 1 in the tables)."""
    scores = np.full(len(obs.view_positions), -np.inf, np.float32)
    scores[obs.initial] = 0.0
    return ViewChoice(obs.initial, obs.view_positions[obs.initial], scores)


def random_view(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """A uniformly random unvisited view (scores are i.i.d. uniform draws from `key`)."""
    draw, tie = jax.random.split(key)
    return _pick(tie, obs, jax.random.uniform(draw, (len(obs.view_positions),)))


def top_view(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """The unvisited view nearest to straight above the cloud's centroid at the views' distance
    (the free-form top pose snapped to the recorded views); score -distance."""
    centroid = obs.points[obs.mask].mean(0)
    radius = np.median(np.linalg.norm(obs.view_positions - obs.look_target, axis=1))
    above = centroid + np.array([0.0, 0.0, radius], np.float32)
    return _pick(key, obs, -np.linalg.norm(obs.view_positions - above, axis=1))


def affordance_vp(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """Affordance-VP: `planner.plan` over the recorded views, score -L_nbv."""
    result = planner.plan(obs.scene, obs.view_positions, config.planner)
    return _pick(key, obs, -result.losses.total)


def _gains(obs: Observation, config: PolicyConfig, which: str, weights=None):
    """The `voxels.ViewGains` field `which` [R] of the observation's recorded views."""
    if weights is None:
        weights = np.zeros(obs.grid.log_odds.size, np.float32)
    gains = voxels.view_gains(obs.grid, obs.view_positions, obs.look_target, obs.box_lo,
                              obs.box_hi, obs.camera, weights, devices=config.view_devices,
                              which=(which,))
    return getattr(gains, which)


def entropy_ig(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """Occupancy-entropy information gain (Isler et al. 2016), target box only."""
    return _pick(key, obs, _gains(obs, config, "entropy"))


def rear_side_ig(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """Rear-side voxel information gain (`voxels.rear_side_gain`)."""
    return _pick(key, obs, _gains(obs, config, "rear_side"))


def affordance_ig(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """Ours: the entropy gain with each voxel weighted by the affordance field at its centre (the
    field says where the task is, the grid what is still unseen there)."""
    weights = voxels.affordance_weights(obs.grid, obs.points, obs.affordance, obs.mask,
                                        config.affordance_sigma)
    return _pick(key, obs, _gains(obs, config, "weighted_entropy", weights))


def observation_task_gains(obs: Observation, config: PolicyConfig, unknown_term=None):
    """`planner.task_nbv.TaskGains` [R] of the observation's recorded views (`unknown_term` as
    `planner.task_gains` takes it)."""
    return task_gains(obs.scene, obs.grid, obs.views, config.task_nbv, unknown_term)


def task_nbv(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """Ours: the view that shows the most of the seen task part's rear side (and, weighted, of
    the unknown space near it): `planner.task_nbv`."""
    return _pick(key, obs, task_nbv_scores(observation_task_gains(obs, config), config.task_nbv))


#: The blind baselines' angles are rounded to this many decimals (radians), so that views equal by
#: construction (a ring's views from the top) tie exactly and the key, not float rounding, breaks
#: the tie.
TIE_DECIMALS = 6


def _directions(obs: Observation) -> np.ndarray:
    """[R, 3] unit directions from the look target to each recorded camera."""
    d = np.asarray(obs.view_positions, np.float64) - np.asarray(obs.look_target, np.float64)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def opposite_view(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """A blind baseline: the view on the initial view's elevation ring nearest to the opposite
    azimuth (score: minus the azimuth difference to it; the other rings -inf). From the straight
    top view, whose azimuth is undefined, every view of the lowest ring ties (drawn with `key`)."""
    d = _directions(obs)
    elevation = np.arcsin(np.clip(d[:, 2], -1.0, 1.0))
    azimuth = np.arctan2(d[:, 1], d[:, 0])
    start = obs.initial
    if np.hypot(*d[start, :2]) < 1e-6:   # straight above
        ring = np.isclose(elevation, elevation.min(), atol=1e-3)
        return _pick(key, obs, np.where(ring, 0.0, -np.inf))
    ring = np.isclose(elevation, elevation[start], atol=1e-3)
    gap = np.angle(np.exp(1j * (azimuth - azimuth[start] - np.pi)))
    return _pick(key, obs, np.where(ring, -np.round(np.abs(gap), TIE_DECIMALS), -np.inf))


def farthest_view(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """A blind baseline: the view whose direction makes the largest angle with the nearest of the
    views taken so far (score: that angle, radians; with none taken, every view ties)."""
    d = _directions(obs)
    taken = d[np.asarray(obs.visited, bool)]
    if len(taken) == 0:
        return _pick(key, obs, np.zeros(len(d), np.float32))
    angle = np.arccos(np.clip(d @ taken.T, -1.0, 1.0)).min(1)
    return _pick(key, obs, np.round(angle, TIE_DECIMALS))


def oracle(key, obs: Observation, config: PolicyConfig) -> ViewChoice:
    """The unvisited view with the best tabulated outcome (needs `obs.view_outcomes`)."""
    if obs.view_outcomes is None:
        raise ValueError("oracle: the observation has no view_outcomes")
    return _pick(key, obs, obs.view_outcomes)


@dataclasses.dataclass(frozen=True)
class Policy:
    """A registry entry: the policy and what the harness needs to know about it.

    Attributes:
      choose: `choose(key, observation, config) -> ViewChoice`.
      title: what the tables print.
      needs_view_outcomes: it reads `Observation.view_outcomes`, the tabulated outcome of every
        recorded view (known for the first view only: after it, that table would need a render
        per pair of views, so the harness does not ask it again).
      takes_a_view: False for a policy that keeps the initial view (its n = 2 and n = 3 rows are
        the initial view's outcome).
      role: 'planner' (reads the observation to plan), 'baseline' (a blind rule a planner must
        beat: it reads only the view geometry), or 'reference' (the initial view alone, the
        oracle's upper bound).
    """

    choose: Callable[..., ViewChoice]
    title: str
    needs_view_outcomes: bool = False
    takes_a_view: bool = True
    role: str = "planner"


#: Name -> policy, in table order.
POLICIES = {
    "initial": Policy(initial_view, "initial view only", takes_a_view=False, role="reference"),
    "random": Policy(random_view, "random view", role="baseline"),
    "top": Policy(top_view, "top view", role="baseline"),
    "opposite": Policy(opposite_view, "opposite view", role="baseline"),
    "farthest": Policy(farthest_view, "farthest view", role="baseline"),
    "entropy_ig": Policy(entropy_ig, "occupancy-entropy IG"),
    "rear_side_ig": Policy(rear_side_ig, "rear-side voxel IG"),
    "affordance_vp": Policy(affordance_vp, "Affordance-VP"),
    "affordance_ig": Policy(affordance_ig, "affordance-weighted IG (ours)"),
    "task_nbv": Policy(task_nbv, "Task-NBV (ours)"),
    "oracle": Policy(oracle, "oracle best view (redrawn)", needs_view_outcomes=True,
                     role="reference"),
}


def entry(name: str) -> Policy:
    """`POLICIES[name]`; for a policy that a folder of another version names and this registry
    lacks, a stand-in titled by its name that takes a view and cannot be run."""
    if name in POLICIES:
        return POLICIES[name]

    def missing(key, obs, config):
        raise ValueError(f"policy {name!r}: not in this version's registry")

    return Policy(missing, name)


def names_with_role(role: str) -> tuple[str, ...]:
    """The registry's policy names of one `Policy.role`, in table order."""
    return tuple(name for name, p in POLICIES.items() if p.role == role)
