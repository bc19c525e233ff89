"""One episode's row of the outcome tables: the body of `jaxgrasp benchmark build`.

Per episode (`jaxgrasp.world.episode`, under the build's protocol and sensor noise): a pool of
collision-free antipodal grasps is sampled on the target's mesh once (`jaxgrasp.world.proposals`).
The initial view and each recorded view r are fused (initial + r); each fused cloud's candidates
are the pool's grasps anchored at a contact that those views really observed, as a grasp network
proposes grasps at observed points (`BuildSettings.both_contacts` asks for both contacts, the
benchmark's first rule). They are labelled from the mesh parts and scored by the model on the
noisy fused cloud, and each cloud's AP is taken twice: over its own candidates and against the
episode's ground-truth task grasps (`scoring.ground_truth_ap`); a fixed spread subset of the
pool is scored on every cloud too (the fixed-grasp protocol, which isolates scoring from what a
view reveals). With the network frontend the proposals of each cloud are judged and scored too
(`ap_net`, the headline). Then every policy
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
from planner.bench.settings import BuildSettings

#: Q, the ground-truth task region points kept per episode (`task_region_points` gives <= 500).
REGION_POINTS = 512
#: K, the candidates kept of each policy's first chosen view (its highest-scored).
CHOSEN_GRASPS = 32
#: The noise stream of the oracle's redrawn view (`world.episode.redraw_view`), and the offset of
#: its scoring and proposal seed from the episode's (episode seeds of one build stay far below).
REDRAW_STREAM = 1
REDRAW_SEED_OFFSET = 1 << 30

#: The random streams of a row: `np.random.default_rng([seed, stream])`. Each array draws from
#: a named stream, so that a new array leaves the others as they were.
#: The grasp pool, then every cloud's anchored candidates and the first observation, in order.
CANDIDATE_STREAM = 1
#: The observations after each policy's first view.
SECOND_OBSERVATION_STREAM = 2
#: The task region's display subset (`region_arrays`).
REGION_STREAM = 3
#: The anchored candidates of the oracle's redrawn cloud (`redrawn_outcome`).
REDRAW_CANDIDATE_STREAM = 4
#: The key of policy p's second decision is `fold_in(PRNGKey(seed), SECOND_DECISION_KEY + p)`
#: (its first: `fold_in(PRNGKey(seed), p)`).
SECOND_DECISION_KEY = 100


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
      physics: the episode's `physics.PhysicsJudge` with `--judge physics` (its labels are
        confirmed in simulation, and the network's proposals' too), else None.
    """

    pool: grasps.GraspSet
    labels: np.ndarray
    centres: np.ndarray
    truth: np.ndarray
    fixed: np.ndarray
    physics: object = None


def episode_candidates(
    ep: world_episode.Episode, s: BuildSettings, rng: np.random.Generator
) -> Candidates:
    """The `Candidates` of an episode (`s`: the `BuildSettings`)."""
    pool = proposals.make_pool(ep.scene.target, rng, contacts=s.pool_contacts)
    labels = grasps.task_labels(pool, ep.scene.target.part_names,
                                catalog.allowed_parts(ep.class_name, ep.task))
    judge = None
    if s.judge == "physics":
        from planner.bench.physics import NoTaskGraspHolds, PhysicsJudge  # [sim], when asked

        judge = PhysicsJudge(ep, threads=1)
        mesh_correct = int(np.sum(labels == 1))
        labels = judge.confirmed(labels, pool.poses)
        if not np.any(labels == 1):
            raise NoTaskGraspHolds(f"none of the pool's {mesh_correct} task-correct grasps of "
                                   f"{ep.class_name}:{ep.task} holds in simulation")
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
    return Candidates(pool, labels, centres, np.sort(truth), np.sort(fixed), judge)


def score_view_sets(ep, scorer, candidates: Candidates, view_sets, s: BuildSettings, rng, seed: int,
                    frontend=None) -> list[CloudOutcome]:
    """The `CloudOutcome` of the fused target cloud of each set of recorded views: its anchored
    candidates, the fixed grasps and (with a `frontend.NetworkFrontend`) the network's proposals,
    labelled and scored by `scorer` (`ModelScorer` or `OracleScorer`, one signature)."""
    return score_views(ep, scorer, candidates, [[ep.views[i] for i in views]
                                                for views in view_sets], s, rng, seed, frontend)


def score_views(ep, scorer, candidates: Candidates, view_lists, s: BuildSettings, rng, seed: int,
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
            net_labels = judged.labels if candidates.physics is None \
                else candidates.physics.confirmed(judged.labels, p.poses)
            net_scores = scores[len(index) + len(fixed):]
            k = len(p.poses)
            net = dict(ap_net=ground_truth_ap(net_labels, net_scores, p.poses[:, :3, 3], truth,
                                              s.match_radius),
                       net_valid=float(judged.valid.mean()) if k else 0.0,
                       net_task=float(np.mean(net_labels == 1)) if k else 0.0,
                       num_proposals=k)
        rows.append(CloudOutcome(average_precision(labels, own), top_correct(labels, own), ap_gt,
                                 ap_gt_both,
                                 average_precision(fixed_labels, rest),
                                 top_correct(fixed_labels, rest), len(index),
                                 int(np.sum(labels == 1)), field, index, own, seen, **net))
    return rows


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
                                   np.random.default_rng([seed, REGION_STREAM]))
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

    def pad(values, dtype, fill=0):
        return np.concatenate([np.asarray(values, dtype), np.full(CHOSEN_GRASPS - k, fill, dtype)])

    return {"chosen_grasp_poses": poses,
            "chosen_grasp_widths": pad(candidates.pool.widths[index], np.float32),
            "chosen_grasp_scores": pad(np.asarray(outcome.scores)[top], np.float32),
            "chosen_grasp_labels": pad(candidates.labels[index], np.int32, -1),
            "chosen_grasp_seen": pad(outcome.both_seen[top], bool),
            "chosen_grasp_mask": np.arange(CHOSEN_GRASPS) < k}


def make_episode(pair: str, seed: int, s: BuildSettings, hidden_fallback: bool = False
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


def calibrate_view(
    ep: world_episode.Episode, view: world_scene.View, s: BuildSettings
) -> world_scene.View:
    """`view` with its depth scale taken from the table (`world.calibration.rescale_view`) when
    `s.calibrate` and the view is noisy, as a robot that knows its table's height would; else
    as it is."""
    if not s.calibrate or ep.noise == 0:
        return view
    return calibration.rescale_view(view, ep.scene.table_z)


def redrawn_outcome(ep, scorer, candidates: Candidates, view: int, s: BuildSettings, seed: int,
                    frontend=None) -> CloudOutcome:
    """The outcome of recorded view `view` drawn again (`REDRAW_STREAM`: new depth noise; new
    candidates and proposals from their own streams), fused with the recorded initial view."""
    again = calibrate_view(ep, world_episode.redraw_view(ep, view, REDRAW_STREAM), s)
    rng = np.random.default_rng([seed, REDRAW_CANDIDATE_STREAM])
    return score_views(ep, scorer, candidates, [[ep.views[ep.initial], again]], s, rng,
                       seed + REDRAW_SEED_OFFSET, frontend)[0]


#: `CloudOutcome` field -> dtype of the arrays stacked from it: `NAME` [R] over the recorded
#: views (each fused with the initial one) and `NAME_initial` of the initial view alone.
CLOUD_ARRAYS = {"ap": np.float32, "top_correct": np.bool_, "ap_gt": np.float32,
                "ap_gt_both": np.float32, "ap_fixed": np.float32,
                "top_correct_fixed": np.bool_, "num_candidates": np.int32,
                "num_positive": np.int32, "ap_net": np.float32, "net_valid": np.float32,
                "net_task": np.float32, "num_proposals": np.int32}
#: field -> fill of `NAME_step3` [P], each policy's three views (the fill where it took no
#: second view).
STEP3_ARRAYS = {"ap": np.float32(np.nan), "top_correct": np.False_,
                "ap_gt": np.float32(np.nan), "ap_gt_both": np.float32(np.nan),
                "ap_net": np.float32(np.nan), "num_positive": np.int32(-1)}
#: The fields of `NAME_redraw`, the oracle's view drawn again.
REDRAW_ARRAYS = ("ap", "ap_gt", "ap_gt_both", "ap_net")


class Recorded(NamedTuple):
    """The scored clouds of the recorded views: `first` of the initial view alone, `table` [R] of
    each recorded view fused with it, and the candidates they were drawn from."""

    candidates: Candidates
    first: CloudOutcome
    table: list


class Decisions(NamedTuple):
    """Every policy's choices: choice [P, 2] int32 (its first and second view, -1 where it took
    none) and seconds [P, 2] float32 (NaN where none)."""

    choice: np.ndarray
    seconds: np.ndarray


def score_recorded(ep, s: BuildSettings, scorer, frontend, seed: int, rng) -> Recorded:
    """Draws the episode's candidates and scores the initial view and every recorded view fused
    with it (from `rng`, the `CANDIDATE_STREAM`)."""
    candidates = episode_candidates(ep, s, rng)
    outcomes_ = score_view_sets(ep, scorer, candidates,
                                [[ep.initial]] + [[ep.initial, r] for r in range(s.views)], s,
                                rng, seed, frontend)
    return Recorded(candidates, outcomes_[0], outcomes_[1:])


def first_decisions(obs, seed: int, config: policies.PolicyConfig) -> Decisions:
    """Every policy's first view from the initial observation, timed; no second view yet."""
    registry = list(policies.POLICIES.values())
    choice = np.full((len(registry), 2), -1, np.int32)
    seconds = np.full((len(registry), 2), np.nan, np.float32)
    key = jax.random.PRNGKey(seed)
    for p, policy in enumerate(registry):
        d = decide(policy, jax.random.fold_in(key, p), obs, config)
        choice[p, 0], seconds[p, 0] = d.choice.index, d.seconds
    return Decisions(choice, seconds)


def second_decisions(ep, recorded: Recorded, first: Decisions, origin, s: BuildSettings, seed: int,
                     config: policies.PolicyConfig) -> Decisions:
    """`first` with each policy's second view after fusing its first, but for those that read
    the tabulated outcomes (the n = 3 table would need R^2 renders)."""
    choice, seconds = first.choice.copy(), first.seconds.copy()
    key = jax.random.PRNGKey(seed)
    for p, policy in enumerate(policies.POLICIES.values()):
        if policy.needs_view_outcomes:
            continue
        c1 = int(choice[p, 0])
        obs = observation(ep, sorted({ep.initial, c1}), origin,
                          recorded.table[c1].affordance_at, s,
                          np.random.default_rng([seed, SECOND_OBSERVATION_STREAM]))
        d = decide(policy, jax.random.fold_in(key, SECOND_DECISION_KEY + p), obs, config)
        choice[p, 1], seconds[p, 1] = d.choice.index, d.seconds
    return Decisions(choice, seconds)


def three_view_sets(ep, decisions: Decisions) -> dict:
    """sorted view set -> the policies whose three views it is, in first-seen order."""
    sets = {}
    for p, (c1, c2) in enumerate(decisions.choice.tolist()):
        if c2 >= 0:
            sets.setdefault(tuple(sorted({ep.initial, c1, c2})), []).append(p)
    return sets


def step3_arrays(ep, sets: dict, scored: list, num_policies: int) -> dict:
    """`NAME_step3` [P] (`STEP3_ARRAYS`) and `visible_step3` of the scored three-view clouds."""
    out = {f"{name}_step3": np.full(num_policies, fill) for name, fill in STEP3_ARRAYS.items()}
    out["visible_step3"] = np.full(num_policies, np.nan, np.float32)
    for views, outcome in zip(sets, scored):
        for p in sets[views]:
            for name in STEP3_ARRAYS:
                out[f"{name}_step3"][p] = getattr(outcome, name)
            out["visible_step3"][p] = ep.visible(views)
    return out


def cloud_arrays(recorded: Recorded) -> dict:
    """`NAME` [R] and `NAME_initial` of every `CLOUD_ARRAYS` field."""
    out = {}
    for name, dtype in CLOUD_ARRAYS.items():
        out[name] = np.array([getattr(r, name) for r in recorded.table], dtype)
        out[f"{name}_initial"] = dtype(getattr(recorded.first, name))
    return out


def redraw_arrays(view: int, redraw: CloudOutcome) -> dict:
    """`redraw_view` and `NAME_redraw` (`REDRAW_ARRAYS`) of the oracle's redrawn cloud."""
    return {"redraw_view": np.int32(view),
            **{f"{name}_redraw": np.float32(getattr(redraw, name)) for name in REDRAW_ARRAYS}}


def scene_arrays(ep, obs, origin, seed: int) -> dict:
    """The episode's own arrays: its views' visibility and occlusion, its seed and initial
    view, the initial observation (object frame at `origin`) and the task region."""
    return {
        "visible": np.array([ep.visible([ep.initial, r]) for r in range(len(ep.views))],
                            np.float32),
        "visible_initial": np.float32(ep.visible([ep.initial])),
        "initial_index": np.int32(ep.initial), "episode_seed": np.int64(seed),
        "view_positions": obs.view_positions,
        "points": obs.points, "affordance": obs.affordance, "mask": obs.mask,
        "obstacles": obs.obstacles, "obstacle_mask": obs.obstacle_mask,
        "num_occluders": np.int32(len(ep.scene.objects) - 1),
        "occluded_initial": np.float32(ep.occluded[ep.initial]),
        "occluded": ep.occluded.astype(np.float32),
        **region_arrays(ep, origin, seed),
    }


def build_row(pair: str, seed: int, s: BuildSettings, scorer, config: policies.PolicyConfig,
              frontend=None) -> dict:
    """The outcome row of one episode: name -> array (as `outcomes.ARRAYS`, without the E axis;
    `pair` is left to the caller, which knows the pair's column). `frontend`: the
    `frontend.NetworkFrontend` of `s.proposals == 'network'` (None: no network arrays).

    Render the episode, score its recorded views, observe the initial view, let every policy
    choose its first view, draw the oracle's view again, let every policy choose its second
    view, score each policy's three views, and record."""
    ep = make_episode(pair, seed, s)
    rng = np.random.default_rng([seed, CANDIDATE_STREAM])
    recorded = score_recorded(ep, s, scorer, frontend, seed, rng)
    origin = ep.fused([ep.initial]).target().points.mean(0)
    head = np.array([getattr(r, outcomes.HEADLINES[s.proposals]) for r in recorded.table],
                    np.float32)
    obs = observation(ep, [ep.initial], origin, recorded.first.affordance_at, s, rng,
                      view_outcomes=head)
    first = first_decisions(obs, seed, config)
    # The oracle's pick on this draw, drawn again: it is scored on the second draw.
    oracle_view = int(first.choice[list(policies.POLICIES).index("oracle"), 0])
    redraw = redrawn_outcome(ep, scorer, recorded.candidates, oracle_view, s, seed, frontend)
    # Task-NBV's terms of every view, so that its weights are swept by lookup.
    gains = policies.observation_task_gains(obs, config, unknown_term=True)
    decisions = second_decisions(ep, recorded, first, origin, s, seed, config)
    grasps_of = [chosen_grasps(recorded.table[int(c)], recorded.candidates, origin)
                 for c in decisions.choice[:, 0]]
    sets = three_view_sets(ep, decisions)
    scored3 = score_view_sets(ep, scorer, recorded.candidates, [list(v) for v in sets], s, rng,
                              seed, frontend)
    return {
        **cloud_arrays(recorded), **redraw_arrays(oracle_view, redraw),
        **step3_arrays(ep, sets, scored3, len(decisions.choice)),
        **scene_arrays(ep, obs, origin, seed),
        "num_truth": np.int32(len(recorded.candidates.truth)),
        "task_gains": np.stack([np.asarray(gains.rear),
                                np.asarray(gains.unknown)]).astype(np.float32),
        "policy_choice": decisions.choice, "policy_seconds": decisions.seconds,
        **{name: np.stack([g[name] for g in grasps_of]) for name in grasps_of[0]},
    }
