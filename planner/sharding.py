"""One scene's candidate views split over the local devices (`jax.shard_map`).

XLA:CPU runs a loop (the occlusion query's pruned lists, the voxel planners' ray march) on one
core. On a host started with one JAX CPU device per core
(`jax.config.update("jax_num_cpu_devices", N)` before JAX's first use), `split_views` cuts the
views into one contiguous block per device, so every core runs a block. Each view's result is
computed by the same per-view program whichever views share its block, so the outputs are
bitwise those of one call. The planners that use it name their setting for it:
`PlannerConfig.view_devices` (the occlusion query), `TaskNBVConfig.view_devices` (Task-NBV) and
`devices` of `planner.voxels.view_gains` (the voxel information gains).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec


def split_views(query, positions, *args, devices: int,
                setting: str = "PlannerConfig.view_devices"):
    """`query(positions, *args)` (a pytree of [V, ...] arrays) with the views cut into `devices`
    contiguous blocks, one per local device (the last view is repeated to fill the last block).

    Args:
      query: a per-view computation `(positions [Vb, 3], *args) -> pytree of [Vb, ...]` (static
        settings bound) whose row v depends on view v only.
      positions: [V, 3].
      *args: the query's other inputs (pytrees), replicated on every device.
      devices: how many of `jax.local_devices()` to use, >= 1 (1 calls `query` directly).
      setting: the name of the device count in the error message.

    Raises:
      ValueError: fewer local devices than `devices`, naming `setting`.
    """
    if devices == 1:
        return query(positions, *args)
    local = jax.local_devices()
    if devices > len(local):
        raise ValueError(
            f"{setting}: expected at most the {len(local)} local "
            f"{local[0].platform} device(s), got {devices}; on a CPU host call "
            f"jax.config.update('jax_num_cpu_devices', {devices}) before JAX's first use")
    v = positions.shape[0]
    fill = -(-v // devices) * devices - v
    padded = jnp.concatenate([positions, jnp.repeat(positions[-1:], fill, axis=0)])
    mesh = Mesh(np.array(local[:devices]), ("views",))
    # check_vma=False: the queries' loops carry values that vary over the views axis.
    split = jax.shard_map(query, mesh=mesh, in_specs=(PartitionSpec("views"),)
                          + (PartitionSpec(),) * len(args), out_specs=PartitionSpec("views"),
                          check_vma=False)
    return jax.tree.map(lambda out: out[:v], split(padded, *args))
