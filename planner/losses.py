"""View losses of Affordance-VP (docs/spec.md#7.3-7.6), every term for every candidate view.

`view_losses(targets, centroid, views, config)` scores candidate views of a target `Scene` (its
points the target cluster, its obstacles whatever may hide them). It checks its arguments and
calls `view_losses_unchecked`, its traceable kernel, which `plan` and `refine` call inside their
jits (a documented internal API). The occlusion term is the
cylinder query of docs/spec.md#7.4 (`planner.occlusion`), pruned by default
(`config.occlusion_query`),
its views split over `config.view_devices` local devices. Neither query's working set grows with
V: the brute force's grows with `view_chunk * T * obstacle_chunk`, the pruned query's with
(T / 16) x M (the lists of one group of views); docs/occlusion.md has the compiled peaks.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp import validation
from jaxgrasp.geometry import safe_normalize
from planner import occlusion, sharding
from planner.config import COMPILER_OPTIONS
from planner.scene import Scene, check_scene


class ViewLosses(NamedTuple):
    """Per-view loss terms (docs/spec.md#7): every field is [V] float32 (or [..., V] when batched).

    Attributes:
      orient: L_orient, in [0, 2].
      occ: L_occ, in [0, 1].
      elev: L_elev = |p_z| / ||p_xy|| in the object frame; +inf straight above the centroid.
      total: L_nbv = orient + w1 occ + w2 elev (the w2 term is 0 when w2 = 0, even if elev = inf).
    """

    orient: jax.Array
    occ: jax.Array
    elev: jax.Array
    total: jax.Array


def normalized_weights(weights: jax.Array, mask: jax.Array) -> jax.Array:
    """Target weights z_i / sum z over the mask; uniform over the mask when that sum is not > 0.

    The fallback keeps L_orient and L_occ finite for an all-zero affordance (never a NaN argmin);
    with an empty mask every weight is 0.
    """
    w = jnp.where(mask & jnp.isfinite(weights), weights, 0.0)
    total = jnp.sum(w)
    uniform = mask.astype(w.dtype) / jnp.maximum(jnp.sum(mask), 1)
    return jnp.where(total > 0, w / jnp.where(total > 0, total, 1.0), uniform)


def orientation_loss(positions, target_points, weights, centroid) -> jax.Array:
    """L_orient [V] = 1 - sum_i w_i v . (c - x_i)/||c - x_i|| with normalised weights w [T].

    Linear in v, so it is `1 - v . m` with `m = sum_i w_i n_i`: O(T + V) instead of O(T V).
    A target point at the centroid has no direction and contributes s_i = 0.
    """
    view_dirs = safe_normalize(centroid - positions)
    mean_dir = weights @ safe_normalize(centroid - target_points)
    return 1.0 - view_dirs @ mean_dir


def elevation_loss(positions, centroid) -> jax.Array:
    """L_elev [V] = |q_z| / sqrt(q_x^2 + q_y^2), q = p - c; +inf where the denominator is 0."""
    q = positions - centroid
    rho = jnp.sqrt(jnp.square(q[:, 0]) + jnp.square(q[:, 1]))
    return jnp.where(rho > 0, jnp.abs(q[:, 2]) / jnp.where(rho > 0, rho, 1.0), jnp.inf)


def combine(orient, occ, elev, w1, w2) -> jax.Array:
    """L_nbv = orient + w1 occ + w2 elev, with the elev term 0 when w2 = 0 (elev may be inf)."""
    return orient + w1 * occ + jnp.where(w2 != 0, w2 * elev, 0.0)


def view_losses_unchecked(targets: Scene, centroid, views, config) -> ViewLosses:
    """`view_losses` without checks, traceable (same arguments, the obstacles given)."""
    w = normalized_weights(targets.affordance, targets.mask)
    orient = orientation_loss(views, targets.points, w, centroid)
    if config.occlusion_query == "brute":
        query = functools.partial(occlusion.brute_min_perp_distance,
                                  view_chunk=config.view_chunk,
                                  obstacle_chunk=config.obstacle_chunk)
    else:
        query = occlusion.min_perp_distance
    d = sharding.split_views(query, views, targets.points, targets.obstacles,
                             targets.obstacle_mask, config.cylinder_radius,
                             devices=config.view_devices)
    # d is materialised, so the weighted sum below compiles the same whichever query made it.
    d = jax.lax.optimization_barrier(d)
    occ = (1.0 / (1.0 + config.occlusion_scale * d)) @ w
    elev = elevation_loss(views, centroid)
    return ViewLosses(orient, occ, elev, combine(orient, occ, elev, config.w1, config.w2))


def view_losses(targets: Scene, centroid, views, config) -> ViewLosses:
    """Every loss term of docs/spec.md#7 for every candidate view.

    Args:
      targets: `planner.Scene` of what the views should see and what may hide it: points [T, 3]
        the target cluster C* (padded, see mask), affordance [T] their weights z_i >= 0 (when
        their sum over the mask is 0 the weights fall back to uniform: a documented fallback,
        never a NaN), mask [T] bool, obstacles [M, 3] the obstacle points O (M may be 0, or None:
        none), obstacle_mask [M] bool (or None: all valid). `plan` scores C* against
        O = (X minus C*) and the scene's obstacles (`planner.pipeline.loss_inputs`).
      centroid: [3] the object centroid c (origin of the object frame).
      views: [V, 3] camera centres, V >= 1.
      config: `PlannerConfig` (w1, w2, cylinder_radius, occlusion_scale, chunk sizes).

    Returns:
      `ViewLosses`, each [V] float32.

    Raises:
      ValueError: bad shapes or dtypes (named `targets.<field>`), V = 0, or (eager) non-finite
        inputs or a negative valid target weight.
    """
    views = validation.check_points("views", views)
    if views.shape[0] == 0:
        raise ValueError("views: got 0 candidate views; need at least 1")
    targets = check_scene(targets, "targets")
    centroid = validation.check_array("centroid", centroid, (3,))
    validation.check_finite("views", views)
    validation.check_finite("targets.points", targets.points, targets.mask)
    validation.check_finite("targets.affordance", targets.affordance, targets.mask)
    if validation.is_concrete(targets.affordance) and validation.is_concrete(targets.mask):
        # Padding (masked-out entries) may hold anything.
        validation.check_range("targets.affordance",
                               np.asarray(targets.affordance)[np.asarray(targets.mask)], 0.0)
    validation.check_finite("targets.obstacles", targets.obstacles, targets.obstacle_mask)
    validation.check_finite("centroid", centroid)
    return _view_losses_jit(targets, centroid, views, config)


_view_losses_jit = jax.jit(view_losses_unchecked, compiler_options=COMPILER_OPTIONS)
