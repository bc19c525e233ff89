"""`jaxgrasp benchmark build`: episodes, every recorded view's outcome, and the policies' choices.

    benchmark = build_benchmark('runs/bench', BuildSettings.quick())   # -> Benchmark
    benchmark.tables['ap']                                             # [E, R]

Per episode (`jaxgrasp.world.episode`): the initial view and each recorded view r are fused
(initial + r); on each fused target cloud grasps are sampled (`sample_grasps_on_cloud`, the paper's
protocol), labelled from the mesh parts, and scored by the model; a fixed set of grasps sampled on
the mesh is scored on the same clouds (the fixed-grasp protocol, which isolates scoring). Then
every policy (`planner.bench.policies`) chooses a first view from the initial observation (n = 2,
looked up in the table) and a second one after fusing it (n = 3, rendered and scored here); the
harness times each decision. Each episode is saved as it finishes (`DIR/episodes/`), so an
interrupted build resumes; `outcomes.npz` is assembled at the end (`planner.bench.outcomes`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
from tqdm import tqdm

from jaxgrasp._checks import check_range
from jaxgrasp.data.clouds import subsample_and_pad
from jaxgrasp.world import camera, catalog, grasps
from jaxgrasp.world import episode as world_episode
from planner import voxels
from planner.bench import outcomes, policies
from planner.bench.scoring import (
    ModelScorer,
    OracleScorer,
    ScoringTask,
    average_precision,
    top_correct,
)

PAPER_PAIRS = ("pan:pour", "watering_can:dispense", "brush:brush", "cup:drink")
SMALL_PART_PAIRS = ("mug:pour", "kettle:pour", "knife:cut", "hammer:hammer")
PAIR_SETS = {"paper": PAPER_PAIRS, "small": SMALL_PART_PAIRS,
             "all": PAPER_PAIRS + SMALL_PART_PAIRS}
KIND = "jaxgrasp view-planning benchmark"


@dataclasses.dataclass(frozen=True)
class BuildSettings:
    """What a benchmark folder is built from (all of it recorded in meta.json).

    Attributes:
      pairs: 'class:task' pairs. episodes: per pair. views: R recorded views per episode.
      seed: every episode seed derives from it. checkpoint: model folder (None: the shipped one);
      oracle: score with `OracleScorer` instead of a model (tests, and a model-free upper bound).
      image_scale: of the 640x480 camera. cloud_grasps, fixed_grasps: per cloud; grasp_contacts:
        first contacts tried per cloud by `sample_grasps_on_cloud`.
      cloud_points, obstacle_points: N and M of the planner inputs.
      grid_size, grid_extent, box_margin: the occupancy grid and the target box padding (m).
    """

    pairs: tuple = PAPER_PAIRS
    episodes: int = 30
    views: int = 48
    seed: int = 0
    checkpoint: str | None = None
    oracle: bool = False
    image_scale: float = 0.4
    cloud_grasps: int = 32
    grasp_contacts: int = 600
    fixed_grasps: int = 32
    cloud_points: int = 2048
    obstacle_points: int = 4096
    grid_size: int = 40
    grid_extent: float = 0.4
    box_margin: float = 0.03

    @staticmethod
    def quick(**kw) -> BuildSettings:
        """The `--quick` variant: 2 episodes per pair, 12 views, 240x180 images."""
        return BuildSettings(**{"episodes": 2, "views": 12, "image_scale": 0.375, **kw})


def parse_pairs(text: str) -> tuple:
    """'paper' / 'small' / 'all' or 'class:task,class:task' -> checked pairs; ValueError naming
    the bad one."""
    if text in PAIR_SETS:
        return PAIR_SETS[text]
    pairs = tuple(p.strip() for p in text.split(",") if p.strip())
    if not pairs:
        raise ValueError(f"--pairs: expected class:task[,class:task...] or one of "
                         f"{sorted(PAIR_SETS)}, got {text!r}")
    for p in pairs:
        if p.count(":") != 1:
            raise ValueError(f"--pairs: {p!r} is not class:task")
        world_episode.check_pair(*p.split(":"))
    return pairs


def check_settings(s: BuildSettings) -> None:
    """ValueError naming the first setting out of range (by its CLI argument where it has one)
    or a bad pair."""
    check_range("--episodes", s.episodes, 1, integer=True)
    check_range("--views", s.views, 2, integer=True)  # a policy needs a view besides the initial
    check_range("--seed", s.seed, 0, integer=True)
    for name in ("cloud_grasps", "grasp_contacts", "cloud_points", "obstacle_points", "grid_size"):
        check_range(f"BuildSettings.{name}", getattr(s, name), 1, integer=True)
    check_range("BuildSettings.fixed_grasps", s.fixed_grasps, 0, integer=True)
    for name in ("image_scale", "grid_extent"):
        check_range(f"BuildSettings.{name}", getattr(s, name), 0, low_open=True)
    check_range("BuildSettings.box_margin", s.box_margin, 0)
    for p in s.pairs:
        world_episode.check_pair(*p.split(":"))


def episode_seed(seed: int, pair: str, k: int) -> int:
    """Stable per (seed, pair, k): independent of which other pairs are built."""
    cls, task = pair.split(":")
    code = [c.name for c in catalog.CLASSES].index(cls) * 100 + catalog.TASKS.index(task)
    return (seed * 10_000 + code) * 1000 + k


def _settings_json(s: BuildSettings) -> dict:
    return {**dataclasses.asdict(s), "pairs": list(s.pairs)}


def prepare_folder(out: Path, s: BuildSettings, model: dict, overwrite: bool) -> None:
    """Creates `out`, resumes a build of the same settings and model, refuses another benchmark
    unless `overwrite` (then only this benchmark's own files are removed)."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: {out} exists and is not a folder")
    meta_path = out / outcomes.META
    if out.is_dir() and any(out.iterdir()):
        same = False
        if meta_path.is_file():
            try:
                old = json.loads(meta_path.read_text())
                same = old.get("settings") == _settings_json(s) and old.get("model") == model
            except json.JSONDecodeError:
                same = False
        elif not overwrite:
            raise ValueError(f"--out: {out} is not empty and holds no benchmark (no meta.json); "
                             "choose an empty or new folder")
        if not same and not overwrite:
            raise ValueError(f"--out: {out} holds another benchmark (its meta.json settings or "
                             "model differ); pass --overwrite to replace it, or choose another "
                             "folder")
        if overwrite and not same:
            shutil.rmtree(out / "episodes", ignore_errors=True)
            for name in (outcomes.OUTCOMES, outcomes.META, outcomes.RESULTS, outcomes.FIGURE):
                (out / name).unlink(missing_ok=True)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    try:
        probe = out / ".write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise ValueError(f"--out: cannot write to {out} ({err.strerror})") from None


def observation(ep, visited, origin, affordance_at, s: BuildSettings, rng, view_outcomes=None):
    """The `policies.Observation` after the recorded views `visited` (object frame at `origin`),
    the affordance from `affordance_at` (world points [Q, 3] -> [Q])."""
    cloud = ep.fused(visited)
    target = cloud.target()
    points, mask = subsample_and_pad(target.points - origin, s.cloud_points, rng)
    affordance = np.where(mask, affordance_at(points + origin), 0.0).astype(np.float32)
    obstacles, obstacle_mask = subsample_and_pad(cloud.points[cloud.object_index > 0] - origin,
                                       s.obstacle_points, rng)
    lo = points[mask].min(0) - s.box_margin
    hi = points[mask].max(0) + s.box_margin
    grid = voxels.empty_grid((lo + hi) / 2, s.grid_size, s.grid_extent)
    cam = voxels.camera_of(ep.intrinsics)
    for i in visited:
        pose = ep.poses[i].copy()
        pose[:3, 3] -= origin
        grid = voxels.integrate(grid, ep.views[i].image.depth, pose.astype(np.float32), cam)
    seen = np.zeros(len(ep.poses), bool)
    seen[list(visited)] = True
    return policies.Observation(
        points, affordance, mask, obstacles, obstacle_mask,
        (ep.view_positions - origin).astype(np.float32),
        (ep.scene.centre - origin).astype(np.float32), seen, ep.initial, grid,
        lo.astype(np.float32), hi.astype(np.float32), cam, view_outcomes)


class CloudOutcome(NamedTuple):
    """The outcome of one fused target cloud.

    Attributes:
      ap, top_correct: of the grasps sampled on the cloud (the paper's protocol).
      ap_fixed, top_correct_fixed: of the fixed grasps sampled on the mesh.
      affordance_at: the scorer's field, world points [Q, 3] -> [Q].
    """

    ap: float
    top_correct: bool
    ap_fixed: float
    top_correct_fixed: bool
    affordance_at: Callable[[np.ndarray], np.ndarray]


def score_clouds(ep, scorer, clouds, fixed, s: BuildSettings, rng, seed) -> list[CloudOutcome]:
    """The `CloudOutcome` of each fused target cloud: grasps sampled on it and the fixed ones,
    labelled and scored by `scorer` (`ModelScorer` or `OracleScorer`, one signature)."""
    sampled = [world_episode.labelled_cloud_grasps(ep, c, s.cloud_grasps, rng, s.grasp_contacts)
               for c in clouds]
    fixed_labels = grasps.task_labels(fixed, ep.scene.target.part_names,
                                      catalog.allowed_parts(ep.class_name, ep.task))
    poses, contacts = [], []
    for found, _ in sampled:
        own = (found.poses, found.contacts) if found is not None else \
            (np.zeros((0, 4, 4), np.float32), np.zeros((0, 2, 3), np.float32))
        poses.append(np.concatenate([own[0], fixed.poses]))
        contacts.append(np.concatenate([own[1], fixed.contacts]))
    scored = scorer.score([c.points for c in clouds], poses, contacts,
                          ScoringTask(ep.class_name, ep.task, ep.region), seed)
    rows = []
    for (_, labels), (scores, field) in zip(sampled, scored):
        own, rest = scores[:len(labels)], scores[len(labels):]
        rows.append(CloudOutcome(average_precision(labels, own), top_correct(labels, own),
                                 average_precision(fixed_labels, rest),
                                 top_correct(fixed_labels, rest), field))
    return rows


class Decision(NamedTuple):
    """A policy's choice and its wall time (s, until its arrays are ready; a first call includes
    compilation)."""

    choice: policies.ViewChoice
    seconds: float


def decide(policy: policies.Policy, key, obs: policies.Observation,
           config: policies.PolicyConfig) -> Decision:
    """Runs and times one decision of `policy` (the policies do not time themselves)."""
    start = time.perf_counter()
    choice = policy.choose(key, obs, config)
    jax.block_until_ready((choice.index, choice.position, choice.scores))
    return Decision(choice, time.perf_counter() - start)


def build_episode(pair: str, k: int, s: BuildSettings, scorer, config: policies.PolicyConfig):
    """The outcome row of one episode: name -> array (as `outcomes.ARRAYS`, without the E axis)."""
    cls, task = pair.split(":")
    seed = episode_seed(s.seed, pair, k)
    ep = world_episode.make_episode(cls, task, seed, num_views=s.views,
                                    intr=camera.Intrinsics().scaled(s.image_scale))
    rng = np.random.default_rng([seed, 1])
    fixed = grasps.sample_grasps(ep.scene.target, s.fixed_grasps, rng)
    views = range(s.views)
    clouds = [ep.fused([ep.initial]).target()] + [ep.fused([ep.initial, r]).target()
                                                  for r in views]
    rows = score_clouds(ep, scorer, clouds, fixed, s, rng, seed)
    first, table = rows[0], rows[1:]
    origin = clouds[0].points.mean(0)
    ap = np.array([r.ap for r in table], np.float32)
    obs = observation(ep, [ep.initial], origin, first.affordance_at, s, rng, view_outcomes=ap)
    registry = list(policies.POLICIES.values())
    choice = np.full((len(registry), 2), -1, np.int32)
    seconds = np.full((len(registry), 2), np.nan, np.float32)
    key = jax.random.PRNGKey(seed)
    for p, policy in enumerate(registry):
        d = decide(policy, jax.random.fold_in(key, p), obs, config)
        choice[p, 0], seconds[p, 0] = d.choice.index, d.seconds
    # Step 2: each policy chooses again after fusing its first view, but those that read the
    # tabulated outcomes (the n = 3 table would need R^2 renders).
    step3 = {}
    for p, policy in enumerate(registry):
        if policy.needs_view_outcomes:
            continue
        c1 = int(choice[p, 0])
        visited = sorted({ep.initial, c1})
        obs2 = observation(ep, visited, origin, table[c1].affordance_at, s,
                           np.random.default_rng([seed, 2]))
        d = decide(policy, jax.random.fold_in(key, 100 + p), obs2, config)
        choice[p, 1], seconds[p, 1] = d.choice.index, d.seconds
        step3.setdefault(tuple(sorted({ep.initial, c1, int(choice[p, 1])})), []).append(p)
    keys = list(step3)
    scored3 = score_clouds(ep, scorer, [ep.fused(v).target() for v in keys], fixed, s, rng, seed)
    ap3 = np.full(len(registry), np.nan, np.float32)
    top3 = np.zeros(len(registry), bool)
    vis3 = np.full(len(registry), np.nan, np.float32)
    for v, row in zip(keys, scored3):
        for p in step3[v]:
            ap3[p], top3[p], vis3[p] = row.ap, row.top_correct, ep.visible(v)
    return {
        "ap": ap, "top_correct": np.array([r.top_correct for r in table]),
        "ap_fixed": np.array([r.ap_fixed for r in table], np.float32),
        "top_correct_fixed": np.array([r.top_correct_fixed for r in table]),
        "ap_initial": np.float32(first.ap), "top_correct_initial": np.bool_(first.top_correct),
        "ap_fixed_initial": np.float32(first.ap_fixed),
        "top_correct_fixed_initial": np.bool_(first.top_correct_fixed),
        "visible": np.array([ep.visible([ep.initial, r]) for r in views], np.float32),
        "visible_initial": np.float32(ep.visible([ep.initial])),
        "pair": np.int32(s.pairs.index(pair)), "initial_index": np.int32(ep.initial),
        "episode_seed": np.int64(seed), "view_positions": obs.view_positions,
        "points": obs.points, "affordance": obs.affordance, "mask": obs.mask,
        "obstacles": obs.obstacles, "obstacle_mask": obs.obstacle_mask,
        "policy_choice": choice, "policy_seconds": seconds,
        "ap_step3": ap3, "top_correct_step3": top3, "visible_step3": vis3,
    }


def make_scorer(s: BuildSettings):
    return OracleScorer() if s.oracle else ModelScorer(s.checkpoint)


def _model_meta(s: BuildSettings, scorer) -> dict:
    if s.oracle:
        return {"source": "oracle (world part labels)"}
    export = scorer.path / "export.json"
    # The folder as given (not resolved), so a build resumes from another checkout of the repo.
    return {"path": s.checkpoint or "jaxgrasp/assets/models/small (shipped)",
            "export": json.loads(export.read_text()) if export.is_file() else None}


@dataclasses.dataclass(frozen=True)
class Benchmark:
    """A built benchmark folder and its loaded outcome tables (a path-like: `Path(benchmark)`).

    Attributes:
      folder: the folder (meta.json, outcomes.npz, episodes/).
      tables: name -> array, as `planner.bench.outcomes.ARRAYS` names them.
      meta: meta.json (pairs, policies, settings, model, seeds).
    """

    folder: Path
    tables: dict
    meta: dict

    def __fspath__(self) -> str:
        return os.fspath(self.folder)


def load_benchmark(folder) -> Benchmark:
    """The `Benchmark` of a built folder, its tables checked (`outcomes.load_outcomes`)."""
    tables, meta = outcomes.load_outcomes(folder)
    return Benchmark(Path(folder), tables, meta)


def build_benchmark(out, s: BuildSettings, overwrite: bool = False,
                    progress: bool = True) -> Benchmark:
    """Builds (or resumes) the benchmark folder `out`. See the module docstring.

    Raises:
      ValueError: bad settings or pairs, or `out` holds another benchmark and not `overwrite`.
      ModelNotFoundError: no model folder (and not `s.oracle`).
    """
    out = Path(out)
    check_settings(s)
    scorer = make_scorer(s)
    model = _model_meta(s, scorer)
    prepare_folder(out, s, model, overwrite)
    meta = {"kind": KIND, "format_version": outcomes.FORMAT_VERSION, "pairs": list(s.pairs),
            "policies": list(policies.POLICIES), "settings": _settings_json(s),
            "model": model,
            "seeds": {"seed": s.seed, "episodes": {p: [episode_seed(s.seed, p, k)
                                                       for k in range(s.episodes)]
                                                   for p in s.pairs}}}
    outcomes.write_meta(out, meta)
    config = policies.PolicyConfig()
    jobs = [(p, k) for p in s.pairs for k in range(s.episodes)]
    rows = []
    for pair, k in tqdm(jobs, desc="benchmark build", disable=not progress):
        path = out / "episodes" / f"{pair.replace(':', '-')}-{k:03d}.npz"
        if not path.is_file():
            row = build_episode(pair, k, s, scorer, config)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, **row)
            tmp.replace(path)
        with np.load(path) as data:
            rows.append({name: data[name] for name in data.files})
    tables = {name: np.stack([r[name] for r in rows]) for name in outcomes.ARRAYS}
    outcomes.save_outcomes(out, tables, meta)
    return load_benchmark(out)
