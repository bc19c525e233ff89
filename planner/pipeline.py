"""The Affordance-VP pipeline (SPEC 7): cloud + affordance + obstacles + candidates -> chosen view.

`plan` is one jitted function of arrays and a `PlannerConfig` pytree. It vmaps over scenes
(`plan_batch`) and over settings (`planner.config.sweep_axes`); the numeric settings are traced,
so new weights never recompile.

Internal API (documented, not in `planner.__all__`): `plan_unchecked` and `plan_batch_unchecked`
are the traceable kernels of `plan` and `plan_batch`, without checks. `input_failures` states
`plan`'s value conditions once (`INPUT_CONDITIONS`): traced, they make `PlanResult.valid`; on
concrete arrays `check_values` raises the first that fails, naming the argument.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp import chunking, validation
from jaxgrasp.geometry import look_at_rotation
from planner.config import COMPILER_OPTIONS, PlannerConfig, sweep_axes
from planner.losses import ViewLosses, view_losses_unchecked
from planner.target import high_overflow, target_region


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
      valid: bool [], the inputs meet `INPUT_CONDITIONS` (a valid point; finite valid points,
        affordances, obstacles and candidates; affordance >= 0 and not all 0; candidates outside
        the object). The eager entry points raise instead; traced (the kernels
        `plan_unchecked` / `plan_batch_unchecked` under a caller's `jit`) this flag is how a bad
        scene shows.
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


class LossInputs(NamedTuple):
    """The arrays `view_losses` needs, from a cloud, its target cluster and the obstacles.

    Attributes:
      target_points: [K, 3] the target cluster C* (compacted to `target_capacity` slots, or all N).
      target_weights: [K] their affordance.
      target_mask: [K] bool.
      obstacles: [N + M, 3] O = (X minus C*) and the scene's obstacles.
      obstacle_mask: [N + M] bool.
      centroid: [3] c, the mean of the valid points.
      overflow: bool [], C* had more points than the capacity.
    """

    target_points: jax.Array
    target_weights: jax.Array
    target_mask: jax.Array
    obstacles: jax.Array
    obstacle_mask: jax.Array
    centroid: jax.Array
    overflow: jax.Array


def centroid_of(points: jax.Array, mask: jax.Array) -> jax.Array:
    """[3] mean of the valid points (0 when none)."""
    return (mask.astype(points.dtype) @ points) / jnp.maximum(jnp.sum(mask), 1)


def loss_inputs(points, affordance, mask, obstacles, obstacle_mask, target,
                capacity) -> LossInputs:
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
    return LossInputs(
        target_points=points[idx],
        target_weights=affordance[idx],
        target_mask=target_mask,
        obstacles=jnp.concatenate([points, obstacles]),
        obstacle_mask=jnp.concatenate([mask & ~target, obstacle_mask]),
        centroid=centroid_of(points, mask),
        overflow=overflow,
    )


#: `plan`'s value conditions, in the order eager calls check them: (the argument an error
#: names, what is wrong when the condition fails). `input_failures` computes them.
INPUT_CONDITIONS = (
    ("mask", "all entries are masked; need at least 1 valid point"),
    ("points", "contains NaN or inf"),
    ("affordance", "contains NaN or inf"),
    ("obstacles", "contains NaN or inf"),
    ("candidates", "contains NaN or inf"),
    ("affordance", "expected scores >= 0, got a negative one"),
    ("affordance", "every valid entry is 0, so there is no target region"),
    ("candidates", "a view lies inside the object (no farther from the centroid than its "
                   "farthest valid point); candidates are positions in the frame of `points` "
                   "(object frame: add the centroid to offsets)"),
)


def input_failures(points, affordance, mask, obstacles, obstacle_mask,
                   candidates) -> tuple[jax.Array, ...]:
    """Where each of `INPUT_CONDITIONS` fails, traceable.

    Returns:
      one bool array per condition, True where it fails: [] for the whole cloud (mask, all-zero
      affordance), [N] per point, [M] per obstacle, [V] per candidate view.
    """
    z = jnp.where(mask, affordance, 0.0)
    c = centroid_of(jnp.where(mask[:, None], points, 0.0), mask)
    radius = jnp.max(jnp.where(mask, jnp.linalg.norm(points - c, axis=-1), 0.0))
    return (
        ~jnp.any(mask),
        jnp.any(~jnp.isfinite(points), axis=-1) & mask,
        ~jnp.isfinite(affordance) & mask,
        jnp.any(~jnp.isfinite(obstacles), axis=-1) & obstacle_mask,
        jnp.any(~jnp.isfinite(candidates), axis=-1),
        ~(z >= 0),
        ~jnp.any(z > 0),
        ~(jnp.linalg.norm(candidates - c, axis=-1) > radius),
    )


def inputs_valid(points, affordance, mask, obstacles, obstacle_mask, candidates) -> jax.Array:
    """bool []: every one of `INPUT_CONDITIONS` holds (`input_failures` finds nothing)."""
    failures = input_failures(points, affordance, mask, obstacles, obstacle_mask, candidates)
    return ~functools.reduce(jnp.logical_or, [jnp.any(f) for f in failures])


def first_failure(failures) -> str | None:
    """The error message of the first failing condition in concrete `input_failures` output of
    one scene, naming the argument and the first bad index; None when all hold."""
    for (name, problem), bad in zip(INPUT_CONDITIONS, failures):
        bad = np.asarray(bad)
        if bad.any():
            where = f" (first at index {int(np.argmax(bad))})" if bad.ndim else ""
            return f"{name}: {problem}{where}"
    return None


_input_failures_jit = jax.jit(input_failures)
# Shared candidates [V, 3] or one set per scene [B, V, 3].
_batch_failures_jit = {
    shared: jax.jit(jax.vmap(input_failures, in_axes=(0,) * 5 + (None if shared else 0,)))
    for shared in (True, False)}


def check_values(points, affordance, mask, obstacles, obstacle_mask, candidates) -> None:
    """Raises ValueError with the first failing condition of one scene; a no-op on tracers
    (under jit/vmap, where `PlanResult.valid` flags it instead)."""
    arrays = (points, affordance, mask, obstacles, obstacle_mask, candidates)
    if all(validation.is_concrete(a) for a in arrays):
        message = first_failure(_input_failures_jit(*arrays))
        if message is not None:
            raise ValueError(message)


def plan_unchecked(points, affordance, mask, obstacles, obstacle_mask, candidates,
                   config: PlannerConfig) -> PlanResult:
    """`plan` without checks, traceable (same arguments; `obstacles` and `obstacle_mask` given)."""
    high, target = target_region(points, affordance, mask, config)
    inputs = loss_inputs(points, affordance, mask, obstacles, obstacle_mask, target,
                         config.target_capacity)
    losses = view_losses_unchecked(candidates, inputs.target_points, inputs.target_weights,
                                   inputs.target_mask, inputs.obstacles, inputs.obstacle_mask,
                                   inputs.centroid, config)
    valid = inputs_valid(points, affordance, mask, obstacles, obstacle_mask, candidates)
    best = jnp.argmin(jnp.where(jnp.isnan(losses.total), jnp.inf, losses.total))
    best = jnp.where(valid, best, -1).astype(jnp.int32)
    position = jnp.where(valid, candidates[best], jnp.nan)
    overflow = inputs.overflow | high_overflow(high, config)
    return PlanResult(best, position, look_at_rotation(position, inputs.centroid), losses, target,
                      high, inputs.centroid, overflow, valid)


_plan_jit = jax.jit(plan_unchecked, compiler_options=COMPILER_OPTIONS)


def _check_cloud(points, affordance, mask, obstacles, obstacle_mask, batched: bool = False):
    """Shape/dtype checks of the cloud and obstacle arrays; fills in absent obstacles."""
    lead = (None,) if batched else ()
    points = validation.check_array("points", points, lead + (None, 3))
    if points.shape[-2] == 0:
        raise ValueError("points: the cloud is empty (N = 0)")
    affordance = validation.check_array("affordance", affordance, points.shape[:-1])
    mask = validation.check_array("mask", mask, points.shape[:-1], kind="bool")
    if obstacles is None:
        obstacles = jnp.zeros(points.shape[:-2] + (0, 3), jnp.float32)
        obstacle_mask = jnp.zeros(points.shape[:-2] + (0,), bool)
    obstacles = validation.check_array("obstacles", obstacles, points.shape[:-2] + (None, 3))
    if obstacle_mask is None:
        obstacle_mask = jnp.ones(obstacles.shape[:-1], bool)
    obstacle_mask = validation.check_array("obstacle_mask", obstacle_mask, obstacles.shape[:-1],
                                        kind="bool")
    return points, affordance, mask, obstacles, obstacle_mask


def _check_candidates(candidates, lead=()):
    candidates = validation.check_array("candidates", candidates, lead + (None, 3))
    if candidates.shape[-2] == 0:
        raise ValueError("candidates: got 0 candidate views (V = 0); need at least 1")
    return candidates


def plan(points, affordance, mask, obstacles, obstacle_mask, candidates,
         config: PlannerConfig = PlannerConfig()) -> PlanResult:
    """Chooses the next best view for one object (SPEC 7), jitted.

    All inputs share one frame; SPEC's object frame (origin at the centroid, z up) is assumed for
    L_elev, which is computed from `p - c`. Fallbacks when traced (`plan_unchecked` under a
    caller's `jit`/`vmap`, where the eager checks below cannot run): non-finite affordances count
    as 0, an all-zero affordance makes H every valid point and the target weights uniform, and a
    NaN loss never wins the argmin.

    Args:
      points: [N, 3] float object cloud X.
      affordance: [N] float z >= 0 on X (see `upsample_affordance`).
      mask: [N] bool.
      obstacles: [M, 3] float points of other objects S, or None (the cloud's own non-target
        points are obstacles too: O = (X minus C*) and S).
      obstacle_mask: [M] bool, or None (all valid).
      candidates: [V, 3] camera positions, V >= 1.
      config: `PlannerConfig`.

    Returns:
      `PlanResult`.

    Raises:
      ValueError: bad shapes/dtypes, an empty or all-masked cloud, V = 0; eagerly also the first
        failing one of `planner.pipeline.INPUT_CONDITIONS` (NaN/inf values, negative or all-zero
        affordance, candidates inside the object), naming the argument.
    """
    cloud = _check_cloud(points, affordance, mask, obstacles, obstacle_mask)
    candidates = _check_candidates(candidates)
    check_values(*cloud, candidates)
    return _plan_jit(*cloud, candidates, config)


def plan_batch_unchecked(points, affordance, mask, obstacles, obstacle_mask, candidates, config,
                         sweep: tuple[str, ...] = ()) -> PlanResult:
    """`plan_batch` without checks, traceable: `scene_chunk` scenes at a time (`lax.map` over
    chunks).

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

    xs = (points, affordance, mask, obstacles, obstacle_mask) + (() if shared else (candidates,))
    return chunking.chunked_map(chunk, xs, config.scene_chunk, strided=True)


_plan_batch_jit = jax.jit(plan_batch_unchecked, static_argnames=("sweep",),
                          compiler_options=COMPILER_OPTIONS)


def plan_batch(points, affordance, mask, obstacles, obstacle_mask, candidates,
               config: PlannerConfig = PlannerConfig(), sweep: tuple[str, ...] = ()) -> PlanResult:
    """`plan` over B scenes and, optionally, K settings in one jitted call.

    Every scene gets `plan`'s value checks (eagerly, naming the first bad scene); traced
    (`plan_batch_unchecked` under a caller's `jit`) they cannot run and `PlanResult.valid` flags
    a bad scene instead. Scenes are processed
    `config.scene_chunk` at a time, so memory does not grow with B. Only the computations that
    depend on a swept field are batched over K, so sweeping `w1`/`w2` costs one loss evaluation
    per scene plus K weighted sums and argmins.

    Args:
      points: [B, N, 3]; affordance [B, N]; mask [B, N] bool.
      obstacles: [B, M, 3] or None; obstacle_mask [B, M] bool or None.
      candidates: [V, 3] shared by all scenes, or [B, V, 3].
      config: `PlannerConfig`; the fields named in `sweep` are [K] arrays.
      sweep: names of the swept config fields, e.g. ('w1', 'w2').

    Returns:
      `PlanResult` with leading axes [B] (or [B, K] when sweeping).

    Raises:
      ValueError: as `plan`, the message starting with the index of the first bad scene.
    """
    cloud = _check_cloud(points, affordance, mask, obstacles, obstacle_mask, batched=True)
    shared = jnp.ndim(candidates) != 3
    candidates = _check_candidates(candidates, () if shared else (cloud[0].shape[0],))
    if all(validation.is_concrete(a) for a in (*cloud, candidates)):
        failures = [np.asarray(f) for f in _batch_failures_jit[shared](*cloud, candidates)]
        bad = np.any([f.reshape(len(f), -1).any(axis=1) for f in failures], axis=0)
        if bad.any():
            b = int(np.argmax(bad))
            raise ValueError(f"scene {b}: {first_failure([f[b] for f in failures])}")
    return _plan_batch_jit(*cloud, candidates, config, tuple(sweep))
