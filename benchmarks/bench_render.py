"""Rendering throughput (Embree vs trimesh's native tracer) and data-set generation time.

    .venv/bin/python benchmarks/bench_render.py                   # table; dataset into a temp dir
    .venv/bin/python benchmarks/bench_render.py --out data/world  # ... and keep the dataset

Scene: a mug on the table with two occluders, 640x480, fx = fy = 540. Rays/s counts every pixel
(table pixels are intersected analytically but still cast against the meshes).
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from jaxgrasp.data import writer
from jaxgrasp.world import camera, render, scene, shapes


def time_views(sc, poses, intr, use_embree):
    scene.observe(sc, poses[0], intr.scaled(0.1), use_embree=use_embree)  # build the intersector
    start = time.perf_counter()
    for p in poses:
        render.render_depth(sc.merged[0], p, intr, face_object=sc.merged[1], face_part=sc.merged[2],
                            table_z=0.0, use_embree=use_embree)
    dt = (time.perf_counter() - start) / len(poses)
    return intr.width * intr.height / dt, 1.0 / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--embree-views", type=int, default=10)
    ap.add_argument("--native-views", type=int, default=1)
    ap.add_argument("--out", default=None, help="keep the generated dataset here")
    ap.add_argument("--instances-per-class", type=int, default=writer.DEFAULT_INSTANCES_PER_CLASS)
    args = ap.parse_args()

    intr = camera.Intrinsics()
    sc = scene.make_scene(shapes.make_object("mug", 0), np.random.default_rng(0), num_occluders=2)
    poses = scene.candidate_poses(sc, max(args.embree_views, args.native_views))
    rows = []
    if render.HAS_EMBREE:
        rows.append(("embree", *time_views(sc, poses[:args.embree_views], intr, True)))
    rows.append(("native", *time_views(sc, poses[:args.native_views], intr, False)))

    print(f"rendering {intr.width}x{intr.height}, {len(sc.merged[0].faces)} triangles + table")
    print(f"{'tracer':8s} {'rays/s':>12s} {'views/s':>9s}")
    for name, rays, views in rows:
        print(f"{name:8s} {rays:12.3e} {views:9.3f}")
    if len(rows) == 2:
        print(f"embree / native speed-up: {rows[0][1] / rows[1][1]:.1f}x")

    out = args.out or tempfile.mkdtemp(prefix="jaxgrasp_world_")
    start = time.perf_counter()
    sizes = writer.make_dataset(out, args.instances_per_class, seed=0, progress=False)
    dt = time.perf_counter() - start
    print(f"make_dataset(instances_per_class={args.instances_per_class}, seed=0): {dt:.1f} s "
          f"({dt / sizes['objects']:.2f} s/object) -> {out}")
    print(" ".join(f"{k}={v}" for k, v in sizes.items()))


if __name__ == "__main__":
    main()
