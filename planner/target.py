"""Target region (docs/spec.md#7.1): upsampled affordance, percentile, DBSCAN, largest cluster.

Everything works on fixed shapes with masks, so it jits and vmaps. DBSCAN builds the full [N, N]
neighbour matrix: O(N^2) time and bool memory (16 MB at N = 4096), fine for object clouds; much
larger clouds would need a spatial grid. `dbscan` checks its arguments and calls
`dbscan_unchecked`, the traceable kernel `target_region` uses (a documented internal API).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from jaxgrasp import ops, validation


def upsample_affordance(points, aff_points, affordance, aff_mask=None) -> jax.Array:
    """Three-NN interpolation of the affordance from X'' onto X (docs/spec.md#7, `z = upsamp`).

    Args:
      points: [N, 3] float, the cloud to score.
      aff_points: [N'', 3] float, the model's affordance points X''.
      affordance: [N''] float, the model's scores z'' there.
      aff_mask: optional [N''] bool over X''.

    Returns:
      [N] float32 affordance z on `points`.

    Raises:
      ValueError: bad shapes or dtypes, an all-masked `aff_mask`, or (eager) NaN/inf in a valid
        entry, naming this function's argument.
    """
    points = validation.check_points("points", points)
    aff_points = validation.check_points("aff_points", aff_points)
    n = aff_points.shape[0]
    affordance = validation.check_array("affordance", affordance, (n,))
    aff_mask = validation.check_mask("aff_mask", aff_mask, n, points_name="aff_points")
    validation.check_finite("points", points)
    validation.check_finite("aff_points", aff_points, aff_mask)
    validation.check_finite("affordance", affordance, aff_mask)
    out = ops.three_nn_interpolate_unchecked(points, aff_points, affordance[:, None], aff_mask)
    return out[:, 0]


def masked_percentile(values: jax.Array, mask: jax.Array, q) -> jax.Array:
    """`np.percentile(values[mask], q)` (linear method) for a traced q; NaN when nothing is valid.

    Args:
      values: [N] float.
      mask: [N] bool.
      q: scalar in [0, 100] (checked when concrete).

    Returns:
      scalar float32.
    """
    validation.check_range("q", q, 0.0, 100.0)
    count = jnp.sum(mask)
    ordered = jnp.sort(jnp.where(mask, values, jnp.inf))
    pos = jnp.asarray(q, jnp.float32) / 100.0 * (count - 1).astype(jnp.float32)
    lo = jnp.clip(jnp.floor(pos).astype(jnp.int32), 0, jnp.maximum(count - 1, 0))
    hi = jnp.minimum(lo + 1, jnp.maximum(count - 1, 0))
    frac = pos - lo.astype(jnp.float32)
    a, b = ordered[lo], ordered[hi]
    # numpy's _lerp: interpolate from the nearer end, so frac = 0 or 1 returns a sample exactly.
    diff = b - a
    value = jnp.where(frac >= 0.5, b - diff * (1.0 - frac), a + diff * frac)
    return jnp.where(count > 0, value, jnp.nan)


def _neighbours(points: jax.Array, mask: jax.Array, eps) -> jax.Array:
    """[N, N] bool: both valid and distance <= eps (from coordinate differences, fused by XLA)."""
    sq = ops.sq_distances_unchecked(points, points)
    return (sq <= jnp.square(eps)) & mask[:, None] & mask[None, :]


def dbscan_unchecked(points: jax.Array, mask: jax.Array, eps, min_samples) -> jax.Array:
    """`dbscan` without checks, traceable (same arguments)."""
    n = points.shape[0]
    adj = _neighbours(points, mask, eps)
    core = mask & (jnp.sum(adj, axis=1) >= min_samples)
    core_adj = adj & core[:, None] & core[None, :]
    index = jnp.arange(n, dtype=jnp.int32)
    big = jnp.int32(n)

    # Connected components of the core graph: min-label propagation interleaved with pointer
    # jumping (a label is always the index of a core point of the same component, so label[label]
    # is too); the fixpoint labels every component with its lowest core index.
    def step(state):
        label, _ = state
        nbr = jnp.min(jnp.where(core_adj, label[None, :], big), axis=1)
        new = jnp.where(core, jnp.minimum(label, nbr), big)
        new = jnp.where(core, new[jnp.minimum(new, n - 1)], big)
        return new, jnp.any(new != label)

    root, _ = lax.while_loop(lambda s: s[1], step, (jnp.where(core, index, big), jnp.bool_(True)))
    # A border point joins the first cluster that reaches it in sklearn's sweep: the cluster with
    # the lowest label, i.e. the lowest root, among its core neighbours.
    border_root = jnp.min(jnp.where(adj & core[None, :], root[None, :], big), axis=1)
    root = jnp.where(core, root, jnp.where(mask, border_root, big))
    # Clusters are numbered in order of their lowest core index, as sklearn numbers them.
    is_root = core & (root == index)
    rank = jnp.cumsum(is_root.astype(jnp.int32)) - 1
    return jnp.where(root < big, rank[jnp.minimum(root, n - 1)], -1).astype(jnp.int32)


def dbscan(points, mask, eps, min_samples) -> jax.Array:
    """DBSCAN with the labels of `sklearn.cluster.DBSCAN(eps, min_samples).fit(points[mask])`.

    Neighbours are points within distance <= eps, the point itself included in the min_samples
    count. Clusters are numbered 0, 1, ... in order of their lowest core-point index; a border
    point (not core, within eps of a core point) takes the lowest cluster label among its core
    neighbours, as sklearn's sequential sweep does. Masked points are ignored and labelled -1.

    Args:
      points: [N, 3] float.
      mask: [N] bool, True = real point.
      eps: scalar float > 0, may be traced.
      min_samples: scalar int >= 1, may be traced.

    Returns:
      int32 [N] cluster labels, -1 for noise and masked points.

    Raises:
      ValueError: bad shapes or dtypes; concrete eps not a finite number > 0 or min_samples < 1;
        (eager) NaN/inf in a valid point.
    """
    # The same ranges as PlannerConfig.dbscan_eps / dbscan_min_samples.
    validation.check_range("eps", eps, 0.0, low_open=True)
    validation.check_range("min_samples", min_samples, 1)
    points = validation.check_points("points", points)
    mask = validation.check_mask("mask", mask, points.shape[0], min_valid=0)
    validation.check_finite("points", points, mask)
    return dbscan_unchecked(points, mask, eps, min_samples)


def largest_cluster(labels: jax.Array) -> jax.Array:
    """[N] bool mask of the most populated cluster (ties: lowest label); all False if none."""
    n = labels.shape[0]
    sizes = jnp.zeros((n,), jnp.int32).at[jnp.where(labels >= 0, labels, n)].add(1, mode="drop")
    best = jnp.argmax(sizes)
    return (labels == best) & (sizes[best] > 0)


def target_region(points, affordance, mask, config) -> tuple[jax.Array, jax.Array]:
    """High-affordance points and the target cluster C* (docs/spec.md#7.1).

    H = {i valid : z_i >= percentile_q(z over valid points)}; C* is the largest DBSCAN cluster of H,
    or H itself when DBSCAN finds no cluster. Non-finite affordances count as 0 under `jit` (the
    eager entry point `plan` rejects them). With `config.target_capacity`, DBSCAN runs on H
    compacted to that many slots (index order kept, so the labels are the same), O(capacity^2)
    instead of O(N^2); see `high_overflow`.

    Args:
      points: [N, 3] float32.
      affordance: [N] float32.
      mask: [N] bool.
      config: `PlannerConfig`.

    Returns:
      (high [N] bool, target [N] bool).
    """
    z = jnp.where(mask & jnp.isfinite(affordance), affordance, 0.0)
    high = mask & (z >= masked_percentile(z, mask, config.percentile))
    capacity = config.target_capacity
    if capacity is None or capacity >= points.shape[0]:
        labels = dbscan_unchecked(points, high, config.dbscan_eps, config.dbscan_min_samples)
    else:
        idx = jnp.nonzero(high, size=capacity, fill_value=points.shape[0])[0]
        slots = idx < points.shape[0]
        compact = dbscan_unchecked(points[jnp.minimum(idx, points.shape[0] - 1)], slots,
                                   config.dbscan_eps, config.dbscan_min_samples)
        labels = jnp.full(points.shape[:1], -1, jnp.int32).at[idx].set(compact, mode="drop")
    cluster = largest_cluster(labels)
    return high, jnp.where(jnp.any(cluster), cluster, high)


def high_overflow(high: jax.Array, config) -> jax.Array:
    """bool []: H has more points than `config.target_capacity`, so DBSCAN saw only the first
    `target_capacity` of them (always False without a capacity)."""
    if config.target_capacity is None or config.target_capacity >= high.shape[0]:
        return jnp.bool_(False)
    return jnp.sum(high) > config.target_capacity
