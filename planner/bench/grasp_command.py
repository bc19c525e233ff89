"""`jaxgrasp grasp`: a point-cloud file -> task grasps (and the next view), printed and saved."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

OUT_SUFFIXES = (".npz", ".json")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "grasp", help="task grasps on a segmented object's point cloud (propose, score, rank)",
        description="Reads a segmented object's cloud (.ply, .pcd, .npy, .npz, or a 16-bit depth "
                    "PNG with --intrinsics), proposes grasps with the shipped proposal network, "
                    "scores them for the task with GCNGrasp-v2 and prints the best.")
    p.add_argument("--cloud", required=True, metavar="FILE", help="the object's points (metres)")
    p.add_argument("--class", dest="class_name", required=True, help="object class, e.g. mug")
    p.add_argument("--task", required=True, help="task, e.g. drink")
    p.add_argument("--top", type=int, default=10, help="grasps to print and save (default 10)")
    p.add_argument("--count", type=int, default=128, help="proposals scored (default 128)")
    p.add_argument("--intrinsics", default=None, metavar="JSON",
                   help="for a depth PNG: fx, fy, cx, cy (and depth_scale, metres per unit)")
    p.add_argument("--obstacles", default=None, metavar="FILE",
                   help="the scene's other points (other objects; same formats and frame): grasps "
                        "that would meet them are ruled out, and they occlude --next-view's views")
    p.add_argument("--out", default=None, metavar="grasps.npz|grasps.json", help="save the grasps")
    p.add_argument("--next-view", action="store_true",
                   help="also choose Affordance-VP's next view (the cloud's frame must have z up)")
    p.add_argument("--views", type=int, default=256,
                   help="candidate views Affordance-VP scores for --next-view (default 256)")
    p.add_argument(
        "--html", default=None, metavar="view.html", help="an offline 3D page of the answer"
    )
    p.add_argument("--overwrite", action="store_true", help="replace existing --out / --html files")
    p.add_argument(
        "--table-z",
        type=float,
        default=None,
        metavar="Z",
        help="the table's height in the cloud's frame, if known: grasps below it are ruled out",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--proposal-model", default=None, metavar="DIR",
                   help="proposal model folder (default: jaxgrasp/assets/models/proposals)")
    p.add_argument("--model", default=None, metavar="DIR",
                   help="GCNGrasp-v2 model folder (default: jaxgrasp/assets/models/small)")
    p.set_defaults(func=_grasp)


def check_outputs(args: argparse.Namespace) -> None:
    """Before any work: --out / --html writable, of a known kind, never over a file unasked."""
    from jaxgrasp.files import check_out_file

    for flag, path, example in (
        ("--out", args.out, "grasps.npz"),
        ("--html", args.html, "view.html"),
    ):
        if path is None:
            continue
        if flag == "--out" and Path(path).suffix.lower() not in OUT_SUFFIXES:
            raise ValueError(f"--out {path}: expected a .npz or .json file")
        if flag == "--html" and Path(path).suffix.lower() not in (".html", ".htm"):
            raise ValueError(f"--html {path}: expected an .html file")
        check_out_file(path, flag, example)
        if Path(path).exists() and not args.overwrite:
            raise ValueError(f"{flag} {path}: the file exists; pass --overwrite to replace it")
    for flag, value in (("--top", args.top), ("--count", args.count), ("--views", args.views)):
        if value < 1:
            raise ValueError(f"{flag}: expected a positive number, got {value}")


def save_grasps(path: str, result) -> None:
    import numpy as np

    from jaxgrasp.files import write_atomic, write_text_atomic

    arrays = {"poses": result.poses, "widths": result.widths, "task_scores": result.task_scores,
              "proposal_scores": result.proposal_scores, "contacts": result.contacts}
    if result.next_view is not None:
        arrays |= {"next_view_position": result.next_view.position,
                   "next_view_rotation": result.next_view.rotation}
    if Path(path).suffix.lower() == ".npz":
        write_atomic(path, lambda f: np.savez(f, **arrays))
    else:
        write_text_atomic(path, json.dumps({k: np.asarray(v).tolist() for k, v in arrays.items()},
                                           indent=1))


def print_grasps(result, out=None) -> None:
    out = out or sys.stdout
    print(
        f"{'rank':>4} {'task':>6} {'prop':>6} {'width mm':>8}  {'centre (m)':<26} approach",
        file=out,
    )
    for i in range(len(result.poses)):
        c, a = result.poses[i, :3, 3], result.poses[i, :3, 0]
        print(f"{i + 1:>4} {result.task_scores[i]:6.3f} {result.proposal_scores[i]:6.3f} "
              f"{1000 * result.widths[i]:8.1f}  [{c[0]:7.3f} {c[1]:7.3f} {c[2]:7.3f}]  "
              f"[{a[0]:6.3f} {a[1]:6.3f} {a[2]:6.3f}]", file=out)
    if result.next_view is not None:
        p = result.next_view.position
        print(
            f"next view: camera at [{p[0]:.3f} {p[1]:.3f} {p[2]:.3f}] "
            f"(candidate {result.next_view.index} of {len(result.next_view.candidates)})",
            file=out,
        )


def _grasp(args: argparse.Namespace) -> int:
    from jaxgrasp.data.cloud_files import read_cloud
    from jaxgrasp.models import load_model, load_proposal_model
    from jaxgrasp.models.proposing import MIN_CLOUD_POINTS
    from planner.task_grasps import MAX_SCENE_EXTENT, check_task, grasps_for_task, resolve_class

    check_outputs(args)
    resolve_class(args.class_name, "--class")
    check_task(args.task, "--task")
    cloud = read_cloud(args.cloud, intrinsics=args.intrinsics, min_points=MIN_CLOUD_POINTS).points
    obstacles = None
    if args.obstacles:
        obstacles = read_cloud(args.obstacles, argument="--obstacles", min_points=1,
                               intrinsics=args.intrinsics
                               if args.obstacles.lower().endswith(".png") else None,
                               max_extent=MAX_SCENE_EXTENT).points
    proposal = load_proposal_model(args.proposal_model)[:2]
    model, variables, _, graph = load_model(args.model)
    result = grasps_for_task(cloud, args.class_name, args.task, top=args.top, count=args.count,
                             obstacles=obstacles, seed=args.seed, table_z=args.table_z,
                             next_view=args.next_view, num_views=args.views,
                             proposal_model=proposal, grasp_model=(model, variables, graph))
    print(f"{args.cloud}: {len(cloud)} points"
          + (f" ({len(obstacles)} other points in the scene)" if obstacles is not None else "")
          + f"; {args.class_name} / {args.task}: {len(result.poses)} grasps, best first")
    print_grasps(result)
    if args.out:
        save_grasps(args.out, result)
        print(f"wrote {args.out}")
    if args.html:
        from planner.bench.grasp_view import write_grasp_page

        write_grasp_page(args.html, cloud, result, f"{args.class_name}: {args.task}")
        print(f"wrote {args.html}")
    return 0
