"""The `jaxgrasp plan --demo` job: one benchmark episode, every policy's next view, scored.

    result = run_demo(DemoOptions(class_name='pan', task='pour', oracle_affordance=True))
    print(format_report(result))

It is one episode of the view-planning benchmark (`planner.bench.rows`), by default of its
'hidden' protocol: an unseen target alone, an initial view that sees under 30 % of the task region,
recorded views on the hemisphere, sensor noise. Grasp candidates anchored at observed contacts are
scored by the shipped GCNGrasp-v2 (or the oracle of `oracle_affordance`); each policy of
`planner.bench.policies` picks the next recorded view, which is fused with the initial one and its
candidates scored. With `refine`, Affordance-VP's
view is refined by gradient (`planner.refine`) and the free-form pose snapped to the nearest
recorded view.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

import planner
from jaxgrasp.files import check_out_file
from jaxgrasp.world import episode as world_episode
from planner.bench import build, policies, rows
from planner.bench.figures import draw_demo, yes_no
from planner.bench.scoring import ModelScorer, OracleScorer

#: The policies the demo compares (the oracle needs every view's outcome, so it is left out).
DEMO_POLICIES = ("affordance_vp", "task_nbv", "affordance_ig", "entropy_ig", "rear_side_ig",
                 "top", "opposite", "farthest", "random")


@dataclasses.dataclass(frozen=True)
class DemoOptions:
    """Settings of `run_demo`.

    Attributes:
      class_name, task: the target's catalog class and the task (its region must exist).
      seed: the episode seed (scene, grasps, subsets derive from it).
      protocol: the benchmark protocol of the episode ('paper', 'hidden', 'clutter').
      oracle_affordance: affordance and grasp scores from the world's part labels, no model.
      refine: refine Affordance-VP's view by gradient and snap it to the recorded views.
      out: PNG path, or None for no figure. checkpoint: model folder (default: the shipped one).
      num_views: recorded views R. image_scale: of the 640x480 camera.
      candidates, cloud_points, obstacle_points, noise: as in `planner.bench.build.BuildSettings`.
      report: keep the episode as an outcome row for the HTML report (`DemoResult.row`; one more
        Task-NBV call, with its compilation).
      proposals: also propose with the shipped proposal network on each fused cloud (the
        benchmark's headline frontend, `planner.bench.frontend`; its AP is `ViewOutcome.ap_net`).
    """

    class_name: str = "pan"
    task: str = "pour"
    seed: int = 0
    protocol: str = "hidden"
    oracle_affordance: bool = False
    refine: bool = False
    out: str | None = "demo.png"
    checkpoint: str | None = None
    num_views: int = 48
    image_scale: float = 0.5
    candidates: int = 128
    cloud_points: int = 2048
    obstacle_points: int = 4096
    noise: float = 1.0
    report: bool = False
    proposals: bool = True


@dataclasses.dataclass(frozen=True)
class ViewOutcome:
    """A policy's next view and its outcome on the fused (initial + that view) cloud.

    Attributes:
      index: the recorded view; ap, top_correct: of the candidates scored on the fused cloud;
      ap_gt, ap_gt_both: their AP against the episode's ground-truth task grasps (one observed
      contact enough / both contacts observed, `planner.bench.scoring.ground_truth_ap`);
      ap_net, net_valid: the proposal network's AP against them, and the share of its proposals
      the mesh judge finds valid (NaN without the network);
      visible: share of the task region either view sees; seconds: the decision time (warm: the
      policy's second call; its first, with compilation, is in `DemoResult.latency`)."""

    index: int
    ap: float
    ap_gt: float
    ap_gt_both: float
    ap_net: float
    net_valid: float
    top_correct: bool
    visible: float
    seconds: float


@dataclasses.dataclass(frozen=True)
class DemoResult:
    """What `run_demo` did. Positions are in the object frame unless named `_world`.

    Attributes:
      options, score_source ('model' or 'oracle'), episode (the `Episode`).
      origin_world: [3] the object frame's origin (mean of the initial target points).
      ap_before, top_correct_before, visible_before: of the initial view alone;
      before: its `ViewOutcome` (index the initial view, no decision time).
      policies: name -> `ViewOutcome`, in `DEMO_POLICIES` order (Affordance-VP first).
      ap_after, top_correct_after, visible_after, planned_pose_world: Affordance-VP's.
      initial_pose_world: [4, 4].
      points [N, 3], affordance [N], target_mask / high_mask [N] bool, obstacles [M, 3]: valid
        planner inputs and its target cluster; new_points [K, 3]: target points first seen from
        the planned view; candidates [R, 3] the recorded views; losses: 'orient', 'occ', 'elev',
        'total' -> [R]; best_index: the planner's argmin.
      refined: None, or dict position [3], total, improved, snapped (recorded view index).
      latency: stage -> seconds; figure: the PNG written, or None.
      row: None unless `options.report`; then the episode as a benchmark outcome row
        (`planner.bench.outcomes.ARRAYS` names without the E axis, P = the policies above; the
        per-view APs NaN but at the chosen views), for the HTML report
        (`planner.bench.report.demo_episode`).
    """

    options: DemoOptions
    score_source: str
    episode: world_episode.Episode
    origin_world: np.ndarray
    ap_before: float
    top_correct_before: bool
    visible_before: float
    policies: dict
    before: ViewOutcome
    ap_after: float
    top_correct_after: bool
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
    latency: dict
    figure: str | None
    row: dict | None


def _timed(latency: dict, name: str, fn, *args, **kw):
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args, **kw))
    latency[name] = time.perf_counter() - start
    return out


def report_row(ep, obs, candidates: rows.Candidates, scored: dict, chosen: dict, origin,
               config: policies.PolicyConfig) -> dict:
    """`DemoResult.row`: `scored` maps the chosen views to their `rows.CloudOutcome`, `chosen`
    the policies to their `ViewChoice`."""
    per_view = {k: np.full(len(ep.poses), np.nan, np.float32) for k in ("ap", "ap_gt",
                                                                      "ap_gt_both", "ap_net")}
    for index, outcome in scored.items():
        for k in per_view:
            per_view[k][index] = getattr(outcome, k)
    gains = policies.observation_task_gains(obs, config, unknown_term=True)
    grasps = [rows.chosen_grasps(scored[c.index], candidates, origin) for c in chosen.values()]
    return {
        **per_view, "occluded": ep.occluded.astype(np.float32),
        "visible": np.array([ep.visible([ep.initial, i]) for i in range(len(ep.poses))],
                            np.float32),
        "task_gains": np.stack([np.asarray(gains.rear), np.asarray(gains.unknown)]),
        "points": obs.points, "affordance": obs.affordance, "mask": obs.mask,
        "obstacles": obs.obstacles, "obstacle_mask": obs.obstacle_mask,
        "view_positions": obs.view_positions, "initial_index": np.int32(ep.initial),
        "episode_seed": np.int64(ep.seed),
        "policy_choice": np.array([[c.index, -1] for c in chosen.values()], np.int32),
        **rows.region_arrays(ep, origin, ep.seed),
        **{name: np.stack([g[name] for g in grasps]) for name in grasps[0]},
    }


def run_demo(opts: DemoOptions = DemoOptions(), scorer=None) -> DemoResult:
    """Runs the demo (see the module docstring); deterministic per `opts.seed`.

    Raises:
      ValueError: `opts.out` cannot be written (checked first), a bad pair, or no episode draw
        with a hidden initial view. ModelNotFoundError: no model and not `oracle_affordance`.
    """
    check_out_file(opts.out, "--out", "demo.png")
    latency: dict[str, float] = {}
    if opts.oracle_affordance:
        scorer = OracleScorer()
    elif scorer is None:
        scorer = _timed(latency, "model load", ModelScorer, opts.checkpoint)
    settings = build.BuildSettings(pairs=(f"{opts.class_name}:{opts.task}",),
                                   views=opts.num_views, protocol=opts.protocol,
                                   noise=opts.noise, image_scale=opts.image_scale,
                                   candidates=opts.candidates, fixed_grasps=0,
                                   cloud_points=opts.cloud_points,
                                   obstacle_points=opts.obstacle_points)
    build.check_settings(settings)
    frontend = _timed(latency, "proposal network load", build.make_frontend, settings) \
        if opts.proposals else None
    ep = _timed(latency, "episode (render every recorded view)", rows.make_episode,
                settings.pairs[0], opts.seed, settings, hidden_fallback=True)
    rng = np.random.default_rng([opts.seed, 1])
    candidates = _timed(latency, "grasp pool", rows.episode_candidates, ep, settings, rng)
    before = _timed(latency, "candidates, proposals + scores", rows.score_view_sets, ep, scorer,
                    candidates, [[ep.initial]], settings, rng, opts.seed, frontend)[0]
    origin = ep.fused([ep.initial]).target().points.mean(0)
    obs = rows.observation(ep, [ep.initial], origin, before.affordance_at, settings, rng)
    config = policies.PolicyConfig()
    chosen, seconds = {}, {}
    for p, name in enumerate(DEMO_POLICIES):
        # The first call compiles; the decision time is the warm second call's (same answer).
        first = rows.decide(policies.POLICIES[name], jax.random.PRNGKey(p), obs, config)
        chosen[name], seconds[name] = rows.decide(policies.POLICIES[name],
                                                  jax.random.PRNGKey(p), obs, config)
        latency[f"{name} first call (compile)"] = first.seconds
        latency[f"{name} decision"] = seconds[name]
    plan_args = (obs.scene, obs.view_positions, config.planner)
    result = planner.plan(*plan_args)
    refined = None
    if opts.refine:
        ref = _timed(latency, "refine", planner.refine, result, *plan_args)
        snapped = world_episode.snap_to_recorded(obs.view_positions, np.asarray(ref.position))
        refined = {"position": np.asarray(ref.position), "total": float(ref.total),
                   "improved": bool(ref.improved), "snapped": snapped}
        if refined["improved"] and not obs.visited[snapped]:
            chosen["affordance_vp"] = dataclasses.replace(
                chosen["affordance_vp"], index=snapped, position=obs.view_positions[snapped])
    indices = sorted({c.index for c in chosen.values()})
    scored = dict(zip(indices, _timed(latency, "score the chosen views", rows.score_view_sets,
                                      ep, scorer, candidates, [[ep.initial, i] for i in indices],
                                      settings, rng, opts.seed, frontend)))
    outcomes = {name: ViewOutcome(c.index, scored[c.index].ap, scored[c.index].ap_gt,
                                  scored[c.index].ap_gt_both, scored[c.index].ap_net,
                                  scored[c.index].net_valid, scored[c.index].top_correct,
                                  ep.visible([ep.initial, c.index]), seconds[name])
                for name, c in chosen.items()}
    first = ViewOutcome(ep.initial, before.ap, before.ap_gt, before.ap_gt_both, before.ap_net,
                        before.net_valid, before.top_correct, ep.visible([ep.initial]),
                        float("nan"))
    planned = outcomes["affordance_vp"]
    fused = ep.fused([ep.initial, planned.index]).target()
    new = np.all(fused.viewpoints == ep.views[planned.index].viewpoint, axis=1)
    out = DemoResult(
        options=opts, score_source="oracle" if opts.oracle_affordance else "model", episode=ep,
        origin_world=origin, ap_before=before.ap, top_correct_before=before.top_correct,
        visible_before=ep.visible([ep.initial]), policies=outcomes, before=first,
        ap_after=planned.ap,
        top_correct_after=planned.top_correct, visible_after=planned.visible,
        initial_pose_world=ep.poses[ep.initial], planned_pose_world=ep.poses[planned.index],
        points=obs.points[obs.mask], affordance=obs.affordance[obs.mask],
        target_mask=np.asarray(result.target_mask)[obs.mask],
        high_mask=np.asarray(result.high_mask)[obs.mask],
        obstacles=obs.obstacles[obs.obstacle_mask], new_points=fused.points[new] - origin,
        candidates=obs.view_positions,
        losses={k: np.asarray(getattr(result.losses, k)) for k in ("orient", "occ", "elev",
                                                                  "total")},
        best_index=int(result.best_index), refined=refined, latency=latency, figure=None,
        row=report_row(ep, obs, candidates, scored, chosen, origin, config) if opts.report
        else None)
    if opts.out:
        out = dataclasses.replace(out, figure=str(draw_demo(out, opts.out)))
    return out


def format_report(r: DemoResult) -> str:
    """The demo's printed summary."""
    o, ep = r.options, r.episode
    source = ("GCNGrasp-v2 logits; affordance from the model's z''" if r.score_source == "model"
              else "ORACLE (no model): affordance exp(-d/sigma) from the world's part labels; "
                   "grasp score = that affordance at the grasp centre's nearest observed point x "
                   "exp(-distance of its contacts to the observed points / sigma_seen)")
    lines = [
        f"episode: {o.class_name} / {o.task!r}, seed {o.seed} (draw {ep.attempt}), "
        f"{len(ep.scene.objects) - 1} occluders; initial view {ep.initial} of "
        f"{len(ep.poses)} recorded views",
        "candidates: pool grasps anchored at observed contacts, labelled from the mesh parts",
        f"scores: {source}",
        f"target cluster: {int(r.target_mask.sum())} of {len(r.points)} cloud points",
        f"Affordance-VP: view {r.policies['affordance_vp'].index}, L_nbv "
        f"{r.losses['total'][r.best_index]:.4f} (orient {r.losses['orient'][r.best_index]:.3f}, "
        f"occ {r.losses['occ'][r.best_index]:.3f}, elev {r.losses['elev'][r.best_index]:.3f})",
    ]
    if r.refined is not None:
        lines.append(f"refine: L_nbv -> {r.refined['total']:.4f}, snapped to recorded view "
                     f"{r.refined['snapped']}" + ("" if r.refined["improved"]
                                                  else " (no improvement; kept the candidate)"))
    lines += ["", "AP net: the proposal network's grasps on the fused cloud, judged on the mesh, "
                  "ranked by the model, against the episode's ground-truth task grasps (the "
                  "benchmark's headline; valid: the share the judge accepts); AP seen / AP "
                  "1-contact: the mesh pool's candidates, a candidate counting when both / one of "
                  "its contacts were observed (the bounds); AP: of the candidates alone",
              f"{'next view':32s}{'view':>6s}{'AP net':>8s}{'valid':>7s}{'AP seen':>9s}"
              f"{'AP 1-contact':>13s}{'AP':>7s}{'top grasp':>11s}{'visible':>9s}"
              f"{'decision ms (warm)':>20s}"]
    rows = [("none (initial view only)", r.before)]
    rows += [(policies.POLICIES[name].title, v) for name, v in r.policies.items()]
    lines += [f"{title:32s}{v.index:6d}{v.ap_net:8.3f}{v.net_valid:7.2f}{v.ap_gt_both:9.3f}"
              f"{v.ap_gt:13.3f}{v.ap:7.3f}{yes_no(v.top_correct):>11s}{v.visible:9.1%}"
              + ("" if np.isnan(v.seconds) else f"{1e3 * v.seconds:20.1f}") for title, v in rows]
    lines += ["", "latency (s): " + ", ".join(f"{k} {v:.3f}" for k, v in r.latency.items())]
    if r.figure:
        lines.append(f"figure: {r.figure}")
    return "\n".join(lines)
