"""Gradient refinement of the chosen view (beyond the paper).

The exact L_nbv is piecewise constant in the occlusion term (an obstacle is in a cylinder or not)
and its argmin is only as good as the candidate set. `refine` starts from the k best candidates
and takes projected gradient steps of a smoothed L_nbv on the view sphere, parameterised by
azimuth and elevation around the centroid (radius fixed per start, elevation clipped to the
config's band, `min_elevation_deg` to `max_elevation_deg`). Smoothing: sigmoid gates replace the
cylinder's hard membership tests, and d_i's min becomes a max over obstacles of
`gate * 1/(1 + scale perp)` (the same value as the exact term when every gate is 0 or 1). The
refined poses are then scored with the exact L_nbv, and the result says whether that exact loss
beat the best candidate: refinement never claims an improvement the exact loss does not show.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxgrasp import chunking, validation
from jaxgrasp.geometry import look_at_rotation
from planner.config import COMPILER_OPTIONS, PlannerConfig
from planner.losses import (
    combine,
    elevation_loss,
    normalized_weights,
    orientation_loss,
    view_losses_unchecked,
)
from planner.pipeline import PlanResult, loss_inputs
from planner.scene import Scene, check_scene


class RefineResult(NamedTuple):
    """Outcome of `refine`.

    Attributes:
      position: [3] the refined pose with the lowest exact L_nbv among the k refined starts.
      rotation: [3, 3] its look-at rotation.
      total: [] its exact L_nbv.
      improved: bool [], `total` < the exact L_nbv of the best candidate.
      discrete_index: int32 [], the best candidate (`PlanResult.best_index`).
      discrete_total: [] its exact L_nbv.
      start_indices: int32 [k] the candidates refinement started from (best first).
      refined: [k, 3] every refined pose; refined_totals [k] their exact L_nbv.
      smooth_totals: [k, steps + 1] the smoothed loss along each trajectory.
    """

    position: jax.Array
    rotation: jax.Array
    total: jax.Array
    improved: jax.Array
    discrete_index: jax.Array
    discrete_total: jax.Array
    start_indices: jax.Array
    refined: jax.Array
    refined_totals: jax.Array
    smooth_totals: jax.Array


def _smooth_occlusion(position, targets, weights, obstacles, obstacle_mask, config, sharpness):
    """Smoothed L_occ at one position; obstacles pre-chunked [C, Mc, 3], mask [C, Mc]."""
    rel = targets - position
    length = jnp.linalg.norm(rel, axis=-1)
    u = rel / jnp.where(length > 0, length, 1.0)[:, None]
    radius = config.cylinder_radius
    width = radius / sharpness

    @jax.checkpoint
    def body(best, chunk):
        obs, valid = chunk
        d = obs - position                                              # [Mc, 3]
        t = d @ u.T                                                     # [Mc, T]
        r = d[:, None, :] - t[..., None] * u[None]                      # [Mc, T, 3]
        perp = jnp.sqrt(jnp.sum(jnp.square(r), axis=-1) + 1e-12)
        gate = (jax.nn.sigmoid(t / width) * jax.nn.sigmoid((length - t) / width)
                * jax.nn.sigmoid((radius - perp) / width))
        value = jnp.where(valid[:, None], gate / (1.0 + config.occlusion_scale * perp), 0.0)
        return jnp.maximum(best, jnp.max(value, axis=0)), None

    best, _ = lax.scan(body, jnp.zeros(length.shape), (obstacles, obstacle_mask))
    return best @ weights


def _angles(offset):
    """(azimuth_rad, elevation_rad, radius) of an offset [3] from the centroid."""
    rho = jnp.sqrt(jnp.square(offset[0]) + jnp.square(offset[1]))
    return jnp.arctan2(offset[1], offset[0]), jnp.arctan2(offset[2], rho), jnp.linalg.norm(offset)


def _point(azimuth_rad, elevation_rad, radius, centroid):
    return centroid + radius * jnp.stack([jnp.cos(elevation_rad) * jnp.cos(azimuth_rad),
                                          jnp.cos(elevation_rad) * jnp.sin(azimuth_rad),
                                          jnp.sin(elevation_rad)])


def _radians(degrees):
    """float32 radians of a band edge in degrees: rounded once from float64 when concrete, so a
    band in degrees gives the float32 nearest its radians; in float32 when traced."""
    if validation.is_concrete(degrees):
        return np.float32(np.radians(np.asarray(degrees, np.float64)))
    return jnp.radians(degrees)


def _refine(result: PlanResult, scene: Scene, candidates, config: PlannerConfig, band_rad,
            k: int, steps: int, step_size, sharpness):
    inputs = loss_inputs(scene, result.target_mask, config.target_capacity)
    targets, c = inputs.targets, inputs.centroid
    weights = normalized_weights(targets.affordance, targets.mask)
    chunk = max(1, min(config.obstacle_chunk, targets.obstacles.shape[0]))
    (obs, valid), pad = chunking.to_chunks((targets.obstacles, targets.obstacle_mask), chunk)
    valid = valid & pad

    def smooth_loss(angles, radius):
        p = _point(angles[0], angles[1], radius, c)[None]
        orient = orientation_loss(p, targets.points, weights, c)[0]
        elev = elevation_loss(p, c)[0]
        occ = _smooth_occlusion(p[0], targets.points, weights, obs, valid, config, sharpness)
        return combine(orient, occ, elev, config.w1, config.w2)

    value_and_grad = jax.value_and_grad(smooth_loss)

    def descend(start):
        azimuth_rad, elevation_rad, radius = _angles(start - c)
        angles = jnp.stack([azimuth_rad, elevation_rad])

        # Steepest descent in arc length on the sphere: the azimuth metric is cos(elevation)^2.
        def step(angles, i):
            value, grad = value_and_grad(angles, radius)
            cos2 = jnp.maximum(jnp.square(jnp.cos(angles[1])), 1e-6)
            direction = jnp.stack([grad[0] / cos2, grad[1]])
            norm = jnp.sqrt(jnp.square(grad[0]) / cos2 + jnp.square(grad[1]))
            size = step_size * (1.0 - i / steps)
            moved = angles - size * direction / jnp.maximum(norm, 1e-12)
            moved = moved.at[1].set(jnp.clip(moved[1], band_rad[0], band_rad[1]))
            return moved, value

        angles, values = lax.scan(step, angles, jnp.arange(steps, dtype=jnp.float32))
        final = smooth_loss(angles, radius)
        return _point(angles[0], angles[1], radius, c), jnp.concatenate([values, final[None]])

    order = jnp.argsort(jnp.where(jnp.isnan(result.losses.total), jnp.inf, result.losses.total))
    starts = order[:k].astype(jnp.int32)
    refined, smooth = jax.vmap(descend)(candidates[starts])
    exact = view_losses_unchecked(targets, c, refined, config).total
    exact = jnp.where(jnp.isnan(exact), jnp.inf, exact)
    best = jnp.argmin(exact)
    discrete_total = result.losses.total[result.best_index]
    return RefineResult(refined[best], look_at_rotation(refined[best], c), exact[best],
                        exact[best] < discrete_total, result.best_index, discrete_total, starts,
                        refined, exact, smooth)


_refine_jit = jax.jit(_refine, static_argnames=("k", "steps"),
                      compiler_options=COMPILER_OPTIONS)


def refine(result: PlanResult, scene: Scene, candidates, config: PlannerConfig = PlannerConfig(),
           k: int = 4, steps: int = 16, step_size: float = 0.1,
           sharpness: float = 8.0) -> RefineResult:
    """Refines `plan`'s choice by projected gradient descent of a smoothed L_nbv.

    Args:
      result: the `PlanResult` of `plan` on the same inputs (its target cluster and losses are
        reused).
      scene, candidates, config: as for `plan` (the scene's obstacles may be None).
      k: number of best candidates to start from (static, <= V).
      steps: gradient steps per start (static).
      step_size: initial arc step in radians; it decays linearly to 0 over the steps.
      sharpness: cylinder radius / sigmoid width of the soft gates (larger = closer to exact).

    Returns:
      `RefineResult`; `improved` says whether the exact L_nbv went down.

    Raises:
      ValueError: a shape or dtype of `scene` that does not fit, naming the field.
    """
    candidates = jnp.asarray(candidates, jnp.float32)
    k = min(int(k), candidates.shape[0])
    band_rad = (_radians(config.min_elevation_deg), _radians(config.max_elevation_deg))
    return _refine_jit(result, check_scene(scene), candidates, config, band_rad, k, steps,
                       step_size, sharpness)
