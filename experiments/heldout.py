"""The model on object instances no data set ever drew: per (class, task) AP against the base
rate, and E_peak, on complete surface clouds and on single rendered views.

    python -m experiments.heldout [--checkpoint DIR] [--instances 3] [--points 4096] \
        [--grasps 64] [--seed 1000] [--shapes generator|foreign] [--out results/heldout]

For every class, `--instances` new shapes (`make_object(class, seed)` with seeds from a stream
that `make_dataset` never uses) at random yaws; the complete cloud is `--points` area-weighted
surface points, the partial cloud one rendered view from a random eye (elevation 15-75 degrees);
`--grasps` antipodal grasps from `sample_grasps`, labelled for every task the class affords
(`task_labels`; only label 1 is positive). Each (class, task) pair pools its instances' grasps:
AP, base rate (the positive fraction, a random ranking's expected AP) and lift
(AP - base) / (1 - base). E_peak uses the docs/spec.md#5 representative point of each
(instance, task)
and the bounding box of the cloud the model saw. Writes `heldout.json`, prints the tables.
`--shapes foreign` draws the six classes of `experiments/foreign_shapes.py` instead (built from
other primitives, with part shapes and proportions the generator never draws).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.common import machine_line
from experiments import foreign_shapes
from jaxgrasp import gripper
from jaxgrasp.data.clouds import subsample_and_pad
from jaxgrasp.models import load_model, score_grasps
from jaxgrasp.supervision import representative_point
from jaxgrasp.world import camera, catalog, grasps, scene, shapes
from train import metrics
from train.partial_views import random_eyes


def instances(cls: str, count: int, seed: int, source: str = "generator"):
    """`count` new placed shapes of `cls`: the world's generator with seeds offset far from
    make_dataset's 31-bit draws, or (source "foreign") `experiments.foreign_shapes`."""
    rng = np.random.default_rng([seed, catalog.CLASSES.index(catalog.get_class(cls))])
    for _ in range(count):
        shape_seed = (1 << 31) + int(rng.integers(1 << 30))
        obj = (foreign_shapes.make_foreign(cls, rng) if source == "foreign"
               else shapes.make_object(cls, shape_seed))
        yield scene.place(obj, float(rng.uniform(0, 2 * np.pi))), rng


def clouds(obj, rng, points: int) -> dict[str, np.ndarray]:
    """{'complete': [points, 3] surface samples, 'partial': one rendered view of it}."""
    complete = obj.sample_surface(points, rng)[0].astype(np.float32)
    sc = scene.Scene((obj,))
    eye = random_eyes(rng, 1, radius=(0.5, 0.6), elevation_deg=(15.0, 75.0))[0]
    view = scene.observe(sc, camera.look_at_pose(sc.centre + eye, sc.centre))
    return {"complete": complete, "partial": view.points[view.object_index == 0].astype(np.float32)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default=None, help="model folder (default: the shipped model)")
    p.add_argument("--instances", type=int, default=3)
    p.add_argument("--points", type=int, default=4096)
    p.add_argument("--grasps", type=int, default=64)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--shapes", choices=("generator", "foreign"), default="generator",
                   help="new seeds of the world's generator, or the foreign builders "
                        "(experiments/foreign_shapes.py: other primitives and proportions)")
    p.add_argument("--out", default=None, help="default results/heldout (results/foreign)")
    args = p.parse_args()
    args.out = args.out or ("results/foreign" if args.shapes == "foreign" else "results/heldout")
    print(machine_line())
    model, variables, config, graph = load_model(args.checkpoint)
    pooled: dict = {}
    peaks: dict = {"complete": [], "partial": []}
    shown: dict = {}        # class -> the first instance's field for its rarest task (the figure)
    jobs = [(c.name, t) for c in catalog.CLASSES for t in catalog.TASKS
            if catalog.task1_label(c.name, t) in catalog.TASK1_POSITIVE]
    names = [c.name for c in catalog.CLASSES
             if args.shapes == "generator" or c.name in foreign_shapes.FOREIGN]
    for cls in tqdm(names, desc="classes"):
        for obj, rng in instances(cls, args.instances, args.seed, args.shapes):
            # Wide foreign shapes reject more antipodal candidates (gripper width, collisions).
            gs = grasps.sample_grasps(obj, args.grasps, rng,
                                      candidates=4000 if args.shapes == "foreign" else 1000)
            poses = np.asarray(gs.poses, np.float32)
            tasks = [t for c, t in jobs if c == cls]
            for setting, cloud in clouds(obj, rng, args.points).items():
                # One subsample of the cloud for every task; blocks of all tasks x `--grasps`
                # grasps (one compile for every class).
                pts, mask = subsample_and_pad(cloud, config.num_points, rng)
                scored = score_grasps(model, variables, graph, [pts[mask]] * len(tasks),
                                      [poses] * len(tasks), catalog.get_class(cls).synset, tasks,
                                      seed=None, cloud_chunk=len(catalog.TASKS),
                                      grasp_chunk=args.grasps)
                labels = {t: grasps.task_labels(gs, obj.part_names,
                                                catalog.allowed_parts(cls, t)) == 1 for t in tasks}
                rare = min(tasks, key=lambda t: (labels[t].mean() == 0, labels[t].mean()))
                if setting == "complete" and cls not in shown:
                    k = tasks.index(rare)
                    shown[cls] = (rare, pts[mask], scored[k].affordance_points,
                                  scored[k].affordance,
                                  np.asarray(gripper.grasp_centres(poses))[labels[rare]])
                for k, task in enumerate(tasks):
                    y = labels[task]
                    s, lab = pooled.setdefault((setting, f"{cls}/{task}"), ([], []))
                    s += scored[k].logits.tolist()
                    lab += y.tolist()
                    u, has = representative_point(gripper.grasp_centres(poses),
                                                  y.astype(np.float32), np.ones(len(y), bool))
                    if bool(has):
                        peaks[setting].append(float(metrics.peak_errors(
                            scored[k].affordance[None], scored[k].affordance_points[None],
                            np.asarray(u)[None], pts[None], mask[None])[0]))
    report = {"machine": machine_line(), "args": vars(args), "settings": {}}
    for setting in ("complete", "partial"):
        keys = sorted(k for st, k in pooled if st == setting)
        scores = np.concatenate([pooled[(setting, k)][0] for k in keys])
        labels = np.concatenate([pooled[(setting, k)][1] for k in keys])
        names = np.concatenate([[k] * len(pooled[(setting, k)][0]) for k in keys])
        table = metrics.pair_table(scores, labels, [k.split("/")[0] for k in names],
                                   [k.split("/")[1] for k in names])
        low, untestable = metrics.low_lift_pairs(table, 0.3)
        testable = [v["AP"] for k, v in table.items() if k not in untestable]
        summary = {"mean_AP": float(np.mean([v["AP"] for v in table.values()])),
                   "mean_AP_testable": float(np.mean(testable)),
                   "E_peak": float(np.mean(peaks[setting])),
                   "pairs": len(table), "low_lift": low, "all_positive": untestable, "table": table}
        report["settings"][setting] = summary
        print(f"\n{setting}: mean AP over {len(table)} (class, task) pairs "
              f"{summary['mean_AP']:.3f} ({summary['mean_AP_testable']:.3f} over the "
              f"{len(testable)} with a negative grasp), "
              f"E_peak {summary['E_peak']:.3f}, {len(low)} pairs with lift < 0.3 {low}; "
              f"every grasp positive: {untestable}")
        print("| class/task | AP | base | lift |\n|---|---|---|---|")
        for k, v in table.items():
            print(f"| {k} | {v['AP']:.3f} | {v['base']:.3f} | {v['lift']:.2f} |")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "heldout.json").write_text(json.dumps(report, indent=1))
    draw_fields(shown, out / "fields.png", args.shapes)
    print(f"wrote {out / 'heldout.json'} and {out / 'fields.png'}")


def draw_fields(shown: dict, path: Path, source: str) -> None:
    """One 3D panel per class: the affordance field of its first instance (complete cloud, grey)
    for its rarest task, and that task's positive grasp centres (green crosses)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(len(shown), 5)
    rows = -(-len(shown) // cols)
    fig = plt.figure(figsize=(3.2 * cols, 3.2 * rows))
    for i, (cls, (task, cloud, points, field, positives)) in enumerate(shown.items()):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        ax.scatter(*cloud.T, c="0.85", s=1)
        order = np.argsort(field)                       # the peak drawn last, largest
        rel = field[order] / max(float(field.max()), 1e-12)
        ax.scatter(*points[order].T, c=rel, cmap="magma", vmin=0.0, vmax=1.0, s=6 + 40 * rel)
        if len(positives):
            ax.scatter(*positives.T, marker="x", c="limegreen", s=30, linewidths=1.2)
        ax.set_title(f"{cls} / {task}", fontsize=9)
        ax.set_axis_off()
        ax.set_box_aspect(np.ptp(cloud, axis=0) + 1e-6)
    fig.suptitle("affordance field z'' (softmax; dark = 0, bright = its peak) and the task's "
                 "positive grasps (x); "
                 f"{source} shapes", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


if __name__ == "__main__":
    main()
