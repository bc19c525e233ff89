r"""Quality and speed of the grasp-proposal network, beside the benchmark's two mesh rules.

    python -m experiments.proposals [--model DIR] [--instances 3] [--draws 2] \
        [--out results/proposals]
    python -m experiments.proposals --noise 0 --no-timing --out results/proposals/noise0
    python -m experiments.proposals --timing-only --out results/proposals   # timing.json
    python -m experiments.proposals --table-scale --no-timing \
        --out results/proposals/table_scale

Objects: held-out generator shapes (`HELD_OUT_SHAPE_SEEDS`, never trained on; every class) and
the foreign shapes (`experiments/foreign_shapes.py`: other primitives and proportions), each alone
on the table at a random yaw. Settings: one noisy view, and two fused noisy views (the
benchmark's depth noise; views from the planner's band, 0.6 m away). Per cloud:

- network: `propose_grasps` (128 proposals, best first), each executed from the full opening
  (`EXECUTION_OPENING`), with the table at z = 0 given (`table_z`);
- mesh (one contact): the pool's grasps with one contact observed (the benchmark's rule);
- mesh (both contacts): the pool's grasps with both contacts observed.

Success is the mesh judge's (`jaxgrasp.world.judge`: collision-free, closing, antipodal) for the
top 1 / 10 / 50; the mesh rules have no ranking (their first n, in pool order). Coverage at K:
the share of the object's valid mesh grasps (its pool) whose centre lies within 2 cm of one of the
first K proposals' centres (as Contact-GraspNet and 6-DoF GraspNet report it). Per (class, task):
the share of the top 50 that are valid and on the task part (TaskGrasp label 1).
Timing: `propose_grasps` warm on a 16,384-point cloud, and `grasps_for_task` cold and warm.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from benchmarks.common import machine_line, time_call
from experiments.foreign_shapes import FOREIGN, make_foreign
from jaxgrasp.models import load_proposal_model, propose_grasps
from jaxgrasp.models.proposing import EXECUTION_OPENING
from jaxgrasp.world import calibration, catalog, judge, proposals, shapes
from jaxgrasp.world import scene as world_scene
from train.proposal_data import HELD_OUT_SHAPE_SEEDS, shape_seed

TOPS = (1, 10, 50)
COVERAGE_K = (1, 5, 10, 25, 50, 100, 128)
COVERAGE_RADIUS = 0.02
FRONTENDS = ("network", "mesh (one contact)", "mesh (both contacts)")


def objects(instances: int):
    """(set name, PartMesh) of every object measured."""
    for c in catalog.CLASSES:
        for k in range(instances):
            yield "held-out", shapes.make_object(c.name,
                                                 shape_seed(c.name, k, HELD_OUT_SHAPE_SEEDS))
    for name in sorted(FOREIGN):
        for k in range(instances):
            yield "foreign", make_foreign(name, np.random.default_rng([77, k]))


def observe(obj, views: int, rng, noise: float = 1.0, table_scale: bool = False):
    """(target, its fused cloud) of `views` random views; with `table_scale` each view's depth
    scale is first recovered from the table (`jaxgrasp.world.calibration`)."""
    scene = world_scene.make_scene(obj, rng)
    poses = world_scene.candidate_poses(scene, 24)
    picked = rng.choice(len(poses), views, replace=False)
    seen = [world_scene.observe(scene, poses[i], noise_rng=rng if noise > 0 else None,
                                noise=max(noise, 1e-6)) for i in picked]
    if table_scale:
        seen = [calibration.rescale_view(v) for v in seen]
    cloud = world_scene.fuse(seen)
    return scene.target, cloud.target()


def coverage(pool_centres, centres) -> float:
    if len(centres) == 0:
        return 0.0
    d, _ = cKDTree(centres).query(pool_centres, distance_upper_bound=COVERAGE_RADIUS)
    return float(np.isfinite(d).mean())


def measure_cloud(net, variables, target, cloud, rng, key) -> dict:
    pool = proposals.make_pool(target, rng, contacts=4000)
    pool_centres = pool.poses[:, :3, 3]
    props = propose_grasps(net, variables, cloud.points, count=max(COVERAGE_K), key=key,
                           table_z=0.0)
    keep = np.asarray(props.mask)
    poses = np.asarray(props.poses)[keep].astype(np.float64)
    widths = np.full(len(poses), EXECUTION_OPENING)
    sets = {"network": (poses, widths)}
    for name, both in (("mesh (one contact)", False), ("mesh (both contacts)", True)):
        index = proposals.anchored(pool, cloud.points, max(COVERAGE_K), rng, both_contacts=both)
        sets[name] = (pool.poses[index].astype(np.float64), pool.widths[index].astype(np.float64))
    out = {}
    for name, (p, w) in sets.items():
        verdict = judge.judge_grasps(target, p, np.minimum(w, 0.08)) if len(p) else None
        valid = verdict.valid if verdict is not None else np.zeros(0, bool)
        rec = {f"top{n}": float(valid[:n].mean()) if len(valid) else float("nan") for n in TOPS}
        rec["count"] = int(len(p))
        rec["coverage"] = {k: coverage(pool_centres, p[:k, :3, 3]) for k in COVERAGE_K}
        rec["success_at"] = {k: float(valid[:k].mean()) if len(valid) else float("nan")
                             for k in COVERAGE_K}
        rec["task"] = {}
        for task in catalog.get_class(target.class_name).tasks:
            allowed = catalog.allowed_parts(target.class_name, task)
            if allowed and verdict is not None:
                labels = judge.task_labels_judged(verdict, target.part_names, allowed)[:50]
                rec["task"][task] = float(np.mean(labels == 1))
        out[name] = rec
    return out


def summarise(records: list[dict]) -> dict:
    """Means over clouds per (set, views, frontend)."""
    table = {}
    for key in sorted({(r["set"], r["views"]) for r in records}):
        rows = [r for r in records if (r["set"], r["views"]) == key]
        for f in FRONTENDS:
            per = [r[f] for r in rows]
            entry = {f"top{n}": float(np.nanmean([p[f"top{n}"] for p in per])) for n in TOPS}
            entry["coverage"] = {k: float(np.mean([p["coverage"][k] for p in per]))
                                 for k in COVERAGE_K}
            entry["success_at"] = {k: float(np.nanmean([p["success_at"][k] for p in per]))
                                   for k in COVERAGE_K}
            entry["empty"] = int(sum(p["count"] == 0 for p in per))
            table[f"{key[0]} / {key[1]} view{'s' if key[1] > 1 else ''} / {f}"] = entry
    return table


def task_table(records: list[dict]) -> dict:
    """(class, task) -> frontend -> mean share of the top 50 usable for the task."""
    out = {}
    for r in records:
        for f in FRONTENDS:
            for task, share in r[f]["task"].items():
                out.setdefault(f"{r['class']}:{task}", {}).setdefault(f, []).append(share)
    return {k: {f: float(np.mean(v)) for f, v in d.items()} for k, d in sorted(out.items())}


def timings(net, variables) -> dict:
    from planner.task_grasps import grasps_for_task

    rng = np.random.default_rng(0)
    target, cloud = observe(shapes.make_object("mug", shape_seed("mug", 0, HELD_OUT_SHAPE_SEEDS)),
                            2, rng)
    big = (cloud.points[rng.integers(len(cloud.points), size=16384)]
           + rng.normal(0, 5e-4, (16384, 3)))
    big = big.astype(np.float32)
    key = jax.random.PRNGKey(0)
    propose_grasps(net, variables, big, count=128, key=key)
    warm = time_call(lambda: propose_grasps(net, variables, big, count=128, key=key), repeats=20)
    t0 = time.perf_counter()
    grasps_for_task(big, "mug", "drink")
    cold = time.perf_counter() - t0
    warm_task = time_call(lambda: grasps_for_task(big, "mug", "drink"), repeats=5)
    t0 = time.perf_counter()
    grasps_for_task(big, "mug", "drink", next_view=True)
    cold_view = time.perf_counter() - t0
    warm_view = time_call(lambda: grasps_for_task(big, "mug", "drink", next_view=True), repeats=3)
    return {"propose_grasps_16384_warm_s": warm, "grasps_for_task_cold_s": cold,
            "grasps_for_task_warm_s": warm_task, "grasps_for_task_next_view_cold_s": cold_view,
            "grasps_for_task_next_view_warm_s": warm_view}


def markdown(table: dict, tasks: dict, times: dict, machine: str) -> str:
    lines = [f"# Grasp proposals ({machine})", "",
             "| objects / views / frontend | top-1 | top-10 | top-50 | coverage@50 "
             "| no candidate |",
             "|---|---|---|---|---|---|"]
    for name, e in table.items():
        lines.append(f"| {name} | {e['top1']:.3f} | {e['top10']:.3f} | {e['top50']:.3f} | "
                     f"{e['coverage'][50]:.3f} | {e['empty']} |")
    lines += ["", "Share of the top 50 that are valid and on the task part (TaskGrasp label 1):",
              "",
              "| class:task | " + " | ".join(FRONTENDS) + " |",
              "|---|" + "---|" * len(FRONTENDS)]
    for pair, d in tasks.items():
        lines.append(f"| {pair} | "
                     + " | ".join(f"{d.get(f, float('nan')):.3f}" for f in FRONTENDS) + " |")
    if times:
        lines += ["", "Timing (s): " + ", ".join(f"{k} {v:.4f}" for k, v in times.items())]
    return "\n".join(lines) + "\n"


def figure(table: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, subset in zip(axes, ("held-out", "foreign")):
        for name, e in table.items():
            if not name.startswith(subset):
                continue
            xs = [e["coverage"][k] for k in COVERAGE_K]
            ys = [e["success_at"][k] for k in COVERAGE_K]
            style = "-o" if "network" in name else "--."
            ax.plot(xs, ys, style, label=name.split(" / ", 1)[1], ms=4)
        ax.set_title(f"{subset} shapes (K = {', '.join(map(str, COVERAGE_K))})")
        ax.set_xlabel("coverage (valid mesh grasps within 2 cm)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success of the first K (mesh judge)")
    axes[1].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default=None, help="proposal model folder (default: shipped)")
    parser.add_argument("--instances", type=int, default=3, help="objects per class")
    parser.add_argument("--draws", type=int, default=2, help="observations per object and setting")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise", type=float, default=1.0,
                        help="depth noise, times VGN's model (the benchmark's: 1; 0: none)")
    parser.add_argument("--table-scale", action="store_true",
                        help="recover each view's depth scale from the table before fusing")
    parser.add_argument("--no-timing", action="store_true", help="skip the timing section")
    parser.add_argument("--timing-only", action="store_true",
                        help="only the timings, into OUT/timing.json (run it on a quiet machine)")
    parser.add_argument("--out", default="results/proposals")
    args = parser.parse_args(argv)
    net, variables, _ = load_proposal_model(args.model)
    machine = machine_line()
    if args.timing_only:
        times = timings(net, variables)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "timing.json").write_text(json.dumps({"machine": machine, **times}, indent=1))
        print(machine, json.dumps(times, indent=1))
        return 0
    records = []
    objs = list(objects(args.instances))
    for i, (subset, obj) in enumerate(tqdm(objs, desc="objects", dynamic_ncols=True)):
        for views in (1, 2):
            for d in range(args.draws):
                rng = np.random.default_rng([args.seed, i, views, d])
                target, cloud = observe(obj, views, rng, args.noise, args.table_scale)
                if len(cloud.points) < 32:
                    continue
                rec = measure_cloud(net, variables, target, cloud, rng,
                                    jax.random.PRNGKey(hash((i, views, d)) % 2**31))
                records.append({"set": subset, "views": views, "class": obj.class_name, **rec})
    table, tasks = summarise(records), task_table(records)
    times = {} if args.no_timing else timings(net, variables)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"machine": machine, "noise": args.noise,
                                                  "table_scale": args.table_scale,
                                                  "instances": args.instances, "draws": args.draws,
                                                  "table": table, "tasks": tasks,
                                                  "timings": times, "clouds": len(records)},
                                                 indent=1))
    text = markdown(table, tasks, times, machine)
    (out / "tables.md").write_text(text)
    figure(table, out / "coverage.png")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
