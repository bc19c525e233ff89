"""Does `planner.refine` raise AP? The refined (off-ring) view rendered and scored, beside the
recorded view Affordance-VP picks and the recorded view the refined pose snaps to.

Per episode (the benchmark's episodes of `--protocol`, seed `--seed`, the shipped model): the
initial observation as in a build, `planner.plan` over the recorded views (its choice: the
"snapped" baseline), `planner.refine` from there; the refined camera (looking at the scene centre,
as the recorded views do) is rendered with the episode's sensor noise, fused with the initial
view, and its candidates scored like any cloud of the build. Prints the mean AP against the
ground-truth grasps (both APs of `planner.bench.scoring.ground_truth_ap`) of the three, over
episodes, with bootstrap intervals, and how often refine lowered the exact L_nbv (only then does
the planner leave its recorded view, as the demo does).

Run: python -m experiments.refine [--pairs paper] [--episodes 5] [--protocol hidden]
"""

from __future__ import annotations

import argparse

import numpy as np

import planner
from benchmarks.common import machine_line
from jaxgrasp.world import camera
from jaxgrasp.world import episode as world_episode
from jaxgrasp.world import scene as world_scene
from planner.bench import build, policies, rows
from planner.bench.results import bootstrap_interval


def _refined_outcomes(pair: str, seed: int, s, scorer) -> dict:
    ep = rows.make_episode(pair, seed, s)
    rng = np.random.default_rng([seed, 1])
    candidates = rows.episode_candidates(ep, s, rng)
    first = rows.score_view_sets(ep, scorer, candidates, [[ep.initial]], s, rng, seed)[0]
    origin = ep.fused([ep.initial]).target().points.mean(0)
    obs = rows.observation(ep, [ep.initial], origin, first.affordance_at, s, rng)
    config = policies.PolicyConfig().planner
    args = (obs.scene, obs.view_positions, config)
    result = planner.plan(*args)
    chosen = int(result.best_index)
    ref = planner.refine(result, *args)
    # Without an improvement of the exact L_nbv the planner keeps its recorded view.
    position = (np.asarray(ref.position, np.float64) + origin if bool(ref.improved)
                else ep.view_positions[chosen])
    snapped = world_episode.snap_to_recorded(ep.view_positions, position)
    pose = camera.look_at_pose(position, ep.scene.centre)
    view = world_scene.observe(ep.scene, pose, ep.intrinsics, noise=ep.noise,
                               noise_rng=np.random.default_rng([seed, 7]) if ep.noise else None)
    lists = [[ep.views[ep.initial], ep.views[chosen]], [ep.views[ep.initial], view],
             [ep.views[ep.initial], ep.views[snapped]]]
    scored = rows.score_views(ep, scorer, candidates, lists, s, rng, seed)
    moved = float(np.linalg.norm(position - ep.view_positions[chosen]))
    return {"chosen": scored[0], "refined": scored[1], "snapped": scored[2],
            "improved": bool(ref.improved), "moved": moved}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pairs", default="paper")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--protocol", default="hidden")
    parser.add_argument("--seed", type=int, default=2)
    args = parser.parse_args()
    print(machine_line())
    s = build.BuildSettings(pairs=build.parse_pairs(args.pairs), episodes=args.episodes,
                            protocol=args.protocol, seed=args.seed)
    scorer = build.make_scorer(s)
    rows_out = [_refined_outcomes(pair, build.episode_seed(s.seed, pair, k), s, scorer)
                for pair in s.pairs for k in range(s.episodes)]
    print(f"{len(rows_out)} episodes ({args.protocol}, seed {args.seed}, pairs {args.pairs}); "
          f"refine lowered L_nbv in {sum(r['improved'] for r in rows_out)}, moving the camera by "
          f"{np.median([r['moved'] for r in rows_out if r['improved']] or [0.0]) * 100:.1f} cm "
          "(median of those)")
    for metric in ("ap_gt_both", "ap_gt", "ap"):
        cells = []
        for name in ("chosen", "refined", "snapped"):
            mean, lo, hi, _ = bootstrap_interval([getattr(r[name], metric) for r in rows_out])
            cells.append(f"{name} {100 * mean:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]")
        diff = bootstrap_interval([getattr(r["refined"], metric) - getattr(r["chosen"], metric)
                                   for r in rows_out])
        print(f"{metric:>11}: " + " | ".join(cells)
              + f" | refined - chosen {100 * diff.mean:+.1f} [{100 * diff.lo:+.1f}, "
                f"{100 * diff.hi:+.1f}]")


if __name__ == "__main__":
    main()
