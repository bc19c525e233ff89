"""One episode's row of the outcome tables: the body of `jaxgrasp benchmark build`.

Per episode (`jaxgrasp.world.episode`, under the build's protocol and sensor noise): a pool of
collision-free antipodal grasps is sampled on the target's mesh once (`jaxgrasp.world.proposals`).
The initial view and each recorded view r are fused (initial + r); each fused cloud's candidates
are the pool's grasps anchored at a contact that those views really observed, as a grasp network
proposes grasps at observed points (`BuildSettings.both_contacts` asks for both contacts, the
benchmark's first rule). They are labelled from the mesh parts and scored by the model on the
noisy fused cloud, and each cloud's AP is taken twice: over its own candidates and against the
episode's ground-truth task grasps (`scoring.ground_truth_ap`, the headline); a fixed spread subset of the pool is scored on every cloud too (the fixed-grasp
protocol, which isolates scoring from what a view reveals). Then every policy
(`planner.bench.policies`) chooses a first view from the initial observation (n = 2, looked up in
the table) and a second one after fusing it (n = 3, rendered and scored here); the harness times
each decision.

For the HTML report (`planner.bench.report`) the row also keeps what no table holds: the task
region (`REGION_POINTS` of its ground-truth points, and which of them the initial view saw) and
the `CHOSEN_GRASPS` highest-scored candidates of the cloud that each policy's first view gives.
Both come from what the row computes anyway (no extra render or model call) and draw from their
own random streams, so the other arrays are as they were before.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import numpy as np

from jaxgrasp.data.clouds import subsample_and_pad
from jaxgrasp.world import calibration, camera, catalog, grasps, proposals
from jaxgrasp.world import episode as world_episode
from jaxgrasp.world import scene as world_scene
from planner import voxels
from planner.bench import outcomes, policies
from planner.bench.frontend import judge_proposed
from planner.bench.scoring import ScoringTask, average_precision, ground_truth_ap, top_correct

#: Q, the ground-truth task region points kept per episode (`task_region_points` gives <= 500).
REGION_POINTS = 512
#: K, the candidates kept of each policy's first chosen view (its highest-scored).
CHOSEN_GRASPS = 32
#: The noise stream of the oracle's redrawn view (`world.episode.redraw_view`), and the offset of
#: its scoring and proposal seed from the episode's (episode seeds of one build stay far below).
REDRAW_STREAM = 1
REDRAW_SEED_OFFSET = 1 << 30


class CloudOutcome(NamedTuple):
    """The outcome of the fused cloud of one set of recorded views.

    Attributes:
      ap, top_correct: of the cloud's candidates (anchored at observed contacts).
      ap_gt: the same ranked candidates against the episode's ground-truth task grasps.
      ap_gt_both: as ap_gt, with a candidate task-correct only when both its contacts were
        observed (a grasp whose second finger lands on unseen surface counts as a failure).
      ap_fixed, top_correct_fixed: of the fixed grasps (the same on every cloud).
      num_candidates, num_positive: the cloud's candidates, and those that are task-correct.
      affordance_at: the scorer's field, world points [Q, 3] -> [Q].
      candidates: [G] int indices into the episode's pool of the cloud's candidates;
        scores: [G] their scores; both_seen: [G] bool, both their contacts observed.
      ap_net: AP of the network's proposals (judged on the mesh, ranked by the scorer) against
        the ground-truth task grasps; net_valid, net_task: the share of them the judge finds
        valid, and valid on the task part (label 1); num_proposals: how many (all NaN and 0
        without a network frontend).
    """

    ap: float
    top_correct: bool
    ap_gt: float
    ap_gt_both: float
    ap_fixed: float
    top_correct_fixed: bool
    num_candidates: int
    num_positive: int
    affordance_at: Callable[[np.ndarray], np.ndarray]
    candidates: np.ndarray
    scores: np.ndarray
    both_seen: np.ndarray
    ap_net: float = float("nan")
    net_valid: float = float("nan")
    net_task: float = float("nan")
    num_proposals: int = 0


@dataclasses.dataclass(frozen=True)
class Candidates:
    """An episode's grasps: the pool on the target's mesh, its task labels, the ground-truth task
    grasps and the fixed subset.

    Attributes:
      pool: `GraspSet` of P grasps (world frame). labels: [P] int32 (1, 0 unclear, -1).
      centres: [P, 3] the pool's grasp centres.
      truth: [T] int indices into the pool: task-correct grasps spread over the whole task region,
        hidden parts included (the ground truths of `scoring.ground_truth_ap`).
      fixed: [F] int indices into the pool, spread over the whole object.
    """

    pool: grasps.GraspSet
    labels: np.ndarray
    centres: np.ndarray
    truth: np.ndarray
    fixed: np.ndarray


def episode_candidates(ep: world_episode.Episode, s, rng: np.random.Generator) -> Candidates:
    """The `Candidates` of an episode (`s`: the `BuildSettings`)."""
    pool = proposals.make_pool(ep.scene.target, rng, contacts=s.pool_contacts)
    labels = grasps.task_labels(pool, ep.scene.target.part_names,
                                catalog.allowed_parts(ep.class_name, ep.task))
    # A pose's origin is the grasp centre (`jaxgrasp.gripper.grasp_centres`), read on the host.
    centres = pool.poses[:, :3, 3].astype(np.float64)
    correct = np.flatnonzero(labels == 1)
    count = min(s.truth_grasps, len(correct))
    truth = correct[grasps.spread(centres[correct], count,
                                  start=int(rng.integers(len(correct))))] \
        if count else np.zeros(0, np.int64)
    count = min(s.fixed_grasps, len(pool))
    fixed = grasps.spread(pool.poses[:, :3, 3], count, start=int(rng.integers(len(pool)))) \
        if count else np.zeros(0, np.int64)
    return Candidates(pool, labels, centres, np.sort(truth), np.sort(fixed))


def score_view_sets(ep, scorer, candidates: Candidates, view_sets, s, rng, seed: int,
                    frontend=None) -> list[CloudOutcome]:
    """The `CloudOutcome` of the fused target cloud of each set of recorded views: its anchored
    candidates, the fixed grasps and (with a `frontend.NetworkFrontend`) the network's proposals,
    labelled and scored by `scorer` (`ModelScorer` or `OracleScorer`, one signature)."""
    return score_views(ep, scorer, candidates, [[ep.views[i] for i in views]
                                                for views in view_sets], s, rng, seed, frontend)


def score_views(ep, scorer, candidates: Candidates, view_lists, s, rng, seed: int,
                frontend=None) -> list[CloudOutcome]:
    """As `score_view_sets`, of lists of rendered `View`s (recorded or not: a redrawn one's)."""
    clouds, chosen, poses, contacts, both_seen = [], [], [], [], []
    pool, fixed = candidates.pool, candidates.fixed
    for views in view_lists:
        clouds.append(world_scene.fuse(views).target().points)
        surface = np.concatenate([v.surface[v.object_index == 0] for v in views])
        index = proposals.anchored(pool, surface, s.candidates, rng,
                                   both_contacts=s.both_contacts)
        chosen.append(index)
        both_seen.append(proposals.observed_contacts(pool.contacts[index], surface).all(1))
        both = np.concatenate([index, fixed])
        poses.append(pool.poses[both])
        contacts.append(pool.contacts[both])
    proposed = frontend.propose(clouds, seed) if frontend is not None else [None] * len(clouds)
    for i, p in enumerate(proposed):
        if p is not None:
            poses[i] = np.concatenate([poses[i], p.poses])
            contacts[i] = np.concatenate([contacts[i], p.contacts])
    scored = scorer.score(clouds, poses, contacts, ScoringTask(ep.class_name, ep.task, ep.region),
                          seed)
    fixed_labels = candidates.labels[fixed]
    allowed = catalog.allowed_parts(ep.class_name, ep.task)
    rows = []
    truth = candidates.centres[candidates.truth]
    for index, seen, (scores, field), p in zip(chosen, both_seen, scored, proposed):
        labels = candidates.labels[index]
        own, rest = scores[:len(index)], scores[len(index):len(index) + len(fixed)]
        centres = candidates.centres[index]
        ap_gt = ground_truth_ap(labels, own, centres, truth, s.match_radius)
        ap_gt_both = ground_truth_ap(np.where(seen, labels, -1), own, centres, truth,
                                     s.match_radius)
        net = {}
        if p is not None:
            judged = judge_proposed(p, ep.scene.target, allowed, ep.scene.table_z)
            net_scores = scores[len(index) + len(fixed):]
            k = len(p.poses)
            net = dict(ap_net=ground_truth_ap(judged.labels, net_scores, p.poses[:, :3, 3], truth,
                                              s.match_radius),
                       net_valid=float(judged.valid.mean()) if k else 0.0,
                       net_task=float(np.mean(judged.labels == 1)) if k else 0.0,
                       num_proposals=k)
        rows.append(CloudOutcome(average_precision(labels, own), top_correct(labels, own), ap_gt,
                                 ap_gt_both,
                                 average_precision(fixed_labels, rest),
                                 top_correct(fixed_labels, rest), len(index),
                                 int(np.sum(labels == 1)), field, index, own, seen, **net))
    return rows


def observation(ep, visited, origin, affordance_at, s, rng, view_outcomes=None):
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
    cam = voxels.depth_camera(ep.intrinsics)
    for i in visited:
        pose = ep.poses[i].copy()
        pose[:3, 3] -= origin
        grid = voxels.integrate_depth(grid, ep.views[i].image.depth, pose.astype(np.float32), cam)
    seen = np.zeros(len(ep.poses), bool)
    seen[list(visited)] = True
    return policies.Observation(
        points, affordance, mask, obstacles, obstacle_mask,
        (ep.view_positions - origin).astype(np.float32),
        (ep.scene.centre - origin).astype(np.float32), seen, ep.initial, grid,
        lo.astype(np.float32), hi.astype(np.float32), cam, view_outcomes)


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


def region_arrays(ep: world_episode.Episode, origin, seed: int) -> dict:
    """The episode's task region for display: `region_points` [Q, 3] float32 (object frame at
    `origin`), `region_mask` [Q] and `region_seen_initial` [Q] bool (the initial view sees it);
    a random subset where the region has more than Q = `REGION_POINTS` points."""
    seen = ep.region_seen[ep.initial].astype(np.float32)[:, None]
    both, mask = subsample_and_pad(np.concatenate([ep.region - origin, seen], 1), REGION_POINTS,
                                   np.random.default_rng([seed, 3]))
    return {"region_points": both[:, :3], "region_mask": mask,
            "region_seen_initial": (both[:, 3] > 0.5) & mask}


def chosen_grasps(outcome: CloudOutcome, candidates: Candidates, origin) -> dict:
    """The K = `CHOSEN_GRASPS` highest-scored candidates of one scored cloud, padded: name ->
    array as the `chosen_grasp_*` arrays of `outcomes.ARRAYS` without the E and P axes (poses
    [K, 3, 4] in the object frame at `origin`)."""
    top = np.argsort(-np.asarray(outcome.scores), kind="stable")[:CHOSEN_GRASPS]
    index = outcome.candidates[top]
    k = len(top)
    poses = np.zeros((CHOSEN_GRASPS, 3, 4), np.float32)
    poses[:k] = candidates.pool.poses[index, :3]
    poses[:k, :, 3] -= origin
    pad = lambda values, dtype, fill=0: np.concatenate(
        [np.asarray(values, dtype), np.full(CHOSEN_GRASPS - k, fill, dtype)])
    return {"chosen_grasp_poses": poses,
            "chosen_grasp_widths": pad(candidates.pool.widths[index], np.float32),
            "chosen_grasp_scores": pad(np.asarray(outcome.scores)[top], np.float32),
            "chosen_grasp_labels": pad(candidates.labels[index], np.int32, -1),
            "chosen_grasp_seen": pad(outcome.both_seen[top], bool),
            "chosen_grasp_mask": np.arange(CHOSEN_GRASPS) < k}


def make_episode(pair: str, seed: int, s, hidden_fallback: bool = False
                 ) -> world_episode.Episode:
    """The episode of `pair` ('class:task') and `seed` under the settings `s`, its views
    calibrated when `s.calibrate` (`calibrate_view`); the hidden protocol draws at most
    `s.hidden_draws` scenes (`world.episode.NoQualifyingDraw` when none hides the region)."""
    cls, task = pair.split(":")
    draws = {"max_attempts": s.hidden_draws} if s.protocol == "hidden" else {}
    ep = world_episode.make_episode(cls, task, seed, protocol=s.protocol, num_views=s.views,
                                    intr=camera.Intrinsics().scaled(s.image_scale),
                                    noise=s.noise, hidden_fallback=hidden_fallback, **draws)
    return dataclasses.replace(ep, views=tuple(calibrate_view(ep, v, s) for v in ep.views))


def calibrate_view(ep: world_episode.Episode, view: world_scene.View, s) -> world_scene.View:
    """`view` with its depth scale taken from the table (`world.calibration.rescale_view`) when
    `s.calibrate` and the view is noisy, as a robot that knows its table's height would; else
    as it is."""
    if not s.calibrate or ep.noise == 0:
        return view
    return calibration.rescale_view(view, ep.scene.table_z)


def redrawn_outcome(ep, scorer, candidates: Candidates, view: int, s, seed: int,
                    frontend=None) -> CloudOutcome:
    """The outcome of recorded view `view` drawn again (`REDRAW_STREAM`: new depth noise; new
    candidates and proposals from their own streams), fused with the recorded initial view."""
    again = calibrate_view(ep, world_episode.redraw_view(ep, view, REDRAW_STREAM), s)
    rng = np.random.default_rng([seed, 4])
    return score_views(ep, scorer, candidates, [[ep.views[ep.initial], again]], s, rng,
                       seed + REDRAW_SEED_OFFSET, frontend)[0]


def _net_arrays(first: CloudOutcome, table: list[CloudOutcome]) -> dict:
    """The network frontend's arrays of a row (`outcomes.ARRAYS`' ap_net, net_* and
    num_proposals), initial view and each recorded view."""
    out = {}
    for name, dtype in (("ap_net", np.float32), ("net_valid", np.float32),
                        ("net_task", np.float32), ("num_proposals", np.int32)):
        out[name] = np.array([getattr(r, name) for r in table], dtype)
        out[f"{name}_initial"] = dtype(getattr(first, name))
    return out


def build_row(pair: str, seed: int, s, scorer, config: policies.PolicyConfig,
              frontend=None) -> dict:
    """The outcome row of one episode: name -> array (as `outcomes.ARRAYS`, without the E axis;
    `pair` is left to the caller, which knows the pair's column). `frontend`: the
    `frontend.NetworkFrontend` of `s.proposals == 'network'` (None: no network arrays)."""
    ep = make_episode(pair, seed, s)
    rng = np.random.default_rng([seed, 1])
    candidates = episode_candidates(ep, s, rng)
    views = range(s.views)
    rows = score_view_sets(ep, scorer, candidates,
                           [[ep.initial]] + [[ep.initial, r] for r in views], s, rng, seed,
                           frontend)
    first, table = rows[0], rows[1:]
    origin = ep.fused([ep.initial]).target().points.mean(0)
    ap = np.array([r.ap for r in table], np.float32)
    ap_gt = np.array([r.ap_gt for r in table], np.float32)
    headline = outcomes.HEADLINES[s.proposals]
    head = np.array([getattr(r, headline) for r in table], np.float32)
    obs = observation(ep, [ep.initial], origin, first.affordance_at, s, rng, view_outcomes=head)
    registry = list(policies.POLICIES.values())
    choice = np.full((len(registry), 2), -1, np.int32)
    seconds = np.full((len(registry), 2), np.nan, np.float32)
    key = jax.random.PRNGKey(seed)
    for p, policy in enumerate(registry):
        d = decide(policy, jax.random.fold_in(key, p), obs, config)
        choice[p, 0], seconds[p, 0] = d.choice.index, d.seconds
    # The oracle's pick on this draw, drawn again: it is scored on the second draw.
    oracle_view = int(choice[list(policies.POLICIES).index("oracle"), 0])
    redraw = redrawn_outcome(ep, scorer, candidates, oracle_view, s, seed, frontend)
    # Task-NBV's terms of every view, so that its weights are swept by lookup.
    gains = policies.observation_task_gains(obs, config, unknown_term=True)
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
    grasps_of = [chosen_grasps(table[int(c)], candidates, origin) for c in choice[:, 0]]
    keys = list(step3)
    scored3 = score_view_sets(ep, scorer, candidates, [list(v) for v in keys], s, rng, seed,
                              frontend)
    ap3 = np.full(len(registry), np.nan, np.float32)
    gt3, both3, net3, vis3 = (np.full(len(registry), np.nan, np.float32) for _ in range(4))
    top3 = np.zeros(len(registry), bool)
    positive3 = np.full(len(registry), -1, np.int32)
    for v, row in zip(keys, scored3):
        for p in step3[v]:
            ap3[p], top3[p], vis3[p], gt3[p] = row.ap, row.top_correct, ep.visible(v), row.ap_gt
            both3[p], net3[p] = row.ap_gt_both, row.ap_net
            positive3[p] = row.num_positive
    return {
        "ap": ap, "ap_gt": ap_gt, "ap_gt_initial": np.float32(first.ap_gt), "ap_gt_step3": gt3,
        "ap_gt_both": np.array([r.ap_gt_both for r in table], np.float32),
        "ap_gt_both_initial": np.float32(first.ap_gt_both), "ap_gt_both_step3": both3,
        "num_truth": np.int32(len(candidates.truth)),
        **_net_arrays(first, table), "ap_net_step3": net3,
        "redraw_view": np.int32(oracle_view), "ap_redraw": np.float32(redraw.ap),
        "ap_gt_redraw": np.float32(redraw.ap_gt),
        "ap_gt_both_redraw": np.float32(redraw.ap_gt_both),
        "ap_net_redraw": np.float32(redraw.ap_net),
        "task_gains": np.stack([np.asarray(gains.rear), np.asarray(gains.unknown)]).astype(
            np.float32), "top_correct": np.array([r.top_correct for r in table]),        "ap_fixed": np.array([r.ap_fixed for r in table], np.float32),
        "top_correct_fixed": np.array([r.top_correct_fixed for r in table]),
        "ap_initial": np.float32(first.ap), "top_correct_initial": np.bool_(first.top_correct),
        "ap_fixed_initial": np.float32(first.ap_fixed),
        "top_correct_fixed_initial": np.bool_(first.top_correct_fixed),
        "visible": np.array([ep.visible([ep.initial, r]) for r in views], np.float32),
        "visible_initial": np.float32(ep.visible([ep.initial])),
        "initial_index": np.int32(ep.initial), "episode_seed": np.int64(seed),
        "view_positions": obs.view_positions,
        "points": obs.points, "affordance": obs.affordance, "mask": obs.mask,
        "obstacles": obs.obstacles, "obstacle_mask": obs.obstacle_mask,
        "policy_choice": choice, "policy_seconds": seconds,
        "ap_step3": ap3, "top_correct_step3": top3, "visible_step3": vis3,
        "num_candidates": np.array([r.num_candidates for r in table], np.int32),
        "num_positive": np.array([r.num_positive for r in table], np.int32),
        "num_candidates_initial": np.int32(first.num_candidates),
        "num_positive_initial": np.int32(first.num_positive),
        "num_positive_step3": positive3,
        "num_occluders": np.int32(len(ep.scene.objects) - 1),
        "occluded_initial": np.float32(ep.occluded[ep.initial]),
        "occluded": ep.occluded.astype(np.float32),
        **region_arrays(ep, origin, seed),
        **{name: np.stack([g[name] for g in grasps_of]) for name in grasps_of[0]},
    }
