"""`jaxgrasp train` and `jaxgrasp evaluate`: parse, then call `train.loop` / `train.evaluate`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help="train GCNGrasp-v2 / v1 (docs/spec.md#4-5)")
    p.add_argument("--config", required=True, metavar="FILE[:ARG]",
                   help="configs/<name>.py with get_config(arg=None); ':ARG' picks a variant, e.g. "
                        "configs/small.py:v1. The file is Python and runs as it is loaded: use "
                        "only config files from a trusted source")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. train.steps=100 (repeatable)")
    p.add_argument("--workdir", default=None,
                   help="run folder (default runs/<config name>[_<arg>]); resumes if it holds "
                        "checkpoints")
    p.add_argument("--export", default=None, metavar="DIR",
                   help="after training, write the best weights + config + graph here (a model "
                        "folder)")
    p.add_argument("--allow-config-change", action="store_true",
                   help="resume a workdir although its recorded train / data / augment config "
                        "differs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train)

    e = subparsers.add_parser("evaluate", help="TaskGrasp-protocol mAP / E_peak (docs/spec.md#6)")
    e.add_argument("--checkpoint", action="append", default=[], metavar="DIR",
                   help="model folder or training workdir (repeatable); each is evaluated on its "
                        "own training split and fold unless --split / --fold are given")
    e.add_argument("--split", choices=("i", "o", "t"), default=None)
    e.add_argument("--fold", type=int, choices=(0, 1, 2, 3), default=None)
    e.add_argument("--setting", nargs="+", choices=("complete", "partial"), default=["complete"])
    e.add_argument("--data", default=None, help="data root (default: the checkpoint's config)")
    e.add_argument("--no-random", action="store_true", help="skip the random-score baseline")
    e.add_argument("--out", default=None, help="write results.json and tables.md here")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--merge", nargs="+", default=None, metavar="RESULTS_JSON",
                   help="only join earlier results.json files into one set of tables (with "
                        "--out: write them)")
    e.set_defaults(func=_evaluate)


def _train(args: argparse.Namespace) -> int:
    from train.checkpoint import check_export_target, export_model
    from train.config import apply_overrides, load_config
    from train.data import load_data
    from train.loop import train

    config = apply_overrides(load_config(args.config), args.set)
    if args.export:
        check_export_target(args.export)
    file, _, variant = args.config.partition(":")
    workdir = Path(args.workdir
                   or Path("runs") / "_".join(filter(None, (Path(file).stem, variant))))
    data, graph = load_data(config.data.root)
    result = train(config, workdir, data=data, graph=graph, progress=not args.no_progress,
                   allow_config_change=args.allow_config_change)
    print(f"trained {result['step']} steps in {result['seconds']:.0f} s "
          f"({result['samples_per_s']:.0f} samples/s); best val mAP {result['best_val_mAP']:.4f} "
          f"at step {result['best_step']}; workdir {workdir}")
    if args.export:
        print(f"exported to {export_model(workdir, args.export)}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from jaxgrasp.files import write_text_atomic
    from train.evaluate import merge_results, run_evaluation

    if args.seed < 0:
        raise ValueError(f"--seed: expected an integer >= 0, got {args.seed}")
    if args.merge:
        for path in args.merge:
            _check_results_file(path)
        records, md = merge_results(args.merge)
        if args.out:
            out = Path(args.out)
            out.mkdir(parents=True, exist_ok=True)
            write_text_atomic(out / "results.json", json.dumps(records, indent=1))
            write_text_atomic(out / "tables.md", md + "\n")
        print(md)
        return 0
    if not args.checkpoint and args.no_random:
        raise SystemExit("evaluate: nothing to evaluate (give --checkpoint or drop --no-random)")
    _, md = run_evaluation(args.checkpoint, data_root=args.data, split=args.split, fold=args.fold,
                           settings=args.setting, random=not args.no_random, out_dir=args.out,
                           seed=args.seed)
    print(md)
    return 0


def _check_results_file(path: str) -> None:
    """ValueError naming `path` unless it holds a results.json list of evaluation records."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"--merge {path}: no such file")
    try:
        records = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"--merge {path}: not JSON ({err})") from None
    need = {"method", "split", "fold", "setting"}
    if not isinstance(records, list) or not all(isinstance(r, dict) and need <= set(r)
                                                for r in records):
        raise ValueError(f"--merge {path}: expected a results.json list of records with "
                         f"{sorted(need)}")
