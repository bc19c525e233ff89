"""Planner sweeps on the benchmark's outcome tables: a setting costs a planner call and a lookup.

The outcome folder (`DIR/outcomes.npz`, `DIR/meta.json`, `planner.bench.outcomes`) holds, per
episode e, the planner's inputs from the initial view and the outcome of every recorded view r
(`ap[e, r]`, `top_correct[e, r]`, ...). A setting k is scored by
`best_index[k, e] = plan(scene_e, views_e, setting_k).best_index` (over the views but the
initial one, as the policies choose) and
`per_episode[k, e] = table[e, best_index[k, e]]`.

A sweep varies one planner's config, a traced pytree (`PlannerConfig` or `TaskNBVConfig`): its K
settings are one config with [K] arrays in the swept fields (`setting_configs`), vmapped over
(`planner.config.sweep_axes`), and every setting's view scores [K, R] of an episode give its
best view (`choose`). Affordance-VP's fields are named as in `PlannerConfig`; its scores are
-L_nbv, ties to the lowest view index. Settings are split into loss settings (the fields that
change the target region or the occlusion query) and weights (w1, w2): the view losses are
computed once per episode and loss setting, and every weight setting costs only a weighted sum.
Task-NBV's weights are `task_<field>` (`TASK_PREFIX`: task_w_rear, task_w_unknown); its scores
are `task_nbv_scores` of the terms that the build stored per view (`task_gains [E, 2, R]`), so
a setting costs a weighted sum, ties broken at random (seeded, `tie_priority`).

Episodes run `chunk` at a time in one jitted call, sharded over the local devices
(`jax.sharding`; under `jax.distributed` the same code sees every process's devices). The chunk
is capped at the table's episodes and so that one call's estimated memory (`episode_bytes`)
stays under `CALL_BYTES`; a chunk changes no result. A sweep whose one episode is estimated
above the device's memory (`memory_bytes`) is refused before any work.
"""

from __future__ import annotations

import functools
import itertools
import math
import os
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxgrasp.files import write_atomic
from planner import pipeline, task_nbv
from planner.bench.outcomes import Benchmark, headline_table
from planner.bench.results import bootstrap_interval
from planner.config import (
    COMPILER_OPTIONS,
    OCCLUSION_FIELDS,
    TARGET_FIELDS,
    WEIGHT_FIELDS,
    PlannerConfig,
    sweep_axes,
)
from planner.losses import combine
from planner.scene import Scene
from planner.task_nbv import TaskGains, TaskNBVConfig, task_nbv_scores

#: The tables a sweep may score by; the default (None) is the folder's headline
#: (`outcomes.headline_table`: the network frontend's `ap_net` unless built with a mesh rule).
OBJECTIVES = ("ap_net", "ap_gt_both", "ap_gt", "ap", "top_correct", "ap_fixed",
              "top_correct_fixed")
#: A sweep field `task_<field>` sets `TaskNBVConfig.<field>`; the others name `PlannerConfig`'s.
TASK_PREFIX = "task_"
SWEEP_FIELDS = TARGET_FIELDS + OCCLUSION_FIELDS + WEIGHT_FIELDS + tuple(
    TASK_PREFIX + f for f in task_nbv.WEIGHT_FIELDS)
#: Settings a grid may hold, over all its fields (`grid_settings`): its arrays and each episode's
#: [K, R] losses grow with it.
MAX_GRID_SETTINGS = 1_000_000
#: Estimated memory (bytes) one jitted sweep call may take (`chunk_size`).
CALL_BYTES = 1 << 30


def parse_grid(spec: str) -> tuple[str, np.ndarray]:
    """'field=start:stop:count' -> (field, values [count]), both ends included."""
    field, sep, rng = spec.partition("=")
    field = field.strip()
    if not sep:
        raise ValueError(f"--grid {spec!r}: expected FIELD=START:STOP:COUNT")
    check_fields([field])
    parts = rng.split(":")
    try:
        start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
        if len(parts) != 3:
            raise IndexError
    except (ValueError, IndexError):
        raise ValueError(f"--grid {spec!r}: expected FIELD=START:STOP:COUNT with numbers, "
                         "e.g. w1=0:1:21") from None
    if math.isnan(start) or math.isnan(stop) or count < 1 or (count == 1 and start != stop):
        raise ValueError(f"--grid {spec!r}: empty or NaN range (count >= 1, finite ends; a "
                         "count of 1 needs start == stop)")
    if count > MAX_GRID_SETTINGS:
        raise ValueError(f"--grid {spec!r}: {count} values, more than the {MAX_GRID_SETTINGS} "
                         "settings a grid may hold")
    values = np.linspace(start, stop, count)
    check_field_range(field, values)
    return field, values


def config_field(field: str) -> tuple[type, str]:
    """(the config class, its field) that a sweep field sets: `task_<field>` Task-NBV's, the
    others Affordance-VP's."""
    if field.startswith(TASK_PREFIX):
        return TaskNBVConfig, field[len(TASK_PREFIX):]
    return PlannerConfig, field


def setting_configs(fields, settings) -> PlannerConfig | TaskNBVConfig:
    """The settings [K, F] of `fields` as one config with [K] arrays in those fields (the others
    at their defaults), range-checked, naming the field (`TaskNBVConfig.w_rear: ...`).

    Raises:
      ValueError: a value out of range, or fields of both planners (a sweep varies one).
    """
    kinds = {config_field(f)[0] for f in fields}
    if len(kinds) > 1:
        task = ", ".join(TASK_PREFIX + f for f in task_nbv.WEIGHT_FIELDS)
        raise ValueError(f"fields {list(fields)}: a sweep varies Task-NBV's weights ({task}) or "
                         "Affordance-VP's fields, not both")
    kind = kinds.pop() if kinds else PlannerConfig
    settings = np.asarray(settings, np.float64).reshape(len(settings), len(fields))
    return kind(**{config_field(f)[1]: settings[:, i] for i, f in enumerate(fields)})


def check_field_range(field: str, values) -> None:
    """Range checks of a sweep field's values, naming the field."""
    setting_configs([field], np.reshape(values, (-1, 1)))


def check_fields(fields) -> None:
    """Raises ValueError for a field a sweep cannot vary (unknown, static or unused by `plan`)."""
    for field in fields:
        if field not in SWEEP_FIELDS:
            known = set(PlannerConfig.__dataclass_fields__) | {
                TASK_PREFIX + f for f in TaskNBVConfig.__dataclass_fields__}
            why = "not a traced field that changes plan's choice" if field in known else "unknown"
            raise ValueError(f"field {field!r}: {why}; sweepable fields: "
                             f"{', '.join(SWEEP_FIELDS)}")


def grid_settings(grids: list[tuple[str, np.ndarray]]) -> tuple[list[str], np.ndarray]:
    """(fields [F], settings [K, F]): the product of the grids, last field fastest."""
    fields = [f for f, _ in grids]
    if len(set(fields)) != len(fields):
        raise ValueError(f"--grid: a field appears twice in {fields}")
    size = math.prod(len(v) for _, v in grids)
    if size > MAX_GRID_SETTINGS:
        raise ValueError(f"--grid: {' x '.join(str(len(v)) for _, v in grids)} = {size} settings, "
                         f"more than the {MAX_GRID_SETTINGS} a grid may hold")
    settings = np.array(list(itertools.product(*(v for _, v in grids))), np.float64)
    return fields, settings.reshape(-1, len(fields))


def episode_scenes(arrays: dict, rows) -> tuple[Scene, np.ndarray]:
    """(the `Scene` of the episodes `rows`, their recorded views [..., R, 3]) from the outcome
    tables (`outcomes.ARRAYS` names the scene's arrays by its fields)."""
    return Scene(**{f: arrays[f][rows] for f in Scene._fields}), arrays["view_positions"][rows]


def _split_settings(fields, settings):
    """Loss settings [L, Fl] (unique), their field names, weights [K, 2] and loss index [K]."""
    loss_fields = tuple(f for f in fields if f not in WEIGHT_FIELDS)
    cols = [fields.index(f) for f in loss_fields]
    loss_values, loss_index = np.unique(settings[:, cols], axis=0, return_inverse=True)
    default = PlannerConfig()
    weights = np.stack([settings[:, fields.index(w)] if w in fields
                        else np.full(len(settings), getattr(default, w)) for w in WEIGHT_FIELDS],
                       axis=1)
    return loss_fields, loss_values, weights, loss_index.reshape(-1)


class VPSettings(NamedTuple):
    """Affordance-VP's K settings in a sweep, a pytree.

    Attributes:
      config: the planner's config (its target capacity widened on an overflow).
      loss_values: loss field -> its [L] values (the unique loss settings).
      weights: [K, 2] (w1, w2) of each setting.
      loss_index: [K] int32, each setting's loss setting.
    """

    config: PlannerConfig
    loss_values: dict
    weights: jax.Array
    loss_index: jax.Array


def vp_scores(episode, settings: VPSettings):
    """(scores [K, R] = -L_nbv of one episode's views at every setting, whether H overflowed
    the target capacity): the losses once per loss setting, then a weighted sum per setting.

    Args:
      episode: (`Scene`, views [R, 3]).
    """
    scene, views = episode
    configs = settings.config.replace(**settings.loss_values)
    plan = pipeline.plan_unchecked
    if settings.loss_values:
        plan = jax.vmap(plan, in_axes=(None, None, sweep_axes(configs, *settings.loss_values)))
    res = plan(scene, views, configs)
    losses = jax.tree.map(lambda x: x if settings.loss_values else x[None], res.losses)
    i, w = settings.loss_index, settings.weights
    total = combine(losses.orient[i], losses.occ[i], losses.elev[i], w[:, :1], w[:, 1:])
    return -total, jnp.any(res.target_overflow)


def task_scores(gains, configs: TaskNBVConfig):
    """(scores [K, R] of one episode's views at every setting, False): `task_nbv_scores` of the
    terms the build stored (`gains` [2, R]: rear, unknown), vmapped over `configs`, whose
    weights are [K]. Nothing is recomputed, so nothing overflows."""
    terms = TaskGains(rear=gains[0], unknown=gains[1])
    score = jax.vmap(task_nbv_scores, in_axes=(None, sweep_axes(configs, *task_nbv.WEIGHT_FIELDS)))
    return score(terms, configs), jnp.bool_(False)


def choose(scores, first, priority):
    """best [K] int32: per setting, the view of the highest score (`scores` [K, R]) among the
    eligible ones (not the initial view `first` [], not NaN), ties to the lowest `priority` [R]
    (a permutation of the views)."""
    r = jnp.arange(scores.shape[-1])
    scores = jnp.where(jnp.isnan(scores) | (r == first), -jnp.inf, scores)
    top = scores == jnp.max(scores, axis=-1, keepdims=True)
    return jnp.argmin(jnp.where(top, priority, r.size), axis=-1).astype(jnp.int32)


def tie_priority(seed: int, episodes: int, views: int) -> np.ndarray:
    """[E, R] int32: the views in the order that breaks ties between the best (`choose`), drawn
    uniformly at random from `seed`: a uniform draw per view, the highest first."""
    draw = np.random.default_rng(seed).random((episodes, views))
    return np.argsort(np.argsort(-draw, axis=-1, kind="stable"), axis=-1,
                      kind="stable").astype(np.int32)


@functools.partial(jax.jit, static_argnames=("scores",), compiler_options=COMPILER_OPTIONS)
def _sweep_chunk(episodes, initial, priority, settings, scores):
    """best_index [B, K], overflow [B] (H exceeded the target capacity) of B episodes, each
    episode's views scored by `scores(episode, settings)` (`vp_scores`, `task_scores`); the
    initial view [B] is never chosen (as the policies choose among the views not taken)."""
    def one(episode, first, order):
        values, overflow = scores(episode, settings)
        return choose(values, first, order), overflow

    return jax.vmap(one)(episodes, initial, priority)


def episode_bytes(n: int, m: int, r: int, capacity: int | None, loss_settings: int,
                  settings: int) -> int:
    """Estimated peak memory (bytes) of one episode of `_sweep_chunk`: per loss setting, the
    planner's [T, T] DBSCAN matrices (T = capacity or n), its [R, N] per-view terms and a fixed
    overhead; per setting, its [R] losses. An upper bound of XLA:CPU's buffers (measured with
    `memory_analysis()` at n 64..2048, m 32..512, r 6..64) with ~1.5x to 4x of slack; a rerun
    at a larger target capacity (an overflow) takes more."""
    t = capacity or n
    per_loss = 8 * t * t + 16 * r * n + 64 * (n + m) + 32768
    return loss_settings * per_loss + settings * 12 * r


def memory_bytes() -> int:
    """The memory one sweep call may use at most: the first device's limit where it reports one
    (a GPU), else the machine's physical memory."""
    stats = jax.local_devices()[0].memory_stats() or {}
    if stats.get("bytes_limit"):
        return int(stats["bytes_limit"])
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def chunk_size(chunk: int, episodes: int, devices: int, bytes_per_episode: int) -> int:
    """Episodes per call: `chunk`, at most `episodes` (padding beyond them is wasted work) and
    `CALL_BYTES // bytes_per_episode`, as a multiple of `devices`: at least one episode a device,
    even where that one exceeds `CALL_BYTES` (settings are not split over calls)."""
    cap = min(chunk, episodes, max(CALL_BYTES // max(bytes_per_episode, 1), 1))
    return -(-cap // devices) * devices


class _Sweep(NamedTuple):
    """What `best_indices` runs for one planner.

    Attributes:
      scores: `vp_scores` or `task_scores`: (episode, settings) -> (scores [K, R], overflow []).
      settings: the pytree of the K settings, shared by every episode.
      episodes: rows [B] of the tables -> the pytree of those episodes' inputs.
      priority: [E, R] int32, the order that breaks ties between each listed episode's views.
      bytes: estimated memory of one episode (`episode_bytes`); `what`: its settings, in words.
    """

    scores: Callable
    settings: Any
    episodes: Callable
    priority: np.ndarray
    bytes: int
    what: str


def _vp_sweep(outcomes: Benchmark, fields, settings, config: PlannerConfig,
              count: int) -> _Sweep:
    """Affordance-VP's part: the planner on each of `count` stored scenes, ties to the lowest
    view."""
    a = outcomes.tables
    n, m, r = a["points"].shape[1], a["obstacles"].shape[1], a["view_positions"].shape[1]
    loss_fields, loss_values, weights, loss_index = _split_settings(list(fields), settings)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    shared = VPSettings(
        config.replace(view_devices=1),   # the episodes are already spread over the devices
        {f: f32(loss_values[:, i]) for i, f in enumerate(loss_fields)}, f32(weights),
        jnp.asarray(loss_index, jnp.int32))
    return _Sweep(vp_scores, shared, lambda rows: episode_scenes(a, rows),
                  np.broadcast_to(np.arange(r, dtype=np.int32), (count, r)),
                  episode_bytes(n, m, r, config.target_capacity, len(loss_values), len(settings)),
                  f"{len(loss_values)} settings of {', '.join(loss_fields)} x {len(settings)} "
                  "settings")


def _task_sweep(outcomes: Benchmark, configs: TaskNBVConfig, k: int, count: int,
                seed: int) -> _Sweep:
    """Task-NBV's part: its stored terms looked up, ties at random (`tie_priority`); `configs`
    holds K settings."""
    a = outcomes.tables
    if "task_gains" not in a:
        raise ValueError("outcomes.npz: no 'task_gains' array (built before Task-NBV: rebuild it "
                         "with `jaxgrasp benchmark build`)")
    r = a["view_positions"].shape[1]
    weights = {f: jnp.asarray(np.broadcast_to(getattr(configs, f), (k,)), jnp.float32)
               for f in task_nbv.WEIGHT_FIELDS}
    return _Sweep(task_scores, configs.replace(**weights), lambda rows: a["task_gains"][rows],
                  tie_priority(seed, count, r), episode_bytes(0, 0, r, None, 0, k),
                  f"{k} settings")


def best_indices(outcomes: Benchmark, fields, settings, config: PlannerConfig = PlannerConfig(),
                 chunk: int = 8, episodes=None, progress: bool = False,
                 seed: int = 0) -> np.ndarray:
    """best_index [K, E] of every setting [K, F] on every episode (or the listed episode indices).

    One path for both planners (the module docstring): the settings are one config
    (`setting_configs`), each episode's views are scored at every setting (Affordance-VP's
    planner run on the stored scene, or Task-NBV's stored terms looked up) and `choose` takes
    the best (Task-NBV's ties by a draw of `seed`). Exact: a chunk whose high-affordance set H
    overflows `config.target_capacity` is rerun with twice the capacity (or none). `chunk` is
    capped (`chunk_size`) at the table's episodes, not the listed ones, so that calls on parts
    of one table share a compile.
    """
    check_fields(fields)
    configs = setting_configs(fields, settings)
    a = outcomes.tables
    index = np.arange(len(a["ap"])) if episodes is None else np.asarray(episodes)
    if isinstance(configs, TaskNBVConfig):
        run = _task_sweep(outcomes, configs, len(settings), len(index), seed)
    else:
        run = _vp_sweep(outcomes, fields, settings, config, len(index))
    have = memory_bytes()
    if run.bytes > have:
        raise ValueError(f"--grid: one episode of this sweep needs an estimated "
                         f"{run.bytes >> 20} MiB ({run.what}), more than the {have >> 20} MiB "
                         "of memory; sweep fewer values of those fields per run")
    if isinstance(configs, PlannerConfig):
        check_episodes(outcomes, index)
    devices = jax.local_devices()
    mesh = Mesh(np.array(devices), ("episodes",))
    chunk = chunk_size(chunk, len(a["ap"]), len(devices), run.bytes)
    by_episode = NamedSharding(mesh, PartitionSpec("episodes"))
    shared = jax.device_put(run.settings, NamedSharding(mesh, PartitionSpec()))
    out = np.zeros((len(settings), len(index)), np.int32)
    starts = range(0, len(index), chunk)
    if progress:
        from tqdm import tqdm
        starts = tqdm(starts, desc="sweep", unit="chunk")
    for start in starts:
        count = min(chunk, len(index) - start)
        listed = np.concatenate([np.arange(start, start + count),
                                 np.full(chunk - count, start)])    # padded to the chunk
        rows = index[listed]
        inputs = jax.device_put((run.episodes(rows), np.asarray(a["initial_index"][rows],
                                                                np.int32), run.priority[listed]),
                                by_episode)
        now = shared
        while True:
            best, overflow = _sweep_chunk(*inputs, now, scores=run.scores)
            if not bool(jnp.any(overflow)):
                break
            # Only the planner (`vp_scores`) can overflow its target capacity.
            doubled = 2 * now.config.target_capacity
            now = now._replace(config=now.config.replace(
                target_capacity=doubled if doubled < a["points"].shape[1] else None))
        out[:, start:start + count] = np.asarray(best)[:count].T
    return out


def check_episodes(outcomes: Benchmark, index) -> None:
    """`plan`'s value checks on each listed episode, naming the first bad one."""
    for e in index:
        try:
            pipeline.check_scene_values(*episode_scenes(outcomes.tables, e))
        except ValueError as err:
            raise ValueError(f"outcomes.npz: episode {e}: {err}") from None


def default_target_capacity(fields, settings, n: int) -> int | None:
    """A target capacity that holds H at the lowest swept percentile (+ slack for ties)."""
    q = settings[:, list(fields).index("percentile")].min() if "percentile" in fields else 90.0
    capacity = int(math.ceil(n * (100.0 - q) / 100.0)) + 16
    return None if capacity >= n else capacity


def objective_table(outcomes: Benchmark, objective: str | None = None) -> str:
    """The table a sweep scores by: `objective` (one of `OBJECTIVES`), or the folder's headline
    (`planner.bench.outcomes.headline_table`) when None; ValueError naming --objective when it is
    unknown, or absent or all NaN in the folder (the network's AP of a folder built without the
    network frontend)."""
    name = headline_table(outcomes.meta) if objective is None else objective
    if name not in OBJECTIVES:
        raise ValueError(f"--objective {name!r}: expected one of {', '.join(OBJECTIVES)}")
    if name not in outcomes.tables:
        raise ValueError(f"outcomes.npz: no '{name}' array for --objective {name}")
    if not np.isfinite(outcomes.tables[name]).any():
        raise ValueError(f"--objective {name}: the folder's {name!r} is NaN throughout (built "
                         "without the network frontend); choose ap_gt_both or ap_gt")
    return name


def score(outcomes: Benchmark, best_index: np.ndarray, objective: str | None = None,
          episodes=None):
    """per_episode [K, E]: the objective's table (`objective_table`: the folder's headline by
    default) at each setting's chosen view."""
    table = outcomes.tables[objective_table(outcomes, objective)].astype(np.float64)
    index = np.arange(len(table)) if episodes is None else np.asarray(episodes)
    return table[index[None, :], best_index]


def top_settings_table(outcomes: Benchmark, fields, settings, per_episode, top: int = 5,
                       episodes=None) -> str:
    """The `top` settings by mean objective, with per-pair means and 95 % bootstrap intervals."""
    pairs = outcomes.meta["pairs"]
    index = np.arange(len(outcomes.tables["pair"])) if episodes is None else np.asarray(episodes)
    pair = outcomes.tables["pair"][index]
    objective = per_episode.mean(axis=1)
    order = np.argsort(-objective, kind="stable")[:top]
    names = [str(p) if not isinstance(p, (list, tuple)) else ":".join(map(str, p)) for p in pairs]
    lines = ["rank  " + "  ".join(f"{f:>10}" for f in fields) + "   mean [95% CI]          "
             + "  ".join(f"{n:>14}" for n in names)]
    for rank, k in enumerate(order, 1):
        mean, lo, hi, _ = bootstrap_interval(per_episode[k])
        cells = []
        for p in range(len(names)):
            sel = per_episode[k, pair == p]
            cells.append(f"{sel.mean():.3f}±{_half_width(sel):.3f}" if len(sel) else "-")
        lines.append(
            f"{rank:4}  "
            + "  ".join(f"{v:10.4g}" for v in settings[k])
            + f"   {mean:.4f} [{lo:.4f}, {hi:.4f}]  "
            + "  ".join(f"{c:>14}" for c in cells)
        )
    return "\n".join(lines)


def _half_width(values):
    interval = bootstrap_interval(values, resamples=500)
    return (interval.hi - interval.lo) / 2


def heatmap(path, fields, settings, objective) -> bool:
    """PNG of the objective over (w1, w2) (max over other fields), with the paper's (0.6, 0.2)
    and the best setting marked; False (no file) when the sweep does not vary both weights."""
    if "w1" not in fields or "w2" not in fields:
        return False
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w1, w2 = settings[:, fields.index("w1")], settings[:, fields.index("w2")]
    u1, u2 = np.unique(w1), np.unique(w2)
    grid = np.full((len(u2), len(u1)), -np.inf)
    np.maximum.at(grid, (np.searchsorted(u2, w2), np.searchsorted(u1, w1)), objective)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis",
                      extent=_extent(u1) + _extent(u2))
    fig.colorbar(image, ax=ax, label="objective (mean over episodes)")
    best = int(np.argmax(objective))
    ax.plot(0.6, 0.2, "w*", ms=14, mec="k", label="paper (0.6, 0.2)")
    ax.plot(w1[best], w2[best], "ro", ms=9, mec="k",
            label=f"best ({w1[best]:.3g}, {w2[best]:.3g}): {objective[best]:.4f}")
    ax.set_xlabel("w1 (occlusion)")
    ax.set_ylabel("w2 (elevation)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    try:
        write_atomic(path, lambda f: fig.savefig(f, dpi=120, format="png"))
    finally:
        plt.close(fig)
    return True


def _extent(values):
    step = (values[-1] - values[0]) / max(len(values) - 1, 1) or 1.0
    return [values[0] - step / 2, values[-1] + step / 2]
