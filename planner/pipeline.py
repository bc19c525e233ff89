"""The Affordance-VP pipeline (docs/spec.md#7): a `Scene` (cloud, affordance, obstacles) + candidate
views -> the chosen view.

`plan(scene, candidates, config)` is one jitted function of a `planner.Scene`, the candidate
positions and a `PlannerConfig`, all pytrees. It vmaps over scenes (`plan_batch`, or
`jax.vmap(plan, in_axes=(0, None, None))`: scenes batched, candidates and config shared) and over
settings (`planner.config.sweep_axes`); the numeric settings are traced, so new weights never
recompile.

Internal API (documented, not in `planner.__all__`): `plan_unchecked` and `plan_batch_unchecked`
are the traceable kernels of `plan` and `plan_batch`, without checks. `input_failures` states
`plan`'s value conditions once (`INPUT_CONDITIONS`): traced, they make `PlanResult.valid`; on
concrete arrays `check_scene_values` raises the first that fails, naming the field.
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
from planner.scene import Scene, check_scene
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
    """What `view_losses` scores, from a scene and its target cluster.

    Attributes:
      targets: the `Scene` that the losses score: its points the target cluster C* (compacted
        to `target_capacity` slots [K], or all N), affordance their weights, mask their slots;
        its obstacles O = (X minus C*) and the scene's obstacles [N + M].
      centroid: [3] c, the mean of the scene's valid points.
      overflow: bool [], C* had more points than the capacity.
    """

    targets: Scene
    centroid: jax.Array
    overflow: jax.Array


def centroid_of(points: jax.Array, mask: jax.Array) -> jax.Array:
    """[3] mean of the valid points (0 when none)."""
    return (mask.astype(points.dtype) @ points) / jnp.maximum(jnp.sum(mask), 1)


def loss_inputs(scene: Scene, target, capacity) -> LossInputs:
    """Targets (compacted to `capacity` slots, or all N) and the fixed-shape obstacle set of a
    checked `scene` and its target cluster `target` [N] bool."""
    points = scene.points
    if capacity is None or capacity >= points.shape[0]:
        idx = jnp.arange(points.shape[0])
        target_mask = target
        overflow = jnp.bool_(False)
    else:
        idx = jnp.nonzero(target, size=capacity, fill_value=0)[0]
        count = jnp.sum(target)
        target_mask = jnp.arange(capacity) < count
        overflow = count > capacity
    targets = Scene(points[idx], scene.affordance[idx], target_mask,
                    jnp.concatenate([points, scene.obstacles]),
                    jnp.concatenate([scene.mask & ~target, scene.obstacle_mask]))
    return LossInputs(targets, centroid_of(points, scene.mask), overflow)


#: `plan`'s value conditions, in the order eager calls check them: (the field an error names,
#: what is wrong when the condition fails). `input_failures` computes them.
INPUT_CONDITIONS = (
    ("scene.mask", "all entries are masked; need at least 1 valid point"),
    ("scene.points", "contains NaN or inf"),
    ("scene.affordance", "contains NaN or inf"),
    ("scene.obstacles", "contains NaN or inf"),
    ("candidates", "contains NaN or inf"),
    ("scene.affordance", "expected scores >= 0, got a negative one"),
    ("scene.affordance", "every valid entry is 0, so there is no target region"),
    ("candidates", "a view lies inside the object (no farther from the centroid than its "
                   "farthest valid point); candidates are positions in the frame of "
                   "`scene.points` (object frame: add the centroid to offsets)"),
)


def input_failures(scene: Scene, candidates) -> tuple[jax.Array, ...]:
    """Where each of `INPUT_CONDITIONS` fails for a checked `scene` (obstacles given),
    traceable.

    Returns:
      one bool array per condition, True where it fails: [] for the whole cloud (mask, all-zero
      affordance), [N] per point, [M] per obstacle, [V] per candidate view.
    """
    points, mask = scene.points, scene.mask
    z = jnp.where(mask, scene.affordance, 0.0)
    c = centroid_of(jnp.where(mask[:, None], points, 0.0), mask)
    radius = jnp.max(jnp.where(mask, jnp.linalg.norm(points - c, axis=-1), 0.0))
    return (
        ~jnp.any(mask),
        jnp.any(~jnp.isfinite(points), axis=-1) & mask,
        ~jnp.isfinite(scene.affordance) & mask,
        jnp.any(~jnp.isfinite(scene.obstacles), axis=-1) & scene.obstacle_mask,
        jnp.any(~jnp.isfinite(candidates), axis=-1),
        ~(z >= 0),
        ~jnp.any(z > 0),
        ~(jnp.linalg.norm(candidates - c, axis=-1) > radius),
    )


def inputs_valid(scene: Scene, candidates) -> jax.Array:
    """bool []: every one of `INPUT_CONDITIONS` holds (`input_failures` finds nothing)."""
    failures = input_failures(scene, candidates)
    return ~functools.reduce(jnp.logical_or, [jnp.any(f) for f in failures])


def first_failure(failures) -> str | None:
    """The error message of the first failing condition in concrete `input_failures` output of
    one scene, naming the field and the first bad index; None when all hold."""
    for (name, problem), bad in zip(INPUT_CONDITIONS, failures):
        bad = np.asarray(bad)
        if bad.any():
            where = f" (first at index {int(np.argmax(bad))})" if bad.ndim else ""
            return f"{name}: {problem}{where}"
    return None


_input_failures_jit = jax.jit(input_failures)
# Shared candidates [V, 3] or one set per scene [B, V, 3].
_batch_failures_jit = {
    shared: jax.jit(jax.vmap(input_failures, in_axes=(0, None if shared else 0)))
    for shared in (True, False)}


def _concrete(tree) -> bool:
    return all(validation.is_concrete(a) for a in jax.tree.leaves(tree))


def check_scene_values(scene: Scene, candidates) -> None:
    """Raises ValueError with the first failing condition of one checked `scene` (obstacles
    given); a no-op on tracers (under jit/vmap, where `PlanResult.valid` flags it instead)."""
    if _concrete((scene, candidates)):
        message = first_failure(_input_failures_jit(scene, candidates))
        if message is not None:
            raise ValueError(message)


def plan_unchecked(scene: Scene, candidates, config: PlannerConfig) -> PlanResult:
    """`plan` without checks, traceable (same arguments; the scene's obstacles and obstacle mask
    given)."""
    high, target = target_region(scene.points, scene.affordance, scene.mask, config)
    inputs = loss_inputs(scene, target, config.target_capacity)
    losses = view_losses_unchecked(inputs.targets, inputs.centroid, candidates, config)
    valid = inputs_valid(scene, candidates)
    best = jnp.argmin(jnp.where(jnp.isnan(losses.total), jnp.inf, losses.total))
    best = jnp.where(valid, best, -1).astype(jnp.int32)
    position = jnp.where(valid, candidates[best], jnp.nan)
    overflow = inputs.overflow | high_overflow(high, config)
    return PlanResult(best, position, look_at_rotation(position, inputs.centroid), losses, target,
                      high, inputs.centroid, overflow, valid)


_plan_jit = jax.jit(plan_unchecked, compiler_options=COMPILER_OPTIONS)


def _check_candidates(candidates, lead=()):
    candidates = validation.check_array("candidates", candidates, lead + (None, 3))
    if candidates.shape[-2] == 0:
        raise ValueError("candidates: got 0 candidate views (V = 0); need at least 1")
    return candidates


def plan(scene: Scene, candidates, config: PlannerConfig = PlannerConfig()) -> PlanResult:
    """Chooses the next best view for one object (docs/spec.md#7), jitted.

    All inputs share one frame; the object frame of docs/spec.md#1 (origin at the centroid, z up)
    is assumed for
    L_elev, which is computed from `p - c`. Fallbacks when traced (`plan_unchecked` under a
    caller's `jit`/`vmap`, where the eager checks below cannot run): non-finite affordances count
    as 0, an all-zero affordance makes H every valid point and the target weights uniform, and a
    NaN loss never wins the argmin. Over a batch of scenes:
    `jax.vmap(plan, in_axes=(0, None, None))(scenes, candidates, config)` (or `plan_batch`).

    Args:
      scene: `planner.Scene`: points [N, 3] the object cloud X, affordance [N] z >= 0 on X,
        mask [N] bool, obstacles [M, 3] the points of other objects S or None (the cloud's own
        non-target points are obstacles too: O = (X minus C*) and S), obstacle_mask [M] bool or
        None (all valid).
      candidates: [V, 3] camera positions, V >= 1.
      config: `PlannerConfig`.

    Returns:
      `PlanResult`.

    Raises:
      ValueError: bad shapes/dtypes, an empty or all-masked cloud, V = 0; eagerly also the first
        failing one of `planner.pipeline.INPUT_CONDITIONS` (NaN/inf values, negative or all-zero
        affordance, candidates inside the object); each names the field (`scene.points: ...`).
    """
    scene = check_scene(scene)
    candidates = _check_candidates(candidates)
    check_scene_values(scene, candidates)
    return _plan_jit(scene, candidates, config)


def plan_batch_unchecked(scenes: Scene, candidates, config, sweep: tuple[str, ...] = ()
                         ) -> PlanResult:
    """`plan_batch` without checks, traceable: `scene_chunk` scenes at a time (`lax.map` over
    chunks).

    Chunks are strided (`jaxgrasp.chunking.to_chunks`), so scenes sharded over devices in blocks
    keep every device busy in every chunk. Memory is that of `config.scene_chunk` scenes.
    """
    fn = plan_unchecked
    if sweep:
        fn = jax.vmap(fn, in_axes=(None, None, sweep_axes(config, *sweep)))
    shared = candidates.ndim == 2

    def chunk(xs):
        scene, cand = xs
        return jax.vmap(fn, in_axes=(0, None if shared else 0, None))(
            scene, candidates if shared else cand, config)

    return chunking.chunked_map(chunk, (scenes, None if shared else candidates),
                                config.scene_chunk, strided=True)


_plan_batch_jit = jax.jit(plan_batch_unchecked, static_argnames=("sweep",),
                          compiler_options=COMPILER_OPTIONS)


def plan_batch(scenes: Scene, candidates, config: PlannerConfig = PlannerConfig(),
               sweep: tuple[str, ...] = ()) -> PlanResult:
    """`plan` over B scenes and, optionally, K settings in one jitted call.

    Every scene gets `plan`'s value checks (eagerly, naming the first bad scene); traced
    (`plan_batch_unchecked` under a caller's `jit`) they cannot run and `PlanResult.valid` flags
    a bad scene instead. Scenes are processed
    `config.scene_chunk` at a time, so memory does not grow with B. Only the computations that
    depend on a swept field are batched over K, so sweeping `w1`/`w2` costs one loss evaluation
    per scene plus K weighted sums and argmins.

    Args:
      scenes: `planner.Scene` of B scenes: points [B, N, 3], affordance [B, N], mask [B, N] bool,
        obstacles [B, M, 3] or None, obstacle_mask [B, M] bool or None.
      candidates: [V, 3] shared by all scenes, or [B, V, 3].
      config: `PlannerConfig`; the fields named in `sweep` are [K] arrays.
      sweep: names of the swept config fields, e.g. ('w1', 'w2').

    Returns:
      `PlanResult` with leading axes [B] (or [B, K] when sweeping).

    Raises:
      ValueError: as `plan` (shapes name `scenes.<field>`), a value error starting with the
        index of the first bad scene (`scene 3: scene.points: contains NaN or inf ...`).
    """
    scenes = check_scene(scenes, "scenes", batched=True)
    shared = jnp.ndim(candidates) != 3
    candidates = _check_candidates(candidates, () if shared else (scenes.points.shape[0],))
    if _concrete((scenes, candidates)):
        failures = [np.asarray(f) for f in _batch_failures_jit[shared](scenes, candidates)]
        bad = np.any([f.reshape(len(f), -1).any(axis=1) for f in failures], axis=0)
        if bad.any():
            b = int(np.argmax(bad))
            raise ValueError(f"scene {b}: {first_failure([f[b] for f in failures])}")
    return _plan_batch_jit(scenes, candidates, config, tuple(sweep))
