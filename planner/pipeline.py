"""The Affordance-VP pipeline (SPEC 7): cloud + affordance + scene + candidates -> chosen view.

`plan` is one jitted function of arrays and a `PlannerConfig` pytree. It vmaps over scenes
(`plan_batch`) and over settings (`sweep_axes`); the numeric settings are traced, so new weights
never recompile.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp import _checks, chunking
from planner.config import COMPILER_OPTIONS, PlannerConfig, sweep_axes
from planner.losses import ViewLosses, compute_view_losses
from planner.target import high_overflow, target_region
from jaxgrasp.geometry import look_at_rotation


class PlanResult(NamedTuple):
    """Outcome of `plan` (leading batch axes added by `plan_batch`).

    Attributes:
      best_index: int32 [], argmin of L_nbv over the candidates (NaN losses never win); -1 when
        `valid` is False.
      position: [3] the chosen camera centre p* (NaN when `valid` is False).
      rotation: [3, 3] its look-at rotation (columns camera x, y, z; OpenCV).
      losses: `ViewLosses`, each [V].
      target_mask: [N] bool, the target cluster C*.
      high_mask: [N] bool, the high-affordance set H (C* is its largest DBSCAN cluster).
      centroid: [3] c, the mean of the valid points.
      target_overflow: bool [], H had more points than `config.target_capacity` (then DBSCAN saw
        and the losses scored only the first `target_capacity` of them, in index order); always
        False when the capacity is None.
      valid: bool [], the inputs pass `plan`'s value checks (finite valid points, affordances and
        candidates; affordance >= 0 and not all 0; candidates outside the object). The eager
        entry points raise instead; under `jit` this flag is how a bad scene shows.
    """

    best_index: jax.Array
    position: jax.Array
    rotation: jax.Array
    losses: ViewLosses
    target_mask: jax.Array
    high_mask: jax.Array
    centroid: jax.Array
    target_overflow: jax.Array
    valid: jax.Array


class Scene(NamedTuple):
    """The arrays the losses need, derived from a cloud and its target cluster."""

    target_points: jax.Array   # [K, 3]
    target_weights: jax.Array  # [K]
    target_mask: jax.Array     # [K] bool
    obstacles: jax.Array       # [N + M, 3], O = (X \ C*) + S
    obstacle_mask: jax.Array   # [N + M] bool
    centroid: jax.Array        # [3]
    overflow: jax.Array        # bool []


def centroid_of(points: jax.Array, mask: jax.Array) -> jax.Array:
    """[3] mean of the valid points (0 when none)."""
    return (mask.astype(points.dtype) @ points) / jnp.maximum(jnp.sum(mask), 1)


def scene_arrays(points, affordance, mask, scene_points, scene_mask, target, capacity) -> Scene:
    """Targets (compacted to `capacity` slots, or all N) and the fixed-shape obstacle set."""
    if capacity is None or capacity >= points.shape[0]:
        idx = jnp.arange(points.shape[0])
        target_mask = target
        overflow = jnp.bool_(False)
    else:
        idx = jnp.nonzero(target, size=capacity, fill_value=0)[0]
        count = jnp.sum(target)
        target_mask = jnp.arange(capacity) < count
        overflow = count > capacity
    return Scene(
        target_points=points[idx],
        target_weights=affordance[idx],
        target_mask=target_mask,
        obstacles=jnp.concatenate([points, scene_points]),
        obstacle_mask=jnp.concatenate([mask & ~target, scene_mask]),
        centroid=centroid_of(points, mask),
        overflow=overflow,
    )


def plan_unchecked(points, affordance, mask, scene_points, scene_mask, candidates,
          config: PlannerConfig) -> PlanResult:
    """Unchecked, traceable kernel of `plan`."""
    high, target = target_region(points, affordance, mask, config)
    scene = scene_arrays(points, affordance, mask, scene_points, scene_mask, target,
                         config.target_capacity)
    losses = compute_view_losses(candidates, scene.target_points, scene.target_weights,
                                 scene.target_mask, scene.obstacles, scene.obstacle_mask,
                                 scene.centroid, config)
    valid = inputs_valid(points, affordance, mask, scene_points, scene_mask, candidates)
    best = jnp.argmin(jnp.where(jnp.isnan(losses.total), jnp.inf, losses.total))
    best = jnp.where(valid, best, -1).astype(jnp.int32)
    position = jnp.where(valid, candidates[best], jnp.nan)
    overflow = scene.overflow | high_overflow(high, config)
    return PlanResult(best, position, look_at_rotation(position, scene.centroid), losses, target,
                      high, scene.centroid, overflow, valid)


def inputs_valid(points, affordance, mask, scene_points, scene_mask, candidates) -> jax.Array:
    """bool []: the traced counterpart of `check_values` (the same conditions)."""
    finite = (jnp.all(jnp.isfinite(points) | ~mask[:, None])
              & jnp.all(jnp.isfinite(affordance) | ~mask)
              & jnp.all(jnp.isfinite(scene_points) | ~scene_mask[:, None])
              & jnp.all(jnp.isfinite(candidates)))
    z = jnp.where(mask, affordance, 0.0)
    scores = jnp.all(z >= 0) & jnp.any(z > 0)
    c = centroid_of(jnp.where(mask[:, None], points, 0.0), mask)
    radius = jnp.max(jnp.where(mask, jnp.linalg.norm(points - c, axis=-1), 0.0))
    outside = jnp.all(jnp.linalg.norm(candidates - c, axis=-1) > radius)
    return finite & scores & outside & jnp.any(mask)


_plan_jit = jax.jit(plan_unchecked, compiler_options=COMPILER_OPTIONS)


def _check_cloud(points, affordance, mask, scene_points, scene_mask, batched: bool = False):
    """Shape/dtype checks of the cloud and scene arrays; fills in an absent scene."""
    lead = (None,) if batched else ()
    points = _checks.check_array("points", points, lead + (None, 3))
    if points.shape[-2] == 0:
        raise ValueError("points: the cloud is empty (N = 0)")
    affordance = _checks.check_array("affordance", affordance, points.shape[:-1])
    mask = _checks.check_array("mask", mask, points.shape[:-1], kind="bool")
    if scene_points is None:
        scene_points = jnp.zeros(points.shape[:-2] + (0, 3), jnp.float32)
        scene_mask = jnp.zeros(points.shape[:-2] + (0,), bool)
    scene_points = _checks.check_array("scene_points", scene_points, points.shape[:-2] + (None, 3))
    if scene_mask is None:
        scene_mask = jnp.ones(scene_points.shape[:-1], bool)
    scene_mask = _checks.check_array("scene_mask", scene_mask, scene_points.shape[:-1], kind="bool")
    return points, affordance, mask, scene_points, scene_mask


def _check_candidates(candidates, lead=()):
    candidates = _checks.check_array("candidates", candidates, lead + (None, 3))
    if candidates.shape[-2] == 0:
        raise ValueError("candidates: got 0 candidate views (V = 0); need at least 1")
    return candidates


def check_values(points, affordance, mask, scene_points, scene_mask, candidates):
    """Value checks of one scene; each runs only on concrete arrays (skipped under jit/vmap)."""
    _checks.check_mask("mask", mask, points.shape[0])
    _checks.check_finite("points", points, mask)
    _checks.check_finite("affordance", affordance, mask)
    _checks.check_finite("scene_points", scene_points, scene_mask)
    _checks.check_finite("candidates", candidates)
    if _checks.is_concrete(affordance) and _checks.is_concrete(mask):
        z = np.asarray(affordance)[np.asarray(mask)]
        if (z < 0).any():
            raise ValueError(f"affordance: expected scores >= 0, got min {z.min():.3g}")
        if not (z > 0).any():
            raise ValueError("affordance: every valid entry is 0, so there is no target region")
    if all(_checks.is_concrete(a) for a in (points, mask, candidates)):
        x = np.asarray(points, np.float64)[np.asarray(mask)]
        c = x.mean(axis=0)
        radius = np.linalg.norm(x - c, axis=1).max()
        dist = np.linalg.norm(np.asarray(candidates, np.float64) - c, axis=1)
        if (dist <= radius).any():
            i = int(np.argmax(dist <= radius))
            raise ValueError(f"candidates: view {i} is {dist[i]:.3g} m from the centroid, inside "
                             f"the object (radius {radius:.3g} m); candidates are positions in the "
                             "frame of `points` (object frame: add the centroid to offsets)")


def plan(points, affordance, mask, scene_points, scene_mask, candidates,
         config: PlannerConfig = PlannerConfig()) -> PlanResult:
    """Chooses the next best view for one object (SPEC 7), jitted.

    All inputs share one frame; SPEC's object frame (origin at the centroid, z up) is assumed for
    L_elev, which is computed from `p - c`. Fallbacks under `jit`/`vmap` (where the eager checks
    below cannot run): non-finite affordances count as 0, an all-zero affordance makes H every
    valid point and the target weights uniform, and a NaN loss never wins the argmin.

    Args:
      points: [N, 3] float object cloud X.
      affordance: [N] float z >= 0 on X (see `upsample_affordance`).
      mask: [N] bool.
      scene_points: [M, 3] other scene points S (obstacles), or None.
      scene_mask: [M] bool, or None (all valid).
      candidates: [V, 3] camera positions, V >= 1.
      config: `PlannerConfig`.

    Returns:
      `PlanResult`.

    Raises:
      ValueError: bad shapes/dtypes, an empty or all-masked cloud, V = 0; eagerly also NaN/inf
        values, negative or all-zero affordance, candidates inside the object.
    """
    cloud = _check_cloud(points, affordance, mask, scene_points, scene_mask)
    candidates = _check_candidates(candidates)
    check_values(*cloud, candidates)
    return _plan_jit(*cloud, candidates, config)


def plan_scenes(points, affordance, mask, scene_points, scene_mask, candidates, config,
                sweep: tuple[str, ...] = ()) -> PlanResult:
    """Traceable kernel of `plan_batch`: `scene_chunk` scenes at a time (`lax.map` over chunks).

    Chunks are strided (`jaxgrasp.chunking.to_chunks`), so scenes sharded over devices in blocks
    keep every device busy in every chunk. Memory is that of `config.scene_chunk` scenes.
    """
    fn = plan_unchecked
    if sweep:
        fn = jax.vmap(fn, in_axes=(None,) * 6 + (sweep_axes(config, *sweep),))
    shared = candidates.ndim == 2

    def chunk(xs):
        cand = candidates if shared else xs[-1]
        return jax.vmap(fn, in_axes=(0,) * 5 + (None if shared else 0, None))(
            *xs[:5], cand, config)

    xs = (points, affordance, mask, scene_points, scene_mask) + (() if shared else (candidates,))
    return chunking.chunked_map(chunk, xs, config.scene_chunk, strided=True)


_plan_batch_jit = jax.jit(plan_scenes, static_argnames=("sweep",),
                         compiler_options=COMPILER_OPTIONS)


def plan_batch(points, affordance, mask, scene_points, scene_mask, candidates,
               config: PlannerConfig = PlannerConfig(), sweep: tuple[str, ...] = ()) -> PlanResult:
    """`plan` over B scenes and, optionally, K settings in one jitted call.

    Every scene gets `plan`'s value checks (eagerly, naming the scene); under an outer `jit`
    they cannot run and `PlanResult.valid` flags a bad scene instead. Scenes are processed
    `config.scene_chunk` at a time, so memory does not grow with B. Only the computations that
    depend on a swept field are batched over K, so sweeping `w1`/`w2` costs one loss evaluation
    per scene plus K weighted sums and argmins.

    Args:
      points: [B, N, 3]; affordance [B, N]; mask [B, N] bool.
      scene_points: [B, M, 3] or None; scene_mask [B, M] bool or None.
      candidates: [V, 3] shared by all scenes, or [B, V, 3].
      config: `PlannerConfig`; the fields named in `sweep` are [K] arrays.
      sweep: names of the swept config fields, e.g. ('w1', 'w2').

    Returns:
      `PlanResult` with leading axes [B] (or [B, K] when sweeping).

    Raises:
      ValueError: as `plan`, the message starting with the index of the first bad scene.
    """
    cloud = _check_cloud(points, affordance, mask, scene_points, scene_mask, batched=True)
    per_scene = jnp.ndim(candidates) == 3
    candidates = _check_candidates(candidates, (cloud[0].shape[0],) if per_scene else ())
    host = [np.asarray(a) for a in cloud]
    host_candidates = np.asarray(candidates)
    for b in range(cloud[0].shape[0]):
        try:
            check_values(*(a[b] for a in host),
                          host_candidates[b] if per_scene else host_candidates)
        except ValueError as err:
            raise ValueError(f"scene {b}: {err}") from None
    return _plan_batch_jit(*cloud, candidates, config, tuple(sweep))
