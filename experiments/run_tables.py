"""Our Tables I and II: GCNGrasp-v2 + affordance on every split (i, o, t) and fold (0-3), complete
shapes and partial views, mean +- std over folds, with the random baseline.

    python -m experiments.run_tables [--config configs/small.py] [--steps 1000]
        [--out results/tables] [--report-only]

Each run trains `configs/small.py` with `--steps` steps (a per-run budget that fits all twelve runs
in about an hour on 2 CPU cores) in `runs/tables/<split><fold>`; a finished run is skipped and an
interrupted one resumes from its checkpoint, so the script can be stopped and started again.
Every run is then evaluated on its own split and fold (complete and partial), and the records go to
`<out>/results.json`, the fold tables to `<out>/tables.md` (per-pair tables included).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from train import evaluate, loop
from train.config import apply_overrides, load_config
from train.data import load_data


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/small.py",
                   help="config file (Python, run as it is loaded: a trusted one only)")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--splits", default="i,o,t")
    p.add_argument("--folds", default="0,1,2,3")
    p.add_argument("--runs", default="runs/tables")
    p.add_argument("--out", default="results/tables")
    p.add_argument("--report-only", action="store_true",
                   help="only render <out>/results.json again")
    args = p.parse_args()
    out = Path(args.out)
    if args.report_only:
        print(report(json.loads((out / "results.json").read_text()), out))
        return
    base = load_config(args.config)
    data, graph = load_data(base.data.root)
    records, cache, seconds = [], {}, {}
    out.mkdir(parents=True, exist_ok=True)
    for split in args.splits.split(","):
        for fold in map(int, args.folds.split(",")):
            cfg = apply_overrides(base, [f"data.split={split!r}", f"data.fold={fold}",
                                         f"train.steps={args.steps}",
                                         f"train.eval_every={max(args.steps // 2, 1)}"])
            workdir = Path(args.runs) / f"{split}{fold}"
            t0 = time.perf_counter()
            result = loop.train(cfg, workdir, data=data, graph=graph, progress=False)
            seconds[f"{split}{fold}"] = time.perf_counter() - t0
            print(f"{split}{fold}: {result['step']} steps, best val mAP "
                  f"{result['best_val_mAP']:.4f} at step {result['best_step']} "
                  f"({seconds[f'{split}{fold}']:.0f} s)", flush=True)
            for setting in evaluate.SETTINGS:
                records.append(evaluate.evaluate_model(workdir, data, split, fold, setting,
                                                       cache=cache))
                records.append(evaluate.evaluate_random(data, graph, split, fold, setting,
                                                        cache=cache))
            (out / "results.json").write_text(json.dumps(records, indent=1))
    (out / "runs.json").write_text(json.dumps({"steps": args.steps, "seconds": seconds}, indent=1))
    print(report(records, out))


def report(records: list[dict], out: Path) -> str:
    """Writes and returns `<out>/tables.md`: the fold tables, then the per-pair tables."""
    md = "\n\n".join(evaluate.fold_table(records, s) for s in evaluate.SETTINGS)
    md += "\n\n" + evaluate.pair_markdown(records)
    (out / "tables.md").write_text(md + "\n")
    return md


if __name__ == "__main__":
    main()
