"""Task-NBV (ours): the next view that reveals the most of the task region still hidden.

Affordance-VP looks at the target cluster it has already seen. A grasp on the task part needs its
other side too (a grasp network infers the second finger from the surface it sees), and that side
is, after one depth view, unknown space right behind the observed task surface. Task-NBV scores
each candidate view on the occupancy grid of the depth views so far (the one the voxel-IG
baselines build, `planner.voxels`), with the affordance field extrapolated into unknown space:

    A(x)      = max_j z_j exp(-|x - p_j|^2 / (2 sigma^2))    over the observed points p_j of
                highest affordance z_j (z scaled to max 1; `voxels.affordance_weights`), so the
                field decays with the distance from the seen task part into what is not seen;
    rear(v)   = sum of A over the distinct unknown voxels that the rays of view v meet just
                before their first occupied voxel, when that voxel holds an observed target
                point: the rear side of the seen target surface, met from behind (the rear-side
                IG of active_grasp, weighted by the task; a ray stopped by another object counts
                nothing, so the back of an occluder standing near the task part does not pass
                for the task part's);
    unknown(v)= sum over the rays of v and their samples of P_v(x) [x unknown] A(x): unknown
                space near the task part that v sees past what is known to be occupied
                (P_v as SPEC section 10; other objects block it where the grid holds them);
    score(v)  = rear(v) / max_u rear(u) + w_unknown * unknown(v) / max_u unknown(u)

(a term that is 0 for every view adds 0). No elevation term: a high view is as welcome as a low
one when it shows the hidden task side. Both terms come from one ray march per view, vmapped over
views; the weights are traced, so a sweep never recompiles, and `task_gains` returns the terms so
that weight settings are scored by lookup (`planner.bench.sweep`).

    gains = task_gains(grid, view_positions, look_target, box_lo, box_hi, cam, points,
                       affordance, mask, TaskNBVConfig())
    best = task_nbv_scores(gains, TaskNBVConfig()).argmax()
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxgrasp import validation
from jaxgrasp.validation import check_range
from planner import sharding, voxels
from planner.config import COMPILER_OPTIONS

#: Views vmapped together (`voxels.per_view`): Task-NBV's default 16 x 12 rays are a quarter of
#: the information-gain planners' 32 x 24, so four times their `voxels.VIEWS_PER_STEP`.
VIEWS_PER_STEP = 32

__all__ = ["TaskGains", "TaskNBVConfig", "task_gains", "task_nbv_scores", "weighted_scores"]


@dataclasses.dataclass(frozen=True)
class TaskNBVConfig:
    """Task-NBV's settings.

    Attributes:
      w_unknown: weight of the visible-unknown term against the rear-side term (>= 0).
      w_rear: weight of the rear-side term (>= 0; 0 with w_unknown > 0 measures the other alone).
      sigma: length scale (m) of the field's extrapolation into unknown space (> 0).
      support: the high-affordance points that span the field (static).
      rays: (columns, rows) of each candidate camera's ray grid over the target box (static).
      target_surface_only: the rear term counts a ray only when its first occupied voxel holds
        an observed target point (static; False counts the rear of any surface, for ablation).
      view_devices: the number of local devices the candidate views are split over (static,
        >= 1; `planner.sharding.split_views`, the gains bitwise unchanged). On a CPU host
        started with one JAX device per core (`jax.config.update("jax_num_cpu_devices", N)`
        before JAX's first use) `view_devices=N` uses every core, as
        `PlannerConfig.view_devices` does for Affordance-VP.
    """

    w_rear: float = 1.0
    w_unknown: float = 0.0
    sigma: float = 0.03
    support: int = 256
    rays: tuple = (16, 12)
    target_surface_only: bool = True
    view_devices: int = 1

    def __post_init__(self):
        check_range("TaskNBVConfig.w_rear", self.w_rear, 0)
        check_range("TaskNBVConfig.w_unknown", self.w_unknown, 0)
        check_range("TaskNBVConfig.sigma", self.sigma, 0, low_open=True)
        check_range("TaskNBVConfig.support", self.support, 1, integer=True)
        if len(self.rays) != 2:
            raise ValueError(f"TaskNBVConfig.rays: expected (columns, rows), got {self.rays!r}")
        for n in self.rays:
            check_range("TaskNBVConfig.rays", n, 1, integer=True)
        check_range("TaskNBVConfig.view_devices", self.view_devices, 1, integer=True)


class TaskGains(NamedTuple):
    """Task-NBV's terms of R candidate views, each [R] float32 >= 0 (higher is better).

    Attributes:
      rear: affordance-weighted rear-side voxels. unknown: affordance-weighted visible unknown
        space.
    """

    rear: jax.Array
    unknown: jax.Array


def _view_terms(rays: voxels.Rays, log_odds_flat, weight_flat, target_flat=None,
                rear_weight=None):
    """(rear, unknown) of one view's rays (see the module docstring).

    Args:
      rays: the view's `voxels.Rays` [Q, K].
      log_odds_flat: [S^3] the grid's log-odds.
      weight_flat: [S^3] A at the voxel centres (inside the box, 0 outside), or None: then the
        unknown term is 0 and `rear_weight` gives A at the voxels the rear term marks.
      target_flat: [S^3] bool, the voxels that hold an observed target point (None: any occupied
        voxel counts as the surface a ray stops at).
      rear_weight: flat voxel indices [Q] -> A there [Q] (used when `weight_flat` is None).
    """
    tables = (log_odds_flat,) if weight_flat is None else (log_odds_flat, weight_flat)
    log_odds, *weight = voxels.samples(rays, *tables)
    unknown = rays.valid & (log_odds == 0.0)
    first, hit, index = voxels.first_occupied(rays, rays.valid & (log_odds > 0.0))
    q = jnp.arange(log_odds.shape[0])
    counted = hit & unknown[q, jnp.maximum(first - 1, 0)]
    if target_flat is not None:
        counted &= target_flat[rays.index[q, first]]
    key, new = voxels.distinct(index, counted)
    key = jnp.where(new, key, 0)
    if weight_flat is None:
        seen_unknown = jnp.float32(0.0)
        marked = rear_weight(key)
    else:
        p = jnp.where(rays.valid, jax.nn.sigmoid(log_odds), 0.0)
        seen_unknown = jnp.sum(voxels.visibility(p) * unknown * weight[0])
        marked = weight_flat[key]
    return jnp.sum(jnp.where(new, marked, 0.0)), seen_unknown


def target_voxels(grid: voxels.OccupancyGrid, points, mask) -> jax.Array:
    """[S^3] bool: the voxels that hold a valid point of `points` [N, 3] (`mask` [N])."""
    s = grid.log_odds.shape[0]
    ijk = jnp.floor((points - grid.origin) / grid.voxel).astype(jnp.int32)
    inside = mask & jnp.all((ijk >= 0) & (ijk < s), -1)
    flat = (ijk[:, 0] * s + ijk[:, 1]) * s + ijk[:, 2]
    return jnp.zeros(s ** 3, bool).at[jnp.where(inside, flat, 0)].max(inside)


def _terms_of_views(positions, grid, target, box_lo, box_hi, cam, surface, weight, field,
                    rays) -> TaskGains:
    """`TaskGains` of positions [V, 3]; `weight` [S^3] A at every voxel, or None and `field` =
    (kernels, z, sigma, box) to evaluate A where the rear term marks a voxel."""
    log_odds = grid.log_odds.reshape(-1)
    rear_weight = None
    if weight is None:
        kernels, z, sigma, box = field
        centres = voxels.voxel_centres(grid).reshape(-1, 3)

        def rear_weight(index):
            return voxels.field_at(centres[index], kernels, z, sigma) * box[index]

    def one(position):
        return _view_terms(voxels.view_rays(position, target, box_lo, box_hi, grid, cam, rays),
                           log_odds, weight, surface, rear_weight)

    return TaskGains(*voxels.per_view(one, positions, chunk=VIEWS_PER_STEP))


@functools.partial(jax.jit, static_argnames=("rays", "target_surface_only", "support",
                                             "unknown_term", "devices"),
                   compiler_options=COMPILER_OPTIONS)
def _gains(grid, positions, target, box_lo, box_hi, cam, points, affordance, mask, sigma, rays,
           target_surface_only, support, unknown_term, devices) -> TaskGains:
    box = voxels.in_box(grid, box_lo, box_hi)
    surface = target_voxels(grid, points, mask) if target_surface_only else None
    if unknown_term:      # A at every voxel centre: the unknown term needs it along every ray
        weight = voxels.affordance_weights(grid, points, affordance, mask, sigma,
                                           support=support) * box
        field = None
    else:                 # A only where the rear term marks a voxel: one per ray
        weight = None
        field = (*voxels.field_support(points, affordance, mask, support), sigma, box)
    return sharding.split_views(functools.partial(_terms_of_views, rays=rays), positions, grid,
                                target, box_lo, box_hi, cam, surface, weight, field,
                                devices=devices, setting="TaskNBVConfig.view_devices")


def task_gains(grid: voxels.OccupancyGrid, positions, target, box_lo, box_hi,
               cam: voxels.DepthCamera, points, affordance, mask,
               config: TaskNBVConfig = TaskNBVConfig(), unknown_term: bool | None = None
               ) -> TaskGains:
    """Task-NBV's terms of every candidate camera position [R, 3] (one jitted, vmapped call).

    Args:
      grid: the `OccupancyGrid` of the depth views so far; positions [R, 3] camera centres
        looking at `target` [3]; box_lo, box_hi [3] the target box (only voxels inside count).
      cam: the candidate cameras' `DepthCamera`.
      points [N, 3], affordance [N], mask [N] bool: the observed target cloud and its field (as
        `planner.plan` takes them), in the grid's frame.
      config: `TaskNBVConfig` (its sigma, support, rays and target rule are read here).
      unknown_term: compute the unknown term (it needs A at every voxel, the costly part: over
        10x the ray march at 48 views); None: only when `config.w_unknown` > 0. Without it the
        term is 0 and A is evaluated only at the voxels the rear term marks (the same values).

    Raises:
      ValueError: naming `points`, `affordance`, `mask` or `positions` when a shape is wrong, a
        valid entry is NaN or inf, or every point is masked (value checks on eager calls).
    """
    points = validation.check_points("points", points)
    n = points.shape[0]
    affordance = validation.check_array("affordance", affordance, (n,))
    mask = validation.check_mask("mask", mask, n, points_name="points")
    validation.check_finite("points", points, mask)
    validation.check_finite("affordance", affordance, mask)
    positions = validation.check_points("positions", positions)
    validation.check_finite("positions", positions)
    if unknown_term is None:
        unknown_term = config.w_unknown > 0
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return _gains(grid, f32(positions), f32(target), f32(box_lo), f32(box_hi), cam, f32(points),
                  f32(affordance), jnp.asarray(mask, bool), jnp.float32(config.sigma),
                  tuple(int(n) for n in config.rays), bool(config.target_surface_only),
                  int(config.support), bool(unknown_term), int(config.view_devices))


def _scaled(term):
    """term / its max over the last axis (0 where the max is 0)."""
    top = jnp.max(term, axis=-1, keepdims=True)
    return jnp.where(top > 0, term / jnp.where(top > 0, top, 1.0), 0.0)


@jax.jit
def weighted_scores(rear, unknown, w_rear, w_unknown):
    """[..., R] w_rear * rear / max + w_unknown * unknown / max (maxima over the last axis; the
    weights traced scalars, so any setting shares one compile and vmaps over settings)."""
    return w_rear * _scaled(rear) + w_unknown * _scaled(unknown)


def task_nbv_scores(gains: TaskGains, config: TaskNBVConfig = TaskNBVConfig()) -> jax.Array:
    """[..., R] view scores (higher is better) from `TaskGains` of shape [..., R]: each term scaled
    to max 1 over the views, then weighted. Weights are traced: any setting, one compile."""
    return weighted_scores(gains.rear, gains.unknown, jnp.float32(config.w_rear),
                    jnp.float32(config.w_unknown))
