"""The README's view-planning tables from built benchmark folders (their results.json).

For each folder (one protocol each): mean AP x 100 over pairs after n = 1, 2, 3 views for every
policy (the headline AP of the folder's frontend, results.json's "headline", over all pairs, the
paper's four and the small-part ones; the mesh rules that bound it, seen-grasp and one-contact,
and the candidate AP); then the headline per pair after one planned view with its bootstrap
interval and the paper's number beside (the oracle on its redrawn view); then the paired
differences of the headline. Markdown on stdout.

Run: python -m experiments.benchmark_summary results/benchmark_paper results/benchmark_hidden ...
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from planner.bench.build import PAPER_PAIRS, SMALL_PART_PAIRS
from planner.bench.policies import entry
from planner.bench.results import PAPER, PairedDifference, difference_cell


def _mean(results: dict, metric: str, name: str, pairs) -> float:
    row = results[metric][name]
    values = [row[p]["mean"] for p in pairs if p in row and row[p]["n"]]
    return float(np.mean(values)) if values else float("nan")


def _fmt(value: float) -> str:
    return "-" if np.isnan(value) else f"{100 * value:.1f}"


def summary_table(folder: Path) -> str:
    data = json.loads((folder / "results.json").read_text())
    results, policies, pairs = data["results"], data["policies"], data["pairs"]
    settings = json.loads((folder / "meta.json").read_text())["settings"]
    protocol, headline = settings["protocol"], data["headline"]
    columns = [(headline, n, pairs) for n in (1, 2, 3)]
    columns += [(headline, 2, PAPER_PAIRS), (headline, 2, SMALL_PART_PAIRS)]
    columns += [(t, n, pairs) for t in ("ap_gt_both", "ap_gt") if t != headline for n in (2, 3)]
    columns += [("ap", 2, pairs)]
    names = {"ap_net": "network", "ap_gt_both": "seen-grasp", "ap_gt": "one-contact",
             "ap": "candidate"}
    sets = {tuple(pairs): "all pairs", PAPER_PAIRS: "paper pairs", SMALL_PART_PAIRS: "small pairs"}
    head = ["policy"] + [f"{names[m]} n={n}, {sets[tuple(p)]}" for m, n, p in columns]
    lines = [f"`{protocol}` ({folder}; the {settings.get('proposals', 'network')} frontend, "
             f"headline {headline}; mean AP x 100 over pairs)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in policies:
        cells = [entry(name).title] + [_fmt(_mean(results, f"{m}_n{n}", name, p))
                                       for m, n, p in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def per_pair_table(folder: Path, metric: str | None = None) -> str:
    """`metric` (default: the headline after n = 2) per pair, with the paper's numbers."""
    data = json.loads((folder / "results.json").read_text())
    results = data["results"][metric or f"{data['headline']}_n2"]
    pairs = [p for p in data["pairs"]]
    lines = ["| policy | " + " | ".join(pairs) + " |", "|" + "---|" * (len(pairs) + 1)]
    for name in data["policies"]:
        row = results[name]
        cells = [f"{100 * row[p]['mean']:.1f} [{100 * row[p]['lo']:.0f}, {100 * row[p]['hi']:.0f}]"
                 if row[p]["n"] else "-" for p in pairs]
        lines.append(f"| {entry(name).title} | " + " | ".join(cells) + " |")
    for name, title in (("initial", "paper: initial view (n = 1)"),
                        ("affordance_vp", "paper: Affordance-VP"), ("GauSS-MI", "paper: GauSS-MI"),
                        ("Active-NGF", "paper: Active-NGF")):
        lines.append(f"| {title} | " + " | ".join(
            f"{PAPER[name][p]:.1f}" if p in PAPER[name] else "-" for p in pairs) + " |")
    return "\n".join(lines)


def paired_table(folder: Path) -> str:
    """The paired differences of the headline (results.json's "paired") after n = 2 and 3."""
    paired = json.loads((folder / "results.json").read_text())["paired"]
    rows = {}
    for metric, differences in paired.items():
        for d in (PairedDifference(**x) for x in differences):
            rows.setdefault((d.policy, d.comparison), {})[metric] = d
    lines = ["| policy - reference | " + " | ".join(f"n = {m.rpartition('_n')[2]}"
                                                   for m in paired) + " |",
             "|" + "---|" * (len(paired) + 1)]
    for (policy, comparison), cells in rows.items():
        lines.append(f"| {entry(policy).title} - {comparison} | "
                     + " | ".join(difference_cell(cells.get(m)) for m in paired) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--per-pair", help="the metric per pair (default: the headline, n = 2)")
    args = parser.parse_args()
    for folder in args.folders:
        print(summary_table(folder), "\n")
        print(per_pair_table(folder, args.per_pair), "\n")
        print(paired_table(folder), "\n")


if __name__ == "__main__":
    main()
