"""A synthetic benchmark outcome folder in the format of `planner.bench.outcomes` (tests only).

Sweeps and tuning are tested on these rather than on a built benchmark, because here the optimum
is known: scenes like the planner tests' (an object blob with a task bump, a clutter cluster beside
it, recorded views on a band) and per-view outcomes that are a known, noisy, decreasing function
of the planner's L_nbv at hidden weights (`true_w1`, `true_w2`), so a sweep has a findable optimum.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import planner
from planner.bench import outcomes, policies


def make_outcome_folder(folder, episodes=12, views=8, n=64, m=32, pairs=("pan:pour", "cup:drink"),
                        seed=0, true_w1=0.5, true_w2=0.1, noise=0.05) -> Path:
    """Writes `folder/outcomes.npz` and `folder/meta.json`; returns the folder.

    Episodes of `n` object points and `m` obstacles, `views` recorded views each; episode `e`
    shows instance `e // 2` of pair `e % len(pairs)`.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    cfg = planner.PlannerConfig(dbscan_eps=0.05)
    ring = np.asarray(planner.candidate_views(views, 0.5, cfg.min_elevation_deg,
                                              cfg.max_elevation_deg))
    points = rng.normal(scale=0.04, size=(episodes, n, 3))
    points -= points.mean(axis=1, keepdims=True)
    bump = points[np.arange(episodes), rng.integers(0, n, episodes)]
    affordance = np.exp(-np.sum((points - bump[:, None]) ** 2, -1) / 0.002)
    mask = rng.random((episodes, n)) > 0.05
    azimuth = rng.uniform(0, 2 * np.pi, episodes)
    centre = np.stack([0.12 * np.cos(azimuth), 0.12 * np.sin(azimuth), np.full(episodes, 0.04)], 1)
    obstacles = centre[:, None] + rng.normal(scale=0.03, size=(episodes, m, 3))
    obstacle_mask = rng.random((episodes, m)) > 0.1
    view_positions = np.broadcast_to(ring, (episodes, views, 3)).copy()
    f32 = lambda x: np.asarray(x, np.float32)
    inputs = dict(points=f32(points), affordance=f32(affordance), mask=mask,
                  obstacles=f32(obstacles), obstacle_mask=obstacle_mask,
                  view_positions=f32(view_positions))
    scenes = planner.Scene(inputs["points"], inputs["affordance"], mask, inputs["obstacles"],
                           obstacle_mask)
    truth = planner.plan_batch(scenes, inputs["view_positions"],
                               cfg.replace(w1=true_w1, w2=true_w2))
    total = np.asarray(truth.losses.total, np.float64)
    quality = np.exp(-6.0 * (total - total.min(axis=1, keepdims=True)))
    ap = np.clip(quality + rng.normal(scale=noise, size=quality.shape), 0, 1)
    ap_fixed = np.clip(quality + rng.normal(scale=noise, size=quality.shape), 0, 1)
    arrays = dict(
        ap=f32(ap), top_correct=ap > 0.7,
        # The ground-truth APs follow the same hidden optimum (the sweeps' default objective).
        ap_gt=f32(ap), ap_gt_initial=f32(rng.uniform(0.1, 0.4, episodes)),
        ap_gt_step3=np.full((episodes, 1), np.nan, np.float32),
        ap_gt_both=f32(ap * 0.8), ap_gt_both_initial=f32(rng.uniform(0.0, 0.2, episodes)),
        ap_gt_both_step3=np.full((episodes, 1), np.nan, np.float32),
        num_truth=np.full(episodes, 64, np.int32),
        # The network frontend's AP (the headline, the sweeps' default objective) too.
        ap_net=f32(ap * 0.9), ap_net_initial=f32(rng.uniform(0.0, 0.3, episodes)),
        ap_net_step3=np.full((episodes, 1), np.nan, np.float32),
        net_valid=f32(rng.uniform(0.5, 1, (episodes, views))),
        net_valid_initial=f32(rng.uniform(0.5, 1, episodes)),
        net_task=f32(rng.uniform(0, 0.5, (episodes, views))),
        net_task_initial=f32(rng.uniform(0, 0.5, episodes)),
        num_proposals=np.full((episodes, views), 32, np.int32),
        num_proposals_initial=np.full(episodes, 32, np.int32),
        redraw_view=np.ones(episodes, np.int64), ap_redraw=f32(ap[:, 1]),
        ap_gt_redraw=f32(ap[:, 1]), ap_gt_both_redraw=f32(0.8 * ap[:, 1]),
        ap_net_redraw=f32(0.9 * ap[:, 1]),
        task_gains=f32(rng.random((episodes, 2, views))
                       * (rng.random((episodes, 2, views)) > 0.3)),
        ap_fixed=f32(ap_fixed), top_correct_fixed=ap_fixed > 0.7,
        ap_initial=f32(rng.uniform(0.1, 0.4, episodes)),
        top_correct_initial=rng.random(episodes) > 0.7,
        ap_fixed_initial=f32(rng.uniform(0.1, 0.4, episodes)),
        visible=f32(rng.uniform(0, 1, (episodes, views))),
        pair=np.arange(episodes) % len(pairs), **inputs,
        # The build's own records, not read by sweeps: one policy that never ran a second view.
        top_correct_fixed_initial=rng.random(episodes) > 0.7,
        visible_initial=f32(rng.uniform(0, 0.3, episodes)),
        initial_index=np.zeros(episodes, np.int64), episode_seed=np.arange(episodes),
        policy_choice=np.zeros((episodes, 1, 2), np.int64),
        policy_seconds=np.zeros((episodes, 1, 2), np.float32),
        ap_step3=np.full((episodes, 1), np.nan, np.float32),
        top_correct_step3=np.zeros((episodes, 1), bool),
        visible_step3=np.full((episodes, 1), np.nan, np.float32),
        num_candidates=np.full((episodes, views), 128, np.int32),
        num_positive=np.rint(64 * ap).astype(np.int32),
        num_candidates_initial=np.full(episodes, 128, np.int32),
        num_positive_initial=np.full(episodes, 8, np.int32),
        num_positive_step3=np.full((episodes, 1), -1, np.int32),
        num_occluders=np.zeros(episodes, np.int32), occluded_initial=np.zeros(episodes, np.float32),
        occluded=np.zeros((episodes, views), np.float32),
        # What the HTML report draws: a few region points, no chosen grasps.
        region_points=f32(points[:, :4]), region_mask=np.ones((episodes, 4), bool),
        region_seen_initial=np.zeros((episodes, 4), bool),
        chosen_grasp_poses=np.zeros((episodes, 1, 2, 3, 4), np.float32),
        chosen_grasp_widths=np.zeros((episodes, 1, 2), np.float32),
        chosen_grasp_scores=np.zeros((episodes, 1, 2), np.float32),
        chosen_grasp_labels=np.zeros((episodes, 1, 2), np.int32),
        chosen_grasp_seen=np.zeros((episodes, 1, 2), bool),
        chosen_grasp_mask=np.zeros((episodes, 1, 2), bool))
    meta = dict(pairs=list(pairs), policies=["synthetic"],
                settings=dict(views=views, synthetic=True, proposals="network"),
                model="synthetic", seeds=dict(seed=seed),
                instances=[int(e // 2) for e in range(episodes)])
    outcomes.save_outcomes(folder, arrays, meta)
    return folder


def random_tables(counts=(3, 1, 4), views=6, seed=0, network=True, proposals="network",
                  excluded=()):
    """(tables, meta) of random values in the format of `outcomes.ARRAYS` that `check_tables`
    accepts: `counts[i]` episodes of pair i (0: a pair without rows), every registry policy
    (`policies.POLICIES`) run, `views` recorded views; the network arrays NaN without `network`.
    Shares are drawn on a 0.1 grid, so that ties and exact 0s and 1s occur."""
    rng = np.random.default_rng(seed)
    names = list(policies.POLICIES)
    pairs = [f"class{i}:task{i}" for i in range(len(counts))]
    pair = np.repeat(np.arange(len(counts)), counts)
    rng.shuffle(pair)
    sizes = {"E": len(pair), "R": views, "P": len(names), "N": 16, "M": 8, "Q": 4, "K": 3}
    tables = {}
    for name, (shape, kind) in outcomes.ARRAYS.items():
        dims = tuple(sizes[d] if isinstance(d, str) else d for d in shape)
        if kind == "f":
            tables[name] = (rng.integers(0, 11, dims) / 10).astype(np.float32)
        elif kind == "b":
            tables[name] = rng.random(dims) > 0.5
        else:
            tables[name] = rng.integers(0, 5, dims).astype(np.int32)
    e = len(pair)
    # Scenes the planner accepts: a small object, obstacles beside it, views 0.5 m away above it.
    tables["points"] = rng.normal(scale=0.03, size=(e, sizes["N"], 3)).astype(np.float32)
    tables["obstacles"] = (tables["points"][:, :sizes["M"]] + np.float32(0.15))
    up = rng.normal(size=(e, views, 3))
    up[..., 2] = np.abs(up[..., 2]) + 0.5
    tables["view_positions"] = (0.5 * up / np.linalg.norm(up, axis=-1, keepdims=True)).astype(
        np.float32)
    tables["pair"] = pair.astype(np.int32)
    tables["initial_index"] = rng.integers(0, views, e).astype(np.int32)
    tables["redraw_view"] = rng.integers(0, views, e).astype(np.int32)
    tables["num_truth"] += 1
    tables["num_candidates"] += 4
    tables["num_candidates_initial"] += 4
    tables["chosen_grasp_labels"] = rng.integers(-1, 2, tables["chosen_grasp_labels"].shape)
    tables["chosen_grasp_labels"] = tables["chosen_grasp_labels"].astype(np.int32)
    # Each policy's views differ from the initial one; 'initial' takes none, the oracle no second.
    initial = tables["initial_index"]
    choice = (initial[:, None, None] + rng.integers(1, views, (e, len(names), 2))) % views
    choice[:, names.index("initial")] = initial[:, None]
    choice[:, names.index("initial"), 1] = -1
    choice[:, names.index("oracle"), 1] = -1
    tables["policy_choice"] = choice.astype(np.int32)
    for name in ("ap_step3", "ap_gt_step3", "ap_gt_both_step3", "ap_net_step3",
                 "visible_step3", "policy_seconds"):
        tables[name][:, names.index("oracle")] = np.nan
    tables["num_positive_step3"][:, names.index("oracle")] = -1
    if not network:
        for name in ("ap_net", "ap_net_initial", "ap_net_step3", "ap_net_redraw", "net_valid",
                     "net_valid_initial", "net_task", "net_task_initial"):
            tables[name][...] = np.nan
    meta = {"pairs": pairs, "policies": names, "model": "random",
            "settings": {"proposals": proposals, "protocol": "hidden", "episodes": max(counts),
                         "views": views},
            "excluded": list(excluded)}
    outcomes.check_tables(tables, meta)
    return tables, meta
