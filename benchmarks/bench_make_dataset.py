"""`jaxgrasp make-dataset` wall time, this tree against a baseline commit, side by side.

    .venv/bin/python benchmarks/bench_make_dataset.py [--baseline COMMIT] [--instances-per-class 1]

The baseline's `jaxgrasp/` is exported with `git archive` into a temporary folder and put first on
PYTHONPATH; both run the same console command in a subprocess. This tree runs twice, and every
file the two runs write must be byte-identical (the generated data set is deterministic).
"""

from __future__ import annotations

import argparse
import filecmp
import os
import subprocess
import sys
import tarfile
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def make_dataset(out: str, instances: int, pythonpath: str | None) -> float:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    cmd = [sys.executable, "-c", "import sys; from jaxgrasp.cli import main; sys.exit(main())",
           "make-dataset", "--out", out, "--instances-per-class", str(instances), "--no-progress"]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def identical_trees(a: str, b: str) -> bool:
    cmp = filecmp.dircmp(a, b)
    if cmp.left_only or cmp.right_only or cmp.funny_files:
        return False
    _, mismatch, errors = filecmp.cmpfiles(a, b, cmp.common_files, shallow=False)
    return not mismatch and not errors and all(
        identical_trees(os.path.join(a, d), os.path.join(b, d)) for d in cmp.common_dirs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=None, help="commit (default: merge-base with main)")
    ap.add_argument("--instances-per-class", type=int, default=1)
    args = ap.parse_args()
    baseline = args.baseline or subprocess.run(
        ["git", "merge-base", "HEAD", "main"], cwd=ROOT, capture_output=True, text=True,
        check=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        tar = os.path.join(tmp, "baseline.tar")
        subprocess.run(["git", "archive", "-o", tar, baseline, "jaxgrasp"], cwd=ROOT, check=True)
        with tarfile.open(tar) as f:
            f.extractall(os.path.join(tmp, "baseline"), filter="data")
        old = make_dataset(os.path.join(tmp, "old"), args.instances_per_class,
                           os.path.join(tmp, "baseline"))
        new = make_dataset(os.path.join(tmp, "new"), args.instances_per_class, None)
        again = make_dataset(os.path.join(tmp, "again"), args.instances_per_class, None)
        same = identical_trees(os.path.join(tmp, "new"), os.path.join(tmp, "again"))
    print(f"make-dataset --instances-per-class {args.instances_per_class} (13 objects)")
    print(f"{'baseline ' + baseline[:10]:24s} {old:8.1f} s")
    print(f"{'this tree':24s} {new:8.1f} s   (second run {again:.1f} s)")
    print(f"ratio this / baseline    {new / old:8.2f}")
    print(f"this tree's two runs byte-identical: {same}")


if __name__ == "__main__":
    main()
