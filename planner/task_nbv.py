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
                (P_v as docs/spec.md#10; other objects block it where the grid holds them);
    score(v)  = rear(v) / max_u rear(u) + w_unknown * unknown(v) / max_u unknown(u)

(a term that is 0 for every view adds 0). No elevation term: a high view is as welcome as a low
one when it shows the hidden task side. Both terms come from one ray march per view, vmapped over
views. `TaskNBVConfig` is a pytree like `PlannerConfig`: its weights and sigma are traced, so new
values never recompile and `jax.vmap` sweeps them (`planner.config.sweep_axes`); `task_gains`
returns the terms so that weight settings are scored by lookup (`planner.bench.sweep`).

    gains = task_gains(Scene(points, affordance, mask), grid,
                       Views(view_positions, look_target, box_lo, box_hi, camera), config)
    best = task_nbv_scores(gains, config).argmax()
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxgrasp import validation
from jaxgrasp.validation import check_range
from planner import sharding, voxels
from planner.config import COMPILER_OPTIONS, check_ranges
from planner.scene import Scene, Views, check_scene

#: Views vmapped together (`voxels.per_view`): Task-NBV's default 16 x 12 rays are a quarter of
#: the information-gain planners' 32 x 24, so four times their `voxels.VIEWS_PER_STEP`.
VIEWS_PER_STEP = 32

#: The weights of the terms: `TaskGains` do not depend on them, so their settings are scored by
#: lookup of the terms (`planner.bench.sweep`).
WEIGHT_FIELDS = ("w_rear", "w_unknown")

__all__ = ["TaskGains", "TaskNBVConfig", "task_gains", "task_nbv_scores", "view_terms"]

# (low, high, low_open) of each traced field: `validation.check_range`'s interval.
_RANGES = {"w_rear": (0.0, None, False), "w_unknown": (0.0, None, False),
           "sigma": (0.0, None, True)}


@struct.dataclass
class TaskNBVConfig:
    """Task-NBV's settings, a pytree: `w_rear`, `w_unknown` and `sigma` are traced (any value,
    one compile; [K] arrays under `jax.vmap` with `planner.config.sweep_axes`), the others static
    (`pytree_node=False`: a new value recompiles).

    Attributes:
      w_rear: weight of the rear-side term (>= 0; 0 with w_unknown > 0 measures the other alone).
      w_unknown: weight of the visible-unknown term against the rear-side term (>= 0).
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
    support: int = struct.field(pytree_node=False, default=256)
    rays: tuple = struct.field(pytree_node=False, default=(16, 12))
    target_surface_only: bool = struct.field(pytree_node=False, default=True)
    view_devices: int = struct.field(pytree_node=False, default=1)

    def __post_init__(self):
        check_ranges(self, _RANGES)
        check_range("TaskNBVConfig.support", self.support, 1, integer=True)
        if len(self.rays) != 2:
            raise ValueError(f"TaskNBVConfig.rays: expected (columns, rows), got {self.rays!r}")
        for n in self.rays:
            check_range("TaskNBVConfig.rays", n, 1, integer=True)
        check_range("TaskNBVConfig.view_devices", self.view_devices, 1, integer=True)
        # Static fields key the compile cache: one hashable spelling of each value.
        object.__setattr__(self, "rays", tuple(int(n) for n in self.rays))
        for name, kind in (("support", int), ("target_surface_only", bool),
                           ("view_devices", int)):
            object.__setattr__(self, name, kind(getattr(self, name)))


class TaskGains(NamedTuple):
    """Task-NBV's terms of R candidate views, each [R] float32 >= 0 (higher is better).

    Attributes:
      rear: affordance-weighted rear-side voxels. unknown: affordance-weighted visible unknown
        space.
    """

    rear: jax.Array
    unknown: jax.Array


def view_terms(rays: voxels.Rays, log_odds_flat, weight_flat, target_flat=None,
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
        return view_terms(voxels.view_rays(position, target, box_lo, box_hi, grid, cam, rays),
                           log_odds, weight, surface, rear_weight)

    return TaskGains(*voxels.per_view(one, positions, chunk=VIEWS_PER_STEP))


@functools.partial(jax.jit, static_argnames=("unknown_term",),
                   compiler_options=COMPILER_OPTIONS)
def _gains(grid, views: Views, points, affordance, mask, config: TaskNBVConfig,
           unknown_term: bool) -> TaskGains:
    box = voxels.in_box(grid, views.box_lo, views.box_hi)
    surface = target_voxels(grid, points, mask) if config.target_surface_only else None
    if unknown_term:      # A at every voxel centre: the unknown term needs it along every ray
        weight = voxels.affordance_weights(grid, points, affordance, mask, config.sigma,
                                           support=config.support) * box
        field = None
    else:                 # A only where the rear term marks a voxel: one per ray
        weight = None
        field = (*voxels.field_support(points, affordance, mask, config.support), config.sigma,
                 box)
    return sharding.split_views(functools.partial(_terms_of_views, rays=config.rays),
                                views.positions, grid, views.target, views.box_lo, views.box_hi,
                                views.camera, surface, weight, field,
                                devices=config.view_devices, setting="TaskNBVConfig.view_devices")


def task_gains(scene: Scene, grid: voxels.OccupancyGrid, views: Views,
               config: TaskNBVConfig = TaskNBVConfig(), unknown_term: bool | None = None
               ) -> TaskGains:
    """Task-NBV's terms of every candidate view (one jitted, vmapped call).

    Args:
      scene: `planner.Scene`, the observed target cloud and its field (as `planner.plan` takes
        it), in the grid's frame: points [N, 3], affordance [N], mask [N] bool. Its obstacles
        are not read: other objects block the rays where the grid holds them.
      grid: the `OccupancyGrid` of the depth views so far.
      views: `planner.Views`, the candidate cameras: positions [R, 3] looking at target [3], the
        target box box_lo, box_hi [3] (only voxels inside count), their `DepthCamera`.
      config: `TaskNBVConfig` (its sigma, support, rays and target rule are read here).
      unknown_term: compute the unknown term (it needs A at every voxel, the costly part: over
        10x the ray march at 48 views); None: only when `config.w_unknown` > 0 (which must then
        be concrete). Without it the term is 0 and A is evaluated only at the voxels the rear
        term marks (the same values).

    Returns:
      `TaskGains`, each [R].

    Raises:
      ValueError: naming the field (`scene.points`, `scene.affordance`, `scene.mask`,
        `views.positions`) when a shape is wrong, a valid entry is NaN or inf, or every point is
        masked (value checks on eager calls).
    """
    scene = check_scene(scene)
    validation.check_mask("scene.mask", scene.mask, scene.points.shape[0],
                          points_name="scene.points")
    validation.check_finite("scene.points", scene.points, scene.mask)
    validation.check_finite("scene.affordance", scene.affordance, scene.mask)
    positions = validation.check_points("views.positions", views.positions)
    validation.check_finite("views.positions", positions)
    if unknown_term is None:
        if not validation.is_concrete(config.w_unknown):
            raise ValueError("unknown_term: pass it when TaskNBVConfig.w_unknown is traced")
        unknown_term = bool(np.any(np.asarray(config.w_unknown) > 0))
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    views = Views(positions, f32(views.target), f32(views.box_lo), f32(views.box_hi),
                  views.camera)
    # float32 settings, however given: a Python float and a NumPy one share a compile.
    return _gains(grid, views, scene.points, scene.affordance, scene.mask,
                  jax.tree.map(f32, config), bool(unknown_term))


def _scaled(term):
    """term / its max over the last axis (0 where the max is 0)."""
    top = jnp.max(term, axis=-1, keepdims=True)
    return jnp.where(top > 0, term / jnp.where(top > 0, top, 1.0), 0.0)


@jax.jit
def task_nbv_scores(gains: TaskGains, config: TaskNBVConfig = TaskNBVConfig()) -> jax.Array:
    """[..., R] view scores (higher is better) from `TaskGains` of shape [..., R]: each term scaled
    to max 1 over the views (the last axis), then weighted. The weights are traced: any setting
    shares one compile, and `jax.vmap` with `planner.config.sweep_axes` scores many."""
    w_rear = jnp.asarray(config.w_rear, jnp.float32)
    w_unknown = jnp.asarray(config.w_unknown, jnp.float32)
    return w_rear * _scaled(gains.rear) + w_unknown * _scaled(gains.unknown)
