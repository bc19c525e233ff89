"""Table IV in simulation: the grasps a benchmark build chose, executed in MuJoCo.

    python -m planner.bench.execution DIR [--top K] [--limit N] [--threads T]

A build stores, for every policy, the K highest-scored candidates of the cloud after its first
view (`chosen_grasp_*` of `outcomes.ARRAYS`): n = 2 views, and n = 1 for the 'initial' policy,
which takes no view, so the 'initial' row is the paper's "initial view" column and each planner's
row its "after one planned view". The top `--top` of them execute with `jaxgrasp.sim` (default
protocol and physics). Each episode is rebuilt (`rows.make_episode`, the build's seed and
settings: a few seconds) for its target and the origin of the object frame of the stored poses;
the target runs as its `jaxgrasp.sim.world_object` in its own frame (the episode's placement is
recovered from the meshes). One file per episode under DIR/executed/ (written atomically: a
killed run resumes where it stopped; a shard's files merge by copying them).

Not yet: n = 3 (a build keeps no grasps of the second view), the top grasp of every recorded view,
the mesh frontend, the HTML report's colours and `--judge physics`; see docs/sim.md.
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import numpy as np

from jaxgrasp import sim
from jaxgrasp.files import write_atomic
from jaxgrasp.world import catalog, shapes
from planner.bench import build, outcomes, results, rows

__all__ = ["EXECUTED", "episode_execution", "execute_build", "load_executed", "table_iv"]

#: The folder of the per-episode files, inside the benchmark folder.
EXECUTED = "executed"
NO_GRASP = -1


def _placement(placed: shapes.PartMesh, original: shapes.PartMesh) -> np.ndarray:
    """The rigid 4x4 transform taking `original` onto `placed` (the same mesh moved)."""
    a, b = original.mesh.vertices, placed.mesh.vertices
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, cb - rot @ ca
    return out


def episode_execution(tables: dict, meta: dict, e: int, s: build.BuildSettings, top: int = 1,
                      threads: int | None = None) -> dict:
    """Executes the top `top` chosen grasps of every policy of episode `e`.

    Returns:
      name -> array: `outcome` [P, top] int8 (`jaxgrasp.sim` codes, -1 where the cloud had fewer
      candidates), `success`, `task_success` [P, top] bool, `slip`, `slip_angle`, `force`
      [P, top] float32.
    """
    pair = meta["pairs"][int(tables["pair"][e])]
    class_name, task = pair.split(":")
    ep = rows.make_episode(pair, int(tables["episode_seed"][e]), s)
    origin = ep.fused([ep.initial]).target().points.mean(0)
    obj, body = sim.world_object(class_name, ep.shape_seed)
    to_object = np.linalg.inv(_placement(ep.scene.target, obj))
    poses = np.asarray(tables["chosen_grasp_poses"][e, :, :top], np.float64)     # [P, top, 3, 4]
    mask = np.asarray(tables["chosen_grasp_mask"][e, :, :top])
    full = np.zeros(poses.shape[:2] + (4, 4))
    full[..., :3, :] = poses
    full[..., 3, 3] = 1.0
    full[..., :3, 3] += origin
    full = to_object @ full
    allowed = catalog.allowed_parts(class_name, task)
    out = sim.execute(sim.build_scene(body), full[mask], allowed=allowed, threads=threads)
    shape = mask.shape
    result = {"outcome": np.full(shape, NO_GRASP, np.int8), "success": np.zeros(shape, bool),
              "task_success": np.zeros(shape, bool)}
    result["outcome"][mask] = out.outcome
    result["success"][mask] = out.success
    result["task_success"][mask] = out.task_success
    for name in ("slip", "slip_angle", "force"):
        result[name] = np.full(shape, np.nan, np.float32)
        result[name][mask] = getattr(out, name)
    return result


def _episode_file(directory: Path, e: int, top: int) -> Path:
    return directory / EXECUTED / f"top{top}-episode{e:05d}.npz"


def execute_build(directory, top: int = 1, limit: int | None = None,
                  threads: int | None = None, progress: bool = True) -> int:
    """Executes every episode of the build in `directory` that has no file yet (the first
    `limit` per pair when given); returns how many it executed."""
    directory = Path(directory)
    tables, meta = outcomes.load_outcomes(directory)
    s = build.settings_of(meta)
    k = tables["chosen_grasp_poses"].shape[2]
    if not 1 <= top <= k:
        raise ValueError(f"top: expected 1 to {k} (the grasps a build keeps), got {top}")
    (directory / EXECUTED).mkdir(exist_ok=True)
    todo = _episodes(tables, limit)
    done = 0
    for e in todo:
        path = _episode_file(directory, e, top)
        if path.exists():
            continue
        arrays = episode_execution(tables, meta, e, s, top, threads)

        def write(f, arrays=arrays):
            buffer = io.BytesIO()
            np.savez(buffer, **arrays)
            f.write(buffer.getvalue())

        write_atomic(path, write)
        done += 1
        if progress:
            print(f"episode {e} ({meta['pairs'][int(tables['pair'][e])]}): "
                  f"{arrays['task_success'][:, 0].sum()} / {len(arrays['outcome'])} policies' "
                  "top grasps are task successes", flush=True)
    return done


def _episodes(tables: dict, limit: int | None) -> list:
    pair = np.asarray(tables["pair"])
    if limit is None:
        return list(range(len(pair)))
    return [e for p in np.unique(pair) for e in np.flatnonzero(pair == p)[:limit]]


def load_executed(directory, top: int = 1) -> tuple[np.ndarray, dict]:
    """(episode indices [E'], name -> [E', P, top] arrays) of the executed episodes."""
    directory = Path(directory)
    found = sorted((directory / EXECUTED).glob(f"top{top}-episode*.npz"))
    index = np.array([int(p.stem.split("episode")[1]) for p in found], np.int64)
    arrays = {}
    for p in found:
        with np.load(p) as f:
            for name in f.files:
                arrays.setdefault(name, []).append(f[name])
    return index, {n: np.stack(v) for n, v in arrays.items()}


def table_iv(directory, top: int = 1) -> str:
    """Markdown: per pair and policy, task successes / trials of the top grasp (the paper's
    Table IV form), then the rates with bootstrap 95 % intervals over episodes."""
    tables, meta = outcomes.load_outcomes(directory)
    index, ex = load_executed(directory, top)
    if not len(index):
        return "no executed episodes"
    pair = np.asarray(tables["pair"])[index]
    analytic = np.asarray(tables["chosen_grasp_labels"])[index, :, 0] == 1          # [E', P]
    head = "| policy | " + " | ".join(meta["pairs"]) + " | all |"
    rule = "|" + " --- |" * (len(meta["pairs"]) + 2)
    counts, rates, labels = [head, rule], [head, rule], [head, rule]
    for p, policy in enumerate(meta["policies"]):
        trial = ex["outcome"][:, p, 0] != NO_GRASP
        ok = ex["task_success"][:, p, 0]
        cells, rate_cells, label_cells = [], [], []
        for q in [*range(len(meta["pairs"])), None]:
            sel = trial if q is None else trial & (pair == q)
            cells.append(f"{int(ok[sel].sum())}/{int(sel.sum())}")
            label_cells.append(f"{int(analytic[sel, p].sum())}/{int(sel.sum())}")
            iv = results.bootstrap_interval(ok[sel].astype(np.float64))
            rate_cells.append("-" if iv.n == 0 else f"{iv.mean:.2f} [{iv.lo:.2f}, {iv.hi:.2f}]")
        counts.append(f"| {policy} | " + " | ".join(cells) + " |")
        rates.append(f"| {policy} | " + " | ".join(rate_cells) + " |")
        labels.append(f"| {policy} | " + " | ".join(label_cells) + " |")
    return (f"Task successes / trials of each policy's top grasp ({len(index)} episodes; "
            "'initial': n = 1 view, the others n = 2)\n\n" + "\n".join(counts)
            + "\n\nRates with bootstrap 95 % intervals over episodes\n\n" + "\n".join(rates)
            + "\n\nThe same grasps' analytic task labels (+1) / trials\n\n"
            + "\n".join(labels))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", metavar="DIR", help="a built benchmark folder")
    ap.add_argument("--top", type=int, default=1, help="grasps of each policy to execute")
    ap.add_argument("--limit", type=int, default=None, help="episodes per pair (default all)")
    ap.add_argument("--threads", type=int, default=None, help="rollout threads")
    args = ap.parse_args(argv)
    execute_build(args.dir, args.top, args.limit, args.threads)
    print(table_iv(args.dir, args.top))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
