"""The `jaxgrasp` console script: a thin parser; every subcommand calls library functions.

Subcommands are registered by `jaxgrasp.data.commands` (make-dataset), `train.commands` (train,
evaluate) and `planner.commands` (plan); each imports its heavy modules only when it runs.
"""

from __future__ import annotations

import argparse
import importlib
import sys

_COMMAND_MODULES = ("jaxgrasp.data.commands", "train.commands", "planner.commands")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxgrasp",
        description="Task-oriented grasping with affordance-guided view planning (GCNGrasp-VP).",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as err:
        # Bad input is the user's to fix: one clear line (the message names the argument or file).
        print(f"jaxgrasp {args.command}: error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
