"""The `jaxgrasp plan --demo` job: one world scene, one planned view, grasps re-scored before/after.

    result = run_demo(DemoOptions(class_name='pan', task='pour', oracle_affordance=True))
    print(format_report(result))

Steps (issue 5, item 6):
1. A world scene (the target plus `occluders` random objects) and an initial view, taken from the
   scene's fixed ring of recorded poses (`world.scene.candidate_poses`), that sees under 30 % of
   the task region. Scenes are drawn from `(seed, attempt)` until one has such a view, so the demo
   is deterministic per seed.
2. The view is rendered and fused (3 mm voxels); the target's points, in SPEC's object frame (the
   mean of the observed target points, z up), are the planner cloud, the other objects' points are
   obstacles; the table is not an obstacle.
3. Task-agnostic grasps sampled on the target mesh, labelled from the part table (label 1 is
   positive; 0 and -1 are negatives). The same grasps are scored before and after the planned
   view, so the two APs are comparable.
4. Affordance: the shipped GCNGrasp-v2 on the observed cloud (z'' upsampled to the cloud by
   `planner.upsample_affordance`; grasp scores are the model's logits), or the oracle of
   `oracle_affordance` / `oracle_grasp_scores` (from the world's part labels).
5. `planner.plan` over `candidate_views` around the cloud's centroid (optionally `refine`), the
   chosen position becomes a look-at camera, is rendered, fused with the first view, and every
   grasp is re-scored on the fused cloud.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import numpy as np
from scipy.spatial import cKDTree
from sklearn.metrics import average_precision_score

import planner
from jaxgrasp import gripper
from jaxgrasp.models import DEFAULT_MODEL_DIR, ModelInput, load_model
from jaxgrasp.world import camera, catalog, grasps, shapes
from jaxgrasp.world import scene as world_scene
from jaxgrasp.world.scene import visible_mask
from planner.figure import draw_demo

#: Initial views must see less than this share of the task region (SPEC section 9).
MAX_VISIBLE = 0.3


class ModelNotFoundError(FileNotFoundError):
    """No trained model folder where the demo looked for one."""


@dataclasses.dataclass(frozen=True)
class DemoOptions:
    """Settings of `run_demo`.

    Attributes:
      class_name, task: the target's catalog class and the task (its region must exist).
      seed: everything random (scene, grasps, subsets) derives from it.
      occluders: other objects on the table (0-4); they are what usually hides the task region.
      oracle_affordance: affordance and grasp scores from the world's part labels, no model.
      refine: run `planner.refine` from the best candidates and render its pose if it improved.
      out: PNG path, or None for no figure.
      checkpoint: model folder (default: the shipped `jaxgrasp/assets/models/small/`).
      num_grasps: G grasp candidates on the mesh.
      num_views: V planner candidates.
      ring_views: recorded poses of the scene ring the initial view is picked from.
      image_scale: resolution factor of the 640x480 camera (same field of view).
      cloud_points: fixed size of the planner cloud (a random subset, padded with a mask).
      obstacle_points: fixed size of the obstacle set.
      oracle_sigma: length scale (m) of the oracle affordance, exp(-distance / sigma).
      seen_sigma: length scale (m) of the oracle grasp scores' distrust of unseen contacts.
      min_target_pixels: fewest target pixels (at 640x480; scaled with `image_scale`) the
        initial view must show, so that the object is seen while its task region is hidden.
      max_attempts: scene draws tried before giving up on a hidden initial view.
      baselines: also take the next view by the baseline policies of SPEC 9 ('random': a random
        planner candidate; 'top': straight above the centroid) and score them the same way.
    """

    class_name: str = "pan"
    task: str = "pour"
    seed: int = 0
    occluders: int = 2
    oracle_affordance: bool = False
    refine: bool = False
    out: str | None = "demo.png"
    checkpoint: str | None = None
    num_grasps: int = 64
    num_views: int = 128
    ring_views: int = 32
    image_scale: float = 1.0
    cloud_points: int = 2048
    obstacle_points: int = 4096
    oracle_sigma: float = 0.03
    seen_sigma: float = 0.01
    min_target_pixels: int = 6000
    max_attempts: int = 40
    baselines: bool = False


@dataclasses.dataclass(frozen=True)
class DemoResult:
    """What `run_demo` did. Positions are in the object frame unless named `_world`.

    Attributes:
      options: the `DemoOptions`.
      score_source: 'model' (GCNGrasp-v2 logits) or 'oracle' (`oracle_grasp_scores`).
      attempt: the scene draw that had a hidden initial view.
      origin_world: [3] world position of the object frame's origin.
      labels: [G] int32 task labels (1 positive; 0, -1 negative).
      scores_before, scores_after: [G] grasp scores on the initial and on the fused cloud.
      ap_before, ap_after: sklearn average precision of the scores (label == 1 positive).
      top_correct_before, top_correct_after: the top-scored grasp has label 1.
      visible_before: share of the task region seen from the initial view.
      visible_planned: share seen from the planned view alone.
      visible_after: share seen from either view.
      initial_pose_world, planned_pose_world: [4, 4] camera-to-world poses.
      points: [N, 3] valid planner cloud; affordance [N]; target_mask, high_mask [N] bool.
      obstacles: [M, 3] valid obstacle points.
      new_points: [K, 3] target points first seen from the planned view.
      candidates: [V, 3]; losses: dict 'orient', 'occ', 'elev', 'total' -> [V]; best_index: int.
      refined: None, or dict position [3], total, improved, discrete_total.
      target_overflow: the target cluster exceeded the planner's target capacity.
      latency: stage -> seconds, in run order ('... compile' entries are the first jitted calls).
      figure: the PNG written, or None.
      baselines: policy -> `ViewOutcome` of the baseline views (empty unless `options.baselines`).
    """

    options: DemoOptions
    score_source: str
    attempt: int
    origin_world: np.ndarray
    labels: np.ndarray
    scores_before: np.ndarray
    scores_after: np.ndarray
    ap_before: float
    ap_after: float
    top_correct_before: bool
    top_correct_after: bool
    visible_before: float
    visible_planned: float
    visible_after: float
    initial_pose_world: np.ndarray
    planned_pose_world: np.ndarray
    points: np.ndarray
    affordance: np.ndarray
    target_mask: np.ndarray
    high_mask: np.ndarray
    obstacles: np.ndarray
    new_points: np.ndarray
    candidates: np.ndarray
    losses: dict
    best_index: int
    refined: dict | None
    target_overflow: bool
    latency: dict
    figure: str | None
    baselines: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class ViewOutcome:
    """One next view, scored like the planned one: AP and top-grasp correctness of the grasp
    scores on the fused (initial + this) cloud, and the share of the task region either view sees."""

    pose_world: np.ndarray
    ap: float
    top_correct: bool
    visible: float


def oracle_affordance(points, region, sigma: float) -> np.ndarray:
    """Affordance from the ground truth: [N] `exp(-d / sigma)`, d the distance from each point to
    the nearest point of the full task region [P, 3] (hidden parts included), so the field on the
    observed points rises toward the hidden region."""

    d, _ = cKDTree(region).query(points)
    return np.exp(-d / sigma).astype(np.float32)


def oracle_grasp_scores(centres, contacts, points, affordance, seen_sigma: float) -> np.ndarray:
    """Oracle grasp scores [G]: the oracle affordance at each grasp centre's [G, 3] nearest observed
    point, times `exp(-d / seen_sigma)` with d the distance from the farther of the two contacts
    [G, 2, 3] to the observed points [N, 3]. The second factor is what a model cannot do either:
    a grasp whose contacts nobody has seen is not trusted, however good it would be."""

    tree = cKDTree(points)
    _, nearest = tree.query(centres)
    d, _ = tree.query(contacts.reshape(-1, 3))
    seen = np.exp(-d.reshape(-1, 2).max(1) / seen_sigma)
    return (affordance[nearest] * seen).astype(np.float32)


class ModelScorer:
    """The shipped (or given) GCNGrasp-v2 folder, jitted: cloud + grasps -> logits and z''."""

    def __init__(self, directory: str | None):

        path = Path(directory) if directory else DEFAULT_MODEL_DIR
        if not (path / "config.json").is_file():
            raise ModelNotFoundError(
                f"no trained model found at {path} (a model folder holds config.json, graph.json "
                "and variables/). Train and export one with `jaxgrasp train --config "
                "configs/small.py --export jaxgrasp/assets/models/small`, point --checkpoint at "
                "one, or run `jaxgrasp plan --demo --oracle-affordance`, which needs no model "
                "(affordance from the world's part labels).")

        self.model, self.variables, self.config, self.graph = load_model(path)
        if self.config.arch != "v2":
            raise ValueError(f"{path}: the planner needs GCNGrasp-v2's affordance, got model "
                             f"{self.config.arch!r}")
        self.adjacency = self.graph.adjacency()
        self._apply = jax.jit(lambda v, b: self.model.apply(v, b, train=False))

    def __call__(self, points, poses, synset: str, task: str, seed: int):
        """points [P, 3], poses [G, 4, 4] in one frame -> (logits [G], X'' [N'', 3], z'' [N''])."""

        n = self.config.num_points
        idx = np.random.default_rng(seed).permutation(len(points))[:n]
        cloud = np.zeros((1, n, 3), np.float32)
        cloud[0, :len(idx)] = points[idx]
        batch = ModelInput(points=cloud, point_mask=np.arange(n)[None] < len(idx),
                           class_index=np.array([self.graph.index(synset)], np.int32),
                           task_index=np.array([self.graph.index(task)], np.int32),
                           grasp_poses=np.asarray(poses, np.float32)[None],
                           grasp_mask=np.ones((1, len(poses)), bool), adjacency=self.adjacency)
        out = self._apply(self.variables, batch)
        return (np.asarray(out.logits[0]), np.asarray(out.affordance_points[0]),
                np.asarray(out.affordance[0]))


def _timed(latency: dict, name: str, fn, *args):
    """fn(*args), its wall time (until its arrays are ready) recorded as `latency[name]`."""

    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    latency[name] = time.perf_counter() - start
    return out


def _padded(points: np.ndarray, size: int, rng: np.random.Generator):
    """A random subset of at most `size` rows, zero-padded: ([size, 3], mask [size])."""
    idx = np.sort(rng.permutation(len(points))[:size])
    out = np.zeros((size, 3), np.float32)
    out[:len(idx)] = points[idx]
    return out, np.arange(size) < len(idx)


def hidden_scene(opts: DemoOptions, intr):
    """(attempt, scene, ring poses, task region [P, 3], initial pose index).

    Raises ValueError when `max_attempts` scene draws have no view hiding the task region."""

    for attempt in range(opts.max_attempts):
        rng = np.random.default_rng([opts.seed, attempt])
        target = shapes.make_object(opts.class_name, int(rng.integers(1 << 31)))
        sc = world_scene.make_scene(target, rng, num_occluders=opts.occluders)
        poses = world_scene.candidate_poses(sc, opts.ring_views)
        region = world_scene.task_region_points(sc, opts.task)
        try:
            first = world_scene.pick_hidden_view(
                sc, poses, region, MAX_VISIBLE, intr=intr,
                min_target_pixels=int(opts.min_target_pixels * opts.image_scale ** 2))
        except ValueError:
            continue
        return attempt, sc, poses, region, first
    raise ValueError(f"{opts.max_attempts} scene draws of {opts.class_name} with {opts.occluders} "
                     f"occluders had no recorded view seeing under {MAX_VISIBLE:.0%} of the "
                     f"{opts.task!r} region; try more --occluders or another --seed")


def _average_precision(labels, scores) -> float:

    return float(average_precision_score(labels == 1, scores))


def run_demo(opts: DemoOptions = DemoOptions(), scorer: ModelScorer | None = None) -> DemoResult:
    """Runs the demo (see the module docstring); deterministic per `opts.seed`.

    Args:
      opts: the settings.
      scorer: an already loaded `ModelScorer` to reuse across calls (its compiled model is kept);
        default: load `opts.checkpoint` (unless `opts.oracle_affordance`).

    Raises:
      ModelNotFoundError: no model folder and not `oracle_affordance`.
      ValueError: no hidden initial view, or a class without the task's region.
    """

    latency: dict[str, float] = {}
    if opts.oracle_affordance:
        scorer = None
    elif scorer is None:
        scorer = _timed(latency, "model load", ModelScorer, opts.checkpoint)
    intr = camera.Intrinsics().scaled(opts.image_scale)
    attempt, sc, ring, region, first = hidden_scene(opts, intr)
    rng = np.random.default_rng([opts.seed, attempt, 1])
    initial_pose = ring[first]

    view = _timed(latency, "render", world_scene.observe, sc, initial_pose, intr)
    cloud = world_scene.fuse([view])
    target = cloud.target()
    origin = target.points.mean(0)
    obstacles_world = cloud.points[cloud.object_index > 0]

    grasp_set = grasps.sample_grasps(sc.target, opts.num_grasps, rng)
    labels = grasps.task_labels(grasp_set, sc.target.part_names,
                                catalog.allowed_parts(opts.class_name, opts.task))
    centres = np.asarray(gripper.grasp_centres(grasp_set.poses))
    synset = catalog.get_class(opts.class_name).synset

    def score(points_world, stage):
        """Grasp scores [G] from the target's observed points, and affordance(query) -> [Q]."""
        if scorer is None:
            aff = oracle_affordance(points_world, region, opts.oracle_sigma)
            scores = _timed(latency, stage, oracle_grasp_scores, centres, grasp_set.contacts,
                            points_world, aff, opts.seen_sigma)
            return scores, lambda query: oracle_affordance(query, region, opts.oracle_sigma)
        mean = points_world.mean(0)
        poses = grasp_set.poses.copy()
        poses[:, :3, 3] -= mean
        call = (scorer, points_world - mean, poses, synset, opts.task, opts.seed)
        if "model compile" not in latency:
            _timed(latency, "model compile", *call)
        logits, aff_points, aff = _timed(latency, stage, *call)
        return logits, lambda query: np.asarray(
            planner.upsample_affordance(query, aff_points + mean, aff))

    scores_before, affordance_at = score(target.points, "oracle" if scorer is None else "model")
    points, mask = _padded(target.points - origin, opts.cloud_points, rng)
    affordance = np.where(mask, affordance_at(points + origin), 0.0).astype(np.float32)
    obstacles, obstacle_mask = _padded(obstacles_world - origin, opts.obstacle_points, rng)

    config = planner.PlannerConfig(target_capacity=max(64, opts.cloud_points // 8))
    centroid = points[mask].mean(0)
    candidates = np.asarray(planner.candidate_views(opts.num_views, config.view_radius,
                                                    config.min_elevation, config.max_elevation))
    candidates = (candidates + centroid).astype(np.float32)
    args = (points, affordance, mask, obstacles, obstacle_mask, candidates)
    _timed(latency, "plan compile", planner.plan, *args, config)
    result = _timed(latency, "plan", planner.plan, *args, config)
    position, rotation = np.asarray(result.position), np.asarray(result.rotation)

    refined = None
    if opts.refine:
        _timed(latency, "refine compile", planner.refine, result, *args, config)
        ref = _timed(latency, "refine", planner.refine, result, *args, config)
        refined = {"position": np.asarray(ref.position), "total": float(ref.total),
                   "improved": bool(ref.improved), "discrete_total": float(ref.discrete_total)}
        if refined["improved"]:
            position, rotation = refined["position"], np.asarray(ref.rotation)

    planned_pose = np.eye(4)
    planned_pose[:3, :3], planned_pose[:3, 3] = rotation, position + origin
    new_view = _timed(latency, "re-render", world_scene.observe, sc, planned_pose, intr)
    fused = world_scene.fuse([view, new_view]).target()
    scores_after = score(fused.points, "re-score")[0]

    seen_before = visible_mask(sc, initial_pose, region, intr)
    seen_planned = visible_mask(sc, planned_pose, region, intr)

    def outcome(pose):
        """The grasps re-scored after fusing a baseline policy's view (untimed)."""
        fused_b = world_scene.fuse([view, world_scene.observe(sc, pose, intr)]).target()
        scores_b = score(fused_b.points, "baseline re-score")[0]
        seen = seen_before | visible_mask(sc, pose, region, intr)
        return ViewOutcome(pose, _average_precision(labels, scores_b),
                           bool(labels[np.argmax(scores_b)] == 1), float(seen.mean()))

    baselines = {}
    if opts.baselines:
        above = centroid + np.array([0.0, 0.0, config.view_radius], np.float32)
        for name, eye in (("random", candidates[rng.integers(len(candidates))]), ("top", above)):
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = np.asarray(planner.look_at(eye, centroid)), eye + origin
            baselines[name] = outcome(pose)
        latency.pop("baseline re-score", None)
    new_points = fused.points[np.all(fused.viewpoints == new_view.viewpoint, axis=1)] - origin
    losses = {k: np.asarray(getattr(result.losses, k)) for k in ("orient", "occ", "elev", "total")}
    out = DemoResult(
        options=opts, score_source="oracle" if scorer is None else "model", attempt=attempt,
        origin_world=origin, labels=labels, scores_before=np.asarray(scores_before),
        scores_after=np.asarray(scores_after),
        ap_before=_average_precision(labels, scores_before),
        ap_after=_average_precision(labels, scores_after),
        top_correct_before=bool(labels[np.argmax(scores_before)] == 1),
        top_correct_after=bool(labels[np.argmax(scores_after)] == 1),
        visible_before=float(seen_before.mean()), visible_planned=float(seen_planned.mean()),
        visible_after=float((seen_before | seen_planned).mean()),
        initial_pose_world=initial_pose, planned_pose_world=planned_pose,
        points=points[mask], affordance=affordance[mask],
        target_mask=np.asarray(result.target_mask)[mask],
        high_mask=np.asarray(result.high_mask)[mask], obstacles=obstacles[obstacle_mask],
        new_points=new_points, candidates=candidates, losses=losses,
        best_index=int(result.best_index), refined=refined,
        target_overflow=bool(result.target_overflow), latency=latency, figure=None,
        baselines=baselines)
    if opts.out:

        out = dataclasses.replace(out, figure=str(draw_demo(out, opts.out)))
    return out


def format_report(r: DemoResult) -> str:
    """The demo's printed summary."""
    o = r.options
    source = ("GCNGrasp-v2 logits; affordance from the model's z''" if r.score_source == "model"
              else "ORACLE (no model): affordance exp(-d/sigma) from the world's part labels; "
                   "grasp score = that affordance at the grasp centre's nearest observed point x "
                   "exp(-distance of its contacts to the observed points / sigma_seen)")
    n_pos = int(np.sum(r.labels == 1))
    lines = [
        f"scene: {o.class_name} / {o.task!r}, seed {o.seed} (draw {r.attempt}), {o.occluders} "
        f"occluders; initial view from a ring of {o.ring_views} recorded poses",
        f"grasps: {len(r.labels)} sampled on the mesh ({n_pos} positive), the same set scored "
        "before and after, so the APs compare",
        f"scores: {source}",
        f"target cluster: {int(r.target_mask.sum())} of {len(r.points)} cloud points"
        + (" (OVERFLOW: capacity reached, only the first points scored)" if r.target_overflow
           else ""),
        f"chosen view: candidate {r.best_index} of {len(r.candidates)}, L_nbv "
        f"{r.losses['total'][r.best_index]:.4f} (orient {r.losses['orient'][r.best_index]:.3f}, "
        f"occ {r.losses['occ'][r.best_index]:.3f}, elev {r.losses['elev'][r.best_index]:.3f})",
    ]
    if r.refined is not None:
        lines.append(f"refine: L_nbv {r.refined['discrete_total']:.4f} -> {r.refined['total']:.4f}"
                     + (" (rendered the refined pose)" if r.refined["improved"]
                        else " (no improvement; rendered the candidate)"))
    lines += [
        "",
        f"{'':24s}{'before':>10s}{'after':>10s}",
        f"{'AP':24s}{r.ap_before:10.4f}{r.ap_after:10.4f}",
        f"{'top grasp task-correct':24s}{_yes(r.top_correct_before):>10s}"
        f"{_yes(r.top_correct_after):>10s}",
        f"{'task region visible':24s}{r.visible_before:10.1%}{r.visible_after:10.1%}"
        f"   (planned view alone {r.visible_planned:.1%})",
    ]
    lines += [f"{'  with a ' + name + ' view':24s}{'':10s}{b.ap:10.4f}   top grasp "
              f"{_yes(b.top_correct)}, task region visible {b.visible:.1%}"
              for name, b in r.baselines.items()]
    lines += [
        "",
        "latency (s): " + ", ".join(f"{k} {v:.3f}" for k, v in r.latency.items()),
    ]
    if r.figure:
        lines.append(f"figure: {r.figure}")
    return "\n".join(lines)


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"
