"""Planner settings (SPEC section 7).

`PlannerConfig` is a pytree: the numeric settings are traced leaves, so a jitted planner called with
new weights, percentile, DBSCAN radius or cylinder radius reuses its compiled code, and
`jax.vmap` can sweep them (see `planner.sweep_axes`). Only the chunk sizes and the target capacity,
which set array shapes, are static (`pytree_node=False`): changing them recompiles.
"""

from __future__ import annotations

import math

from flax import struct


@struct.dataclass
class PlannerConfig:
    """Affordance-VP settings.

    Attributes:
      w1: weight of L_occ in L_nbv (paper: 0.6, found by Bayesian optimisation).
      w2: weight of L_elev in L_nbv (paper: 0.2).
      percentile: q of the high-affordance threshold `z >= percentile_q(z)`, over valid points,
        linear interpolation as `np.percentile`.
      dbscan_eps: DBSCAN neighbourhood radius in metres (neighbours iff distance <= eps). The paper
        gives none; 0.03 m joins the high-affordance points of a ~2k-point object cloud (spacing
        ~5-10 mm) into parts without bridging separate parts.
      dbscan_min_samples: points (self included) within eps that make a core point (sklearn's
        default, 5). A traced value, so it can be swept too.
      cylinder_radius: r_cyl of the occlusion cylinder query, metres.
      occlusion_scale: the 1000 in `1 / (1 + 1000 d_i)`, 1/metres.
      view_radius: camera distance from the centroid for generated candidates and refinement.
      min_elevation, max_elevation: elevation band of the view sphere, radians above the
        centroid's horizontal plane. 90 degrees is excluded by default: L_elev is infinite there.
      view_chunk: views scored together (static); memory grows with
        `view_chunk * targets * obstacle_chunk`.
      obstacle_chunk: obstacles per step of the running minimum (static).
      target_capacity: static size of the compacted target set in `plan` (None = the cloud size N,
        always exact). Smaller values make `plan` cost O(capacity) instead of O(N) per view; when
        the largest cluster is bigger, `PlanResult.target_overflow` is set and only the first
        `target_capacity` target points (index order) are scored.
    """

    w1: float = 0.6
    w2: float = 0.2
    percentile: float = 90.0
    dbscan_eps: float = 0.03
    dbscan_min_samples: int = 5
    cylinder_radius: float = 0.03
    occlusion_scale: float = 1000.0
    view_radius: float = 0.5
    min_elevation: float = math.radians(15.0)
    max_elevation: float = math.radians(75.0)
    view_chunk: int = struct.field(pytree_node=False, default=16)
    obstacle_chunk: int = struct.field(pytree_node=False, default=512)
    target_capacity: int | None = struct.field(pytree_node=False, default=None)


def sweep_axes(config: PlannerConfig, *fields: str) -> PlannerConfig:
    """`in_axes` for `jax.vmap` over settings: axis 0 on the named fields, unmapped elsewhere.

    Computations that do not depend on a swept field are not batched by `vmap`, so sweeping only
    `w1`/`w2` costs one loss evaluation plus K weighted sums and argmins.

    Example:
      configs = PlannerConfig(w1=jnp.linspace(0, 1, K), w2=jnp.full(K, 0.2))
      jax.vmap(plan, in_axes=(None,) * 6 + (sweep_axes(configs, 'w1', 'w2'),))(..., configs)

    Args:
      config: the (batched) config; its static fields must match, so they are copied from it.
      *fields: names of the traced fields that carry a leading settings axis.
    """
    names = set(PlannerConfig.__dataclass_fields__)
    static = {"view_chunk", "obstacle_chunk", "target_capacity"}
    unknown = set(fields) - (names - static)
    if unknown:
        raise ValueError(f"sweep_axes: unknown or static fields {sorted(unknown)}")
    return config.replace(**{n: (0 if n in fields else None) for n in names - static})
