"""`jaxgrasp train-proposals`: parse, then call `train.proposal_train`."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("train-proposals", help="train the grasp-proposal network")
    p.add_argument("--config", required=True, metavar="FILE[:ARG]",
                   help="configs/proposals.py (get_config(arg=None) returning a "
                        "ProposalExperiment; ':tiny' picks the tiny variant). The file is Python "
                        "and runs as it is loaded: use only config files from a trusted source")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. train.steps=100 (repeatable)")
    p.add_argument("--workdir", default=None,
                   help="run folder (default runs/<config name>[_<arg>]); resumes if it holds "
                        "checkpoints")
    p.add_argument("--export", default=None, metavar="DIR",
                   help="after training, write the best weights + config here (a proposal model "
                        "folder)")
    p.add_argument("--allow-config-change", action="store_true",
                   help="resume a workdir although its recorded config differs")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_train)


def _train(args: argparse.Namespace) -> int:
    from train.config import apply_overrides, load_config
    from train.proposal_train import ProposalExperiment, export, train

    config = apply_overrides(load_config(args.config, ProposalExperiment), args.set)
    if args.export:
        _check_export(Path(args.export))
    file, _, variant = args.config.partition(":")
    workdir = Path(args.workdir
                   or Path("runs") / "_".join(filter(None, (Path(file).stem, variant))))
    result = train(config, workdir, progress=not args.no_progress,
                   allow_config_change=args.allow_config_change)
    print(f"trained {result['step']} steps in {result['seconds']:.0f} s; best validation top-10 "
          f"hits {result['best_val_top10']:.3f} at step {result['best_step']}; workdir {workdir}")
    if args.export:
        print(f"exported to {export(workdir, args.export)}")
    return 0


def _check_export(out: Path) -> None:
    """--export may write to an absent or empty folder, or replace a proposal model folder."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--export {out}: is a file, expected a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / "config.json").is_file():
        raise ValueError(f"--export {out}: the folder holds files and is not a model folder; "
                         "refusing to replace it")
