"""`jaxgrasp plan --demo`: parse, then call `planner.demo.run_demo`."""

from __future__ import annotations

import argparse
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "plan", help="Affordance-VP next-best-view planning (SPEC 7); --demo runs a world scene",
        description="Plans one view of a world scene whose task region is hidden, renders it and "
                    "re-scores the grasps (AP and top-grasp correctness before/after, latencies, "
                    "a PNG). Planning your own cloud is the Python API `planner.plan`.")
    p.add_argument("--demo", action="store_true", help="run the demo scene (required for now)")
    p.add_argument("--class", dest="class_name", default="pan", help="target object class")
    p.add_argument("--task", default="pour", help="task whose grasp region to reveal")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--occluders", type=int, default=2, help="other objects on the table (0-4)")
    p.add_argument("--oracle-affordance", action="store_true",
                   help="affordance and grasp scores from the world's part labels (no model)")
    p.add_argument("--refine", action="store_true", help="gradient refinement of the chosen view")
    p.add_argument("--out", default="demo.png", help="figure path (PNG)")
    p.add_argument("--checkpoint", default=None, metavar="DIR",
                   help="model folder (default: jaxgrasp/assets/models/small)")
    p.set_defaults(func=_plan)


def _plan(args: argparse.Namespace) -> int:
    if not args.demo:
        print("jaxgrasp plan: only --demo is available from the command line; plan your own cloud "
              "with planner.plan(...) in Python", file=sys.stderr)
        return 2
    from planner.demo import DemoOptions, ModelNotFoundError, format_report, run_demo

    opts = DemoOptions(class_name=args.class_name, task=args.task, seed=args.seed,
                       occluders=args.occluders, oracle_affordance=args.oracle_affordance,
                       refine=args.refine, out=args.out, checkpoint=args.checkpoint)
    try:
        result = run_demo(opts)
    except ModelNotFoundError as err:
        print(f"jaxgrasp plan: {err}", file=sys.stderr)
        return 2
    except (KeyError, ValueError) as err:
        print(f"jaxgrasp plan: {err}", file=sys.stderr)
        return 1
    print(format_report(result))
    return 0
