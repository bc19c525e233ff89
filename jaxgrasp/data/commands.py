"""`jaxgrasp make-dataset`: parses arguments and calls `jaxgrasp.data.writer.make_dataset`."""

from __future__ import annotations


def register(subparsers) -> None:
    """Adds the `make-dataset` subcommand."""
    from jaxgrasp.data import DEFAULT_GRASPS_PER_OBJECT, DEFAULT_INSTANCES_PER_CLASS

    p = subparsers.add_parser("make-dataset",
                              help="generate the synthetic world in TaskGrasp layout")
    p.add_argument("--out", required=True, help="output folder (will hold taskgrasp/)")
    p.add_argument("--instances-per-class", type=int, default=DEFAULT_INSTANCES_PER_CLASS)
    p.add_argument("--grasps-per-object", type=int, default=DEFAULT_GRASPS_PER_OBJECT,
                   help="antipodal grasps labelled per object")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--views", type=int, default=6, help="rendered views fused per object")
    p.add_argument("--noise", action="store_true", help="VGN-style depth noise on every view")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    try:
        from jaxgrasp.data.writer import make_dataset
    except ModuleNotFoundError as err:
        raise ValueError(f"make-dataset needs the world extra, pip install 'jaxgrasp[world]' "
                         f"({err})") from None

    sizes = make_dataset(args.out, args.instances_per_class, args.seed, not args.no_progress,
                         views=args.views, noise=args.noise,
                         grasps_per_object=args.grasps_per_object)
    print(" ".join(f"{k}={v}" for k, v in sizes.items()))
    return 0
