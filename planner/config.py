"""Planner settings (docs/spec.md#7).

`PlannerConfig` is a pytree: the numeric settings are traced leaves, so a jitted planner called with
new weights, percentile, DBSCAN radius or cylinder radius reuses its compiled code, and
`jax.vmap` can sweep them (`sweep_axes`). Only the chunk sizes, the target capacity, the query and
the device count, which set array shapes or the program, are static (`pytree_node=False`):
changing them recompiles. Task-NBV's `planner.task_nbv.TaskNBVConfig` is a pytree of the same
kind (`flax.struct.dataclass`): `traced_fields` and `sweep_axes` serve both.

Values are range-checked (`jaxgrasp.validation.check_range`) when a config is built, naming the
field (`check_ranges`); traced values (inside `jit`/`vmap`, where JAX rebuilds the config from
tracers) cannot be checked and are skipped.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from flax import struct

from jaxgrasp import validation

# Traced fields by the stage of `plan` they enter: the target region, the occlusion query, the
# final weighted sum (the other traced fields, the view radius and the elevation band, serve the
# candidate generator and refinement, not `plan` itself; `traced_fields` lists them all).
TARGET_FIELDS = ("percentile", "dbscan_eps", "dbscan_min_samples")
OCCLUSION_FIELDS = ("cylinder_radius", "occlusion_scale")
WEIGHT_FIELDS = ("w1", "w2")
STATIC_FIELDS = (
    "view_chunk", "obstacle_chunk", "target_capacity", "scene_chunk", "view_devices")
OCCLUSION_QUERIES = ("pruned", "brute")

# XLA options of the planner's jitted entry points (`jax.jit(..., compiler_options=...)`); pass
# them to your own `jax.jit` around the planner's kernels too. XLA:CPU vectorises for 256-bit
# registers by default; the occlusion query is faster with 512-bit ones on a CPU with AVX-512
# (README, docs/occlusion.md), with bitwise the same d_i (its arithmetic is elementwise and its
# reductions are minima). LLVM caps the width at what the CPU has; other backends ignore XLA:CPU
# options.
COMPILER_OPTIONS = {"xla_cpu_prefer_vector_width": 512}


def _concrete_scalars(value):
    """The values of a concrete number or array (None for tracers and in_axes markers)."""
    if value is None or isinstance(value, jax.core.Tracer):
        return None
    try:
        return np.asarray(value, np.float64).ravel()
    except (TypeError, ValueError):
        return None


@struct.dataclass
class PlannerConfig:
    """Affordance-VP settings.

    Attributes:
      w1: weight of L_occ in L_nbv (paper: 0.6, found by Bayesian optimisation), >= 0.
      w2: weight of L_elev in L_nbv (paper: 0.2), >= 0.
      percentile: q in [0, 100] of the high-affordance threshold `z >= percentile_q(z)`, over valid
        points, linear interpolation as `np.percentile`.
      dbscan_eps: DBSCAN neighbourhood radius in metres, > 0 (neighbours iff distance <= eps). The
        paper gives none; 0.03 m joins the high-affordance points of a ~2k-point object cloud
        (spacing ~5-10 mm) into parts without bridging separate parts.
      dbscan_min_samples: points (self included) within eps that make a core point (sklearn's
        default, 5), >= 1. A traced value, so it can be swept too.
      cylinder_radius: r_cyl of the occlusion cylinder query, metres, > 0.
      occlusion_scale: the 1000 in `1 / (1 + 1000 d_i)`, 1/metres, >= 0.
      view_radius: camera distance from the centroid for generated candidates and refinement, > 0.
      min_elevation_deg, max_elevation_deg: elevation band of the view sphere, degrees above the
        centroid's horizontal plane, -90 <= min <= max <= 90. 90 is excluded by default: L_elev
        is infinite there.
      view_chunk: views scored together (static, >= 1); memory grows with
        `view_chunk * targets * obstacle_chunk`.
      obstacle_chunk: obstacles per step of the brute-force running minimum (static, >= 1).
      target_capacity: static size of the compacted high-affordance set H and target set C* in
        `plan` (None = the cloud size N, always exact), >= 1. Smaller values make DBSCAN cost
        O(capacity^2) instead of O(N^2) and the losses O(capacity) instead of O(N) per view; when
        H is bigger, `PlanResult.target_overflow` is set and only the first `target_capacity`
        points of H (index order) are clustered and scored. Exact whenever
        capacity >= (1 - percentile / 100) N plus the ties at the threshold.
      scene_chunk: scenes evaluated together by `plan_batch` (static, >= 1): its memory is that
        of `scene_chunk` scenes, whatever the batch size.
      occlusion_query: static, which exact cylinder query computes d_i: "pruned"
        (`planner.occlusion.min_perp_distance`, the default) or "brute"
        (`planner.occlusion.brute_min_perp_distance`, the reference, chunked by `view_chunk` and
        `obstacle_chunk`). Both give bitwise equal d_i.
      view_devices: static, the number of local devices the occlusion query splits one scene's
        candidate views over (`planner.sharding.split_views`, `jax.shard_map`), >= 1; d_i are
        bitwise unchanged. XLA:CPU runs the pruned query's loops on one core, so on a CPU host
        started with one JAX device per core (`jax.config.update("jax_num_cpu_devices", N)`
        before JAX's first use) `view_devices=N` uses every core. Inputs committed to a single
        device, or a computation already sharded over those devices (as `jaxgrasp sweep` is),
        need 1.
    """

    w1: float = 0.6
    w2: float = 0.2
    percentile: float = 90.0
    dbscan_eps: float = 0.03
    dbscan_min_samples: int = 5
    cylinder_radius: float = 0.03
    occlusion_scale: float = 1000.0
    view_radius: float = 0.5
    min_elevation_deg: float = 15.0
    max_elevation_deg: float = 75.0
    view_chunk: int = struct.field(pytree_node=False, default=16)
    obstacle_chunk: int = struct.field(pytree_node=False, default=512)
    target_capacity: int | None = struct.field(pytree_node=False, default=None)
    scene_chunk: int = struct.field(pytree_node=False, default=8)
    occlusion_query: str = struct.field(pytree_node=False, default="pruned")
    view_devices: int = struct.field(pytree_node=False, default=1)

    def __post_init__(self):
        check_config(self)


# (low, high, low_open) of each traced field: `validation.check_range`'s interval.
_RANGES = {
    "w1": (0.0, None, False), "w2": (0.0, None, False), "percentile": (0.0, 100.0, False),
    "dbscan_eps": (0.0, None, True), "dbscan_min_samples": (1.0, None, False),
    "cylinder_radius": (0.0, None, True), "occlusion_scale": (0.0, None, False),
    "view_radius": (0.0, None, True),
    "min_elevation_deg": (-90.0, 90.0, False), "max_elevation_deg": (-90.0, 90.0, False),
}


def check_ranges(config, ranges: dict) -> None:
    """Range checks of a config's numeric fields, naming `<Class>.<field>`.

    Args:
      config: a config dataclass (`PlannerConfig`, `TaskNBVConfig`).
      ranges: field -> (low, high, low_open), `validation.check_range`'s interval. Tracers and
        the placeholders that are not numbers (JAX rebuilds configs from both) are skipped.
    """
    for name, (low, high, low_open) in ranges.items():
        value = getattr(config, name)
        if _concrete_scalars(value) is not None:
            validation.check_range(f"{type(config).__name__}.{name}", value, low, high,
                                   low_open=low_open)


def check_config(config: PlannerConfig) -> None:
    """Raises ValueError naming the first out-of-range field; traced values are skipped."""
    for name in STATIC_FIELDS:
        value = getattr(config, name)
        if value is not None or name != "target_capacity":
            validation.check_range(f"PlannerConfig.{name}", value, 1, integer=True)
    if config.occlusion_query not in OCCLUSION_QUERIES:
        raise ValueError(f"PlannerConfig.occlusion_query: expected one of {OCCLUSION_QUERIES}, "
                         f"got {config.occlusion_query!r}")
    check_ranges(config, _RANGES)
    lo = _concrete_scalars(config.min_elevation_deg)
    hi = _concrete_scalars(config.max_elevation_deg)
    if lo is not None and hi is not None and lo.size == hi.size and (lo > hi).any():
        raise ValueError("PlannerConfig.min_elevation_deg: must not exceed max_elevation_deg")


def traced_fields(config_type: type = PlannerConfig) -> tuple[str, ...]:
    """Names of the traced (sweepable) fields of a config class (`PlannerConfig`,
    `TaskNBVConfig`), in declaration order."""
    return tuple(f.name for f in dataclasses.fields(config_type)
                 if f.metadata.get("pytree_node", True))


def sweep_axes(config, *fields: str):
    """`in_axes` for `jax.vmap` over settings: axis 0 on the named fields, unmapped elsewhere.

    Computations that do not depend on a swept field are not batched by `vmap`, so sweeping only
    `w1`/`w2` costs one loss evaluation plus K weighted sums and argmins.

    Example:
      configs = PlannerConfig(w1=jnp.linspace(0, 1, K), w2=jnp.full(K, 0.2))
      jax.vmap(plan, in_axes=(None, None, sweep_axes(configs, 'w1', 'w2')))(
          scene, candidates, configs)

    Args:
      config: the (batched) config, a `PlannerConfig` or `TaskNBVConfig`; its static fields must
        match, so they are copied from it.
      *fields: names of the traced fields that carry a leading settings axis.
    """
    traced = traced_fields(type(config))
    unknown = set(fields) - set(traced)
    if unknown:
        raise ValueError(f"sweep_axes: unknown or static fields {sorted(unknown)}; traced fields "
                         f"are {', '.join(traced)}")
    # An in_axes marker holds 0/None, not settings: build it without the range checks.
    axes = object.__new__(type(config))
    for f in dataclasses.fields(config):
        value = (0 if f.name in fields else None) if f.name in traced else getattr(config, f.name)
        object.__setattr__(axes, f.name, value)
    return axes
