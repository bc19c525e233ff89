"""Occupancy voxel grids and the information gain of candidate views (docs/spec.md#10).

The voxel-IG planners' API (in `planner.__all__`): an `OccupancyGrid` holds log-odds over a cube
around the target (`empty_grid`), integrated from depth images (`integrate_depth`, with the
camera's `DepthCamera` from `depth_camera`); `view_gains` scores candidate views by ray-marching
each camera's subsampled pixel grid through it: occupancy entropy (Isler et al. 2016), the same
weighted by the affordance field (`affordance_weights`), and rear-side voxels. Both are jitted,
and the per-view gains are vmapped over candidate views, so scoring R views costs one call. The
other functions are the steps of one view, used through this module.

Integration is projective (as TSDF fusion in VGN): each voxel centre is projected into the depth
image; a centre in front of the measured depth (by more than half a voxel diagonal) is a miss, one
within that band a hit, one behind it is not updated. A pixel without a return (nothing within
the camera's range) makes every voxel on its ray a miss. This updates each voxel at most once per
view, which the fixed-step ray traversal of an octomap only approximates.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxgrasp import chunking
from jaxgrasp.geometry import look_at_rotation
from jaxgrasp.validation import check_range
from planner import sharding
from planner.config import COMPILER_OPTIONS

P_HIT, P_MISS, P_MIN, P_MAX = 0.7, 0.4, 0.12, 0.97
#: OctoMap's threshold (docs/spec.md#10): occupied p > 0.5, free p < 0.5; unknown means never
#: updated (log-odds exactly 0, the prior), so that one depth view already makes its surface
#: occupied and the space behind it unknown.
OCCUPIED_P = 0.5
#: Views vmapped together by `per_view`: their ray samples ([views, Q, K] per voxel table) stay
#: in cache, where one vmap over all R views streams them through memory.
VIEWS_PER_STEP = 8


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


class OccupancyGrid(NamedTuple):
    """An occupancy grid.

    Attributes:
      log_odds: [S, S, S] float32, log(p / (1 - p)) per voxel (0 = prior p 0.5); axis order x, y, z.
      origin: [3] float32, the lower corner of voxel (0, 0, 0).
      voxel: [] float32, the voxel edge in metres.
    """

    log_odds: jax.Array
    origin: jax.Array
    voxel: jax.Array


class DepthCamera(NamedTuple):
    """Pinhole intrinsics of the depth images as traced scalars (so new cameras never
    recompile), in pixels: `world.camera.Intrinsics` as a pytree."""

    fx: jax.Array
    fy: jax.Array
    cx: jax.Array
    cy: jax.Array
    width: jax.Array
    height: jax.Array


def depth_camera(intr) -> DepthCamera:
    """`DepthCamera` of a `jaxgrasp.world.camera.Intrinsics`."""
    return DepthCamera(*(jnp.float32(getattr(intr, k)) for k in DepthCamera._fields))


def empty_grid(centre, size: int = 40, extent: float = 0.4) -> OccupancyGrid:
    """A `size`^3 grid of prior voxels over the cube of side `extent` centred on `centre` [3]."""
    voxel = extent / size
    origin = jnp.asarray(centre, jnp.float32) - 0.5 * extent
    return OccupancyGrid(jnp.zeros((size,) * 3, jnp.float32), origin, jnp.float32(voxel))


def voxel_centres(grid: OccupancyGrid) -> jax.Array:
    """[S, S, S, 3] centres of the voxels."""
    s = grid.log_odds.shape[0]
    i = jnp.arange(s, dtype=jnp.float32) + 0.5
    ijk = jnp.stack(jnp.meshgrid(i, i, i, indexing="ij"), -1)
    return grid.origin + grid.voxel * ijk


def probability(grid: OccupancyGrid) -> jax.Array:
    """[S, S, S] occupancy probability."""
    return jax.nn.sigmoid(grid.log_odds)


@jax.jit
def integrate_depth(grid: OccupancyGrid, depth: jax.Array, pose: jax.Array,
                    cam: DepthCamera) -> OccupancyGrid:
    """The grid after one depth image.

    Args:
      grid: the `OccupancyGrid`.
      depth: [H, W] float32 camera z in metres, 0 where nothing was hit.
      pose: [4, 4] camera-to-world pose (OpenCV axes).
      cam: its `DepthCamera`.

    Returns:
      the updated `OccupancyGrid` (log-odds clamped to [logit P_MIN, logit P_MAX]).
    """
    h, w = depth.shape
    local = (voxel_centres(grid) - pose[:3, 3]) @ pose[:3, :3]
    z = local[..., 2]
    safe = jnp.where(z > 0, z, 1.0)
    u = jnp.round(cam.fx * local[..., 0] / safe + cam.cx).astype(jnp.int32)
    v = jnp.round(cam.fy * local[..., 1] / safe + cam.cy).astype(jnp.int32)
    inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    measured = depth[jnp.clip(v, 0, h - 1), jnp.clip(u, 0, w - 1)]
    band = 0.5 * math.sqrt(3.0) * grid.voxel
    hit = inside & (measured > 0) & (jnp.abs(z - measured) <= band)
    miss = inside & ((measured == 0) | (z < measured - band))
    update = jnp.where(hit, _logit(P_HIT), jnp.where(miss, _logit(P_MISS), 0.0))
    log_odds = jnp.clip(grid.log_odds + update, _logit(P_MIN), _logit(P_MAX))
    return grid._replace(log_odds=log_odds)


def entropy(p: jax.Array) -> jax.Array:
    """Binary entropy in nats, 0 at p in {0, 1}."""
    q = jnp.clip(p, 1e-12, 1.0 - 1e-12)
    return -(q * jnp.log(q) + (1.0 - q) * jnp.log(1.0 - q))


class Rays(NamedTuple):
    """Fixed-step samples along the rays of one candidate view.

    Attributes:
      index: [Q, K] int32 flat voxel index of each sample (0 where invalid).
      valid: [Q, K] bool, the sample lies inside the grid.
    """

    index: jax.Array
    valid: jax.Array


def view_rays(position, target, box_lo, box_hi, grid: OccupancyGrid, cam: DepthCamera,
              rays: tuple[int, int] = (32, 24)) -> Rays:
    """The ray samples of a camera at `position` [3] looking at `target` [3].

    Rays: a `rays` = (columns, rows) grid over the image rectangle where the target box
    [box_lo, box_hi] projects (clipped to the image); from where each ray enters the grid cube
    to where it leaves it, one sample per voxel edge length (at the step midpoints).
    """
    s = grid.log_odds.shape[0]
    rot = look_at_rotation(position, target)
    lo, hi = jnp.asarray(box_lo), jnp.asarray(box_hi)
    corners = jnp.stack(jnp.meshgrid(*jnp.stack([lo, hi], 1), indexing="ij"), -1).reshape(-1, 3)
    local = (corners - position) @ rot
    z = jnp.maximum(local[:, 2], 1e-6)
    u, v = cam.fx * local[:, 0] / z + cam.cx, cam.fy * local[:, 1] / z + cam.cy
    u0, u1 = jnp.clip(u.min(), 0, cam.width - 1), jnp.clip(u.max(), 0, cam.width - 1)
    v0, v1 = jnp.clip(v.min(), 0, cam.height - 1), jnp.clip(v.max(), 0, cam.height - 1)
    fu = (jnp.arange(rays[0]) + 0.5) / rays[0]
    fv = (jnp.arange(rays[1]) + 0.5) / rays[1]
    uu, vv = jnp.meshgrid(u0 + fu * (u1 - u0), v0 + fv * (v1 - v0), indexing="xy")
    dirs = jnp.stack([(uu.ravel() - cam.cx) / cam.fx, (vv.ravel() - cam.cy) / cam.fy,
                      jnp.ones(uu.size)], -1) @ rot.T
    dirs = dirs / jnp.linalg.norm(dirs, axis=-1, keepdims=True)
    # Slab intersection with the grid cube.
    g_lo, g_hi = grid.origin, grid.origin + s * grid.voxel
    safe = jnp.where(jnp.abs(dirs) > 1e-9, dirs, 1e-9)
    t_a, t_b = (g_lo - position) / safe, (g_hi - position) / safe
    t_in = jnp.maximum(jnp.minimum(t_a, t_b).max(-1), 0.0)
    t_out = jnp.maximum(t_a, t_b).min(-1)
    steps = int(math.ceil(math.sqrt(3.0) * s)) + 1
    t = t_in[:, None] + (jnp.arange(steps) + 0.5) * grid.voxel
    # Coordinate by coordinate: [Q, K] arrays vectorise, [Q, K, 3] ones do not (minor axis 3).
    valid = t < t_out[:, None]
    flat = jnp.zeros(t.shape, jnp.int32)
    for k in range(3):
        point = position[k] + t * dirs[:, k, None]
        c = jnp.floor((point - grid.origin[k]) / grid.voxel).astype(jnp.int32)
        valid &= (c >= 0) & (c < s)
        flat = flat * s + c
    return Rays(jnp.where(valid, flat, 0), valid)


def visibility(p: jax.Array) -> jax.Array:
    """[Q, K] P_v(x_k) = prod_{i<k} (1 - p(x_i)) along each ray of sample probabilities [Q, K]."""
    free = jnp.cumprod(1.0 - p, axis=-1)
    return jnp.concatenate([jnp.ones_like(free[:, :1]), free[:, :-1]], axis=-1)


def samples(rays: Rays, *tables) -> tuple[jax.Array, ...]:
    """The voxel tables [S^3] (float or bool) at the ray samples, each [Q, K] float32, 0 where
    invalid: one gather of the tables stacked (XLA:CPU gathers C values at an index about as
    fast as one)."""
    table = jnp.stack([jnp.asarray(t, jnp.float32) for t in tables], -1)
    values = jnp.where(rays.valid[..., None], table[rays.index], 0.0)
    return tuple(jnp.moveaxis(values, -1, 0))


def first_occupied(rays: Rays, occupied) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(first [Q] the step of each ray's first occupied sample, hit [Q] bool: there is one past
    the first step, before [Q] int32 the voxel of the sample just before it) of occupied [Q, K]
    bool (valid samples only)."""
    first = jnp.argmax(occupied, axis=-1)
    q = jnp.arange(occupied.shape[0])
    return first, occupied.any(-1) & (first > 0), rays.index[q, jnp.maximum(first - 1, 0)]


def distinct(index, counted) -> tuple[jax.Array, jax.Array]:
    """(key [Q] int32: the counted entries of the voxel indices index [Q] sorted, then int32 max
    for the others; new [Q] bool: key holds a counted index not met before it). Sorting Q indices
    per view costs less than marking them in an [S^3] array per view."""
    none = jnp.iinfo(jnp.int32).max
    key = jnp.sort(jnp.where(counted, index, none))
    new = jnp.concatenate([jnp.ones(1, bool), key[1:] != key[:-1]]) & (key < none)
    return key, new


def _entropy_sum(p, w) -> jax.Array:
    """sum over rays and samples of P_v(x) H(x) w(x), from samples p, w [Q, K]."""
    return jnp.sum(visibility(p) * entropy(p) * w)


def entropy_gain(rays: Rays, prob_flat, weight_flat) -> jax.Array:
    """Occupancy-entropy IG of one view: sum over rays and samples of P_v(x) H(x) w(x).

    Args:
      rays: its `Rays`.
      prob_flat: [S^3] occupancy probability.
      weight_flat: [S^3] voxel weights (1 inside the target box and 0 outside for Isler et al.'s
        gain; times the affordance field for the affordance-weighted one).
    """
    return _entropy_sum(*samples(rays, prob_flat, weight_flat))


def _rear_count(rays: Rays, log_odds, in_box) -> jax.Array:
    """`rear_side_gain` from the samples log_odds, in_box [Q, K] (0 where invalid)."""
    q = jnp.arange(log_odds.shape[0])
    first, hit, index = first_occupied(rays, rays.valid & (log_odds > _logit(OCCUPIED_P)))
    before = jnp.maximum(first - 1, 0)
    counted = (hit & rays.valid[q, before] & (log_odds[q, before] == 0.0)
               & (in_box[q, before] > 0))
    return jnp.sum(distinct(index, counted)[1]).astype(jnp.float32)


def rear_side_gain(rays: Rays, log_odds_flat, in_box_flat) -> jax.Array:
    """Rear-side voxel IG of one view (the variant of active_grasp, docs/spec.md#10): each ray
    stops at its first occupied voxel; the view gains the distinct voxels inside the target box
    that are unknown (never updated) and are the ray's last sample before that voxel, the rear side
    of a surface seen before, met from behind. Rays without an occupied voxel count nothing.

    Args:
      rays: the view's `Rays`.
      log_odds_flat: [S^3] the grid's log-odds (`OccupancyGrid.log_odds` flattened).
      in_box_flat: [S^3] bool, voxel inside the target box.
    """
    return _rear_count(rays, *samples(rays, log_odds_flat, in_box_flat))


def in_box(grid: OccupancyGrid, box_lo, box_hi) -> jax.Array:
    """[S^3] bool, voxel centre inside the box [box_lo, box_hi]."""
    c = voxel_centres(grid).reshape(-1, 3)
    return jnp.all((c >= box_lo) & (c <= box_hi), -1)


@functools.partial(jax.jit, static_argnames=("chunk", "support"))
def affordance_weights(grid: OccupancyGrid, points, affordance, mask, sigma, chunk: int = 4096,
                       support: int = 256) -> jax.Array:
    """[S^3] affordance field at the voxel centres: max_j z_j exp(-|x - x_j|^2 / (2 sigma^2)) over
    the `support` valid points [N, 3] of highest z [N], z scaled to a maximum of 1 (all 0 when
    none is positive). Voxels go `chunk` at a time, so memory is O(chunk * support)."""
    kernels, z = field_support(points, affordance, mask, support)
    centres = voxel_centres(grid).reshape(-1, 3)
    count = centres.shape[0]
    pad = -count % chunk
    centres = jnp.concatenate([centres, jnp.zeros((pad, 3), centres.dtype)])
    return jax.lax.map(lambda c: field_at(c, kernels, z, sigma),
                       centres.reshape(-1, chunk, 3)).reshape(-1)[:count]


def field_support(points, affordance, mask, support: int):
    """The kernels of the affordance field: the `support` valid points [K, 3] of highest z and
    their z [K], scaled to a maximum of 1 (the max over kernels is set by the high-affordance
    points, so the others are dropped)."""
    z = jnp.where(mask, affordance, 0.0)
    z = z / jnp.maximum(z.max(), 1e-12)
    z, top = jax.lax.top_k(z, min(support, z.shape[0]))
    return points[top], z


def field_at(query, kernels, z, sigma) -> jax.Array:
    """[Q] the field at query points [Q, 3]: max_j z_j exp(-|x - k_j|^2 / (2 sigma^2))."""
    # Coordinate by coordinate: [Q, K] arrays vectorise, [Q, K, 3] ones do not (minor axis 3).
    d2 = sum(jnp.square(query[:, k, None] - kernels[None, :, k]) for k in range(3))
    return jnp.max(z * jnp.exp(-d2 / (2 * sigma ** 2)), -1)


class ViewGains(NamedTuple):
    """The information gains of candidate views, each [R] float32 (higher is better).

    Attributes:
      entropy: occupancy-entropy IG over the target box (`entropy_gain`, weights 1).
      weighted_entropy: the same with each voxel weighted by the affordance field.
      rear_side: rear-side voxel IG (`rear_side_gain`).
    """

    entropy: jax.Array
    weighted_entropy: jax.Array
    rear_side: jax.Array


def per_view(one, positions, *args, chunk: int):
    """`one(position [3], *args)` for positions [V, 3], vmapped over `chunk` views at a time
    (`lax.map` over chunks, the last one filled): the ray samples of a chunk stay in cache, and
    every view goes through the one [chunk] program whatever V is, so its result does not depend
    on how the views are split (`planner.sharding.split_views`)."""
    chunks, _ = chunking.to_chunks(positions, chunk)
    out = jax.lax.map(lambda p: jax.vmap(lambda x: one(x, *args))(p), chunks)
    return chunking.from_chunks(out, positions.shape[0])


#: The voxel tables each gain samples along the rays (`_voxel_tables` builds them).
GAIN_TABLES = {"entropy": ("prob", "box"), "weighted_entropy": ("prob", "weighted"),
               "rear_side": ("log_odds", "box")}


def _gains_of_views(positions, grid, target, box_lo, box_hi, cam, tables: dict,
                    which: tuple) -> ViewGains:
    """`ViewGains` of positions [V, 3] (the gains in `which`, None for the others) from the voxel
    tables name -> [S^3] (`GAIN_TABLES`), stacked so that one gather samples them all."""
    names = sorted({n for g in which for n in GAIN_TABLES[g]})
    table = [tables[n] for n in names]

    def one(position):
        rays = view_rays(position, target, box_lo, box_hi, grid, cam)
        at = dict(zip(names, samples(rays, *table)))
        out = {"entropy": lambda: _entropy_sum(at["prob"], at["box"]),
               "weighted_entropy": lambda: _entropy_sum(at["prob"], at["weighted"]),
               "rear_side": lambda: _rear_count(rays, at["log_odds"], at["box"])}
        return tuple(out[g]() for g in which)

    values = dict(zip(which, per_view(one, positions, chunk=VIEWS_PER_STEP)))
    return ViewGains(*(values.get(g) for g in ViewGains._fields))


@functools.partial(jax.jit, static_argnames=("devices", "which"),
                   compiler_options=COMPILER_OPTIONS)
def view_gains(grid: OccupancyGrid, positions, target, box_lo, box_hi, cam: DepthCamera,
               weight_flat, devices: int = 1, which: tuple = ViewGains._fields) -> ViewGains:
    """Entropy, weighted-entropy and rear-side gains of every candidate position [R, 3].

    Args:
      grid: the `OccupancyGrid` of the views so far.
      positions: [R, 3] camera centres; target [3] the point they look at.
      box_lo, box_hi: [3] the target box (the gains count voxels inside it only).
      cam: the candidate cameras' `DepthCamera`.
      weight_flat: [S^3] affordance weights for the weighted gain (`affordance_weights`).
      devices: static, the number of local devices the views are split over
        (`planner.sharding.split_views`; the gains are bitwise unchanged), >= 1.
      which: static, the `ViewGains` fields to compute (the others are None): a policy that
        needs one gain samples only its tables (the rear-side gain alone costs about 40 % of
        all three); each gain is bitwise the same whatever else is computed.

    Returns:
      `ViewGains`.

    Raises:
      ValueError: `devices` below 1 or above the local device count (named `view_gains.devices`),
        or `which` empty or naming no gain (named `view_gains.which`).
    """
    check_range("view_gains.devices", devices, 1, integer=True)
    if not which or not set(which) <= set(ViewGains._fields) or len(set(which)) != len(which):
        raise ValueError(f"view_gains.which: expected distinct names among {ViewGains._fields}, "
                         f"got {which!r}")
    prob = probability(grid).reshape(-1)
    box = in_box(grid, box_lo, box_hi)
    tables = {"prob": prob, "box": box, "weighted": box * weight_flat,
              "log_odds": grid.log_odds.reshape(-1)}
    query = functools.partial(_gains_of_views, which=tuple(which))
    return sharding.split_views(query, positions, grid, target, box_lo, box_hi, cam, tables,
                                devices=devices, setting="view_gains.devices")
