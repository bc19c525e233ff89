"""The `jaxgrasp` console script: a thin parser; every subcommand calls library functions.

Subcommands are plugins, found the way pytest finds its plugins: each entry point of the group
`jaxgrasp.commands` (declared in pyproject.toml, `[project.entry-points."jaxgrasp.commands"]`) names
a `register(subparsers)` function. So the base package knows nothing of the layers above it
(`train`, `planner`), and a package installed beside jaxgrasp can add its own commands. Each
`register` imports its heavy modules only when its command runs.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points

COMMAND_GROUP = "jaxgrasp.commands"


def _registrars():
    """The entry points of `COMMAND_GROUP`, sorted by name (so `--help` lists them stably)."""
    found = sorted(entry_points(group=COMMAND_GROUP), key=lambda ep: ep.name)
    if not found:
        raise RuntimeError(
            f"no '{COMMAND_GROUP}' entry points are installed: reinstall the package "
            "(pip install -e .) so that its subcommands are registered"
        )
    return found


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxgrasp",
        description="Task-oriented grasping with affordance-guided view planning (GCNGrasp-VP).",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for ep in _registrars():
        ep.load()(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    # A path whose bytes are no UTF-8 (Python keeps them as surrogates) is printed as its bytes.
    for stream in (sys.stdout, sys.stderr):
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="surrogateescape")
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
    except OSError as err:
        # A full disk, a read-only folder, a lost mount: the path and the cause, no traceback.
        print(f"jaxgrasp {args.command}: error: {os_error_line(err)}", file=sys.stderr)
        return 1


def os_error_line(err: OSError) -> str:
    """'PATH: cause' of an OSError (both paths of a rename), or its text when it names none."""
    if err.filename is None:
        return str(err)
    paths = " -> ".join(str(p) for p in (err.filename, err.filename2) if p is not None)
    return f"{paths}: {err.strerror or err}"


if __name__ == "__main__":
    sys.exit(main())
