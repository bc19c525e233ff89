"""Table IV in simulation: each policy's top-ranked grasps after n = 1, 2 and 3 views, executed in
MuJoCo (`jaxgrasp benchmark execute DIR [--top K] [--workers N] [--frontend network|mesh]
[--ray [ADDRESS] [--ray-workers N]]`).

    execute_build('runs/bench', frontend='network', top=1)     # DIR/executed/, resumable
    execute_build('/shared/bench', ray='auto')                 # on the actors of a Ray cluster
    print(executed.table_iv('runs/bench'))

A policy's clouds fuse the recorded views it has taken (`policy_views`): the initial view
(n = 1), then its first planned view (`policy_choice[e, p, 0]`, n = 2) and its second
(`[e, p, 1]`, n = 3; the oracle has none). The oracle's n = 2 cloud is its view drawn again
(`Redrawn`: new depth noise, as the build scores it), not the recorded draw it chose the view
on. Per frontend (`top_grasps`):

- **network** (the learned frontend, the headline of a format-5 build): the proposal network
  (`frontend.NetworkFrontend`) proposes on each fused target cloud and the folder's scorer
  (`build.make_scorer`: GCNGrasp-v2, or the oracle when the folder was built with it) ranks the
  proposals, each cloud in its own mean frame (`ModelScorer.score`), as `rows.score_views` does;
  a build keeps no proposals, so they are drawn again here, from `PROPOSAL_SEED_OFFSET`;
- **mesh** (the mesh rule, one observed contact): at n = 1 and 2 the candidates the build stored
  (`chosen_grasp_*`: the 'initial' policy's row for n = 1); at n = 3, which a build stores no
  grasps of, `rows.score_views` on the three views with its own random stream
  (`MESH_STREAM`): the top of a fresh draw of candidates from the episode's pool, not
  necessarily the build's.

Each grasp executes from the full opening (8 cm) with `jaxgrasp.sim` (`physics.PhysicsJudge`:
the default protocol and physics) on the target as its `sim.world_object`, in its own frame (the
episode's placement is recovered from the meshes). The occluders of a `clutter` episode stand
where the episode placed them (`world.scene.Scene.occluders`), fixed to the table
(`sim.placed_pieces`): a grasp that starts inside one is a collision, and the hand and the
object collide with them while it runs. Every seed derives from the episode's, so a
rerun writes the same files; one file per episode (`executed.episode_file`, written
atomically: a killed run resumes where it stopped; a shard's files merge by copying them).

With `ray`, the episodes go to Ray actors (`cluster.build_with_ray`, `docs/cluster.md`): each
loads the folder's tables and makes its `Executor` once, then executes and writes episode after
episode (`_save_execution`, as the one-process run does), so the files are the same bytes.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import io
from pathlib import Path
from typing import NamedTuple

import numpy as np
from tqdm import tqdm

from jaxgrasp import sim
from jaxgrasp.files import write_atomic
from jaxgrasp.world import episode as world_episode
from jaxgrasp.world import scene as world_scene
from planner.bench import build, cluster, outcomes, rows
from planner.bench.executed import (
    EXECUTED,
    FRONTENDS,
    NO_GRASP,
    NOT_RUN,
    NUM_VIEWS,
    check_record,
    episode_file,
    policy_views,
    read_record,
    views_array,
    write_table_iv,
)
from planner.bench.frontend import NetworkFrontend
from planner.bench.physics import PhysicsJudge, obstacle_pieces, placement  # noqa: F401
from planner.bench.scoring import ScoringTask

__all__ = ["EXECUTED", "MESH_STREAM", "PROPOSAL_SEED_OFFSET", "Executor", "Redrawn", "TopGrasps",
           "check_options", "check_proposal_model", "cloud_keys", "episode_execution",
           "execute_build", "folder_frontend", "make_executor", "obstacle_pieces", "placement",
           "policy_views", "top_grasps"]

#: The offset of the network's proposal and scoring seed from the episode's (the build's own
#: seeds are the episode's and the oracle's redraw, `rows.REDRAW_SEED_OFFSET`, above it).
PROPOSAL_SEED_OFFSET = 1 << 29
#: The random stream of the mesh frontend's n = 3 candidates (a build's rows use 1 to 4:
#: `rows.CANDIDATE_STREAM` to `rows.REDRAW_CANDIDATE_STREAM`).
MESH_STREAM = 5
#: `benchmark execute --ray`'s wording of its messages (a job is (DIR, pair, e)).
_EXECUTE = cluster.Work("execute", "executing", "{k} ({pair})", "--ray-workers")


class TopGrasps(NamedTuple):
    """The top grasps of one cloud, best first: poses [k, 4, 4] gripper-to-world, scores [k]
    (k <= top; 0 when the cloud offered none)."""

    poses: np.ndarray
    scores: np.ndarray


class Executor(NamedTuple):
    """What executes one folder's episodes: its settings, scorer and (for 'network') frontend."""

    settings: build.BuildSettings
    scorer: object
    frontend: NetworkFrontend | None


def check_proposal_model(meta: dict, directory=None) -> None:
    """ValueError naming the folder when its network build was made with another proposal model
    than the one now at its `proposal_checkpoint` (`build.proposal_digest`): the network's
    grasps would not be those the build scored. A folder that recorded no digest passes."""
    recorded = meta.get("model", {}).get("proposals_digest")
    if recorded is None:
        return
    now = build.proposal_digest(build.settings_of(meta))
    if now != recorded:
        where = f"{directory}: " if directory is not None else ""
        raise ValueError(f"{where}built with the proposal model of digest {recorded}, but the "
                         f"one at {meta['model'].get('proposals')} is {now}; rebuild the "
                         "benchmark, or restore the model it was built with")


def make_executor(meta: dict, frontend: str) -> Executor:
    """The `Executor` of a folder's `meta` for `frontend` (the network is loaded only for it)."""
    s = build.settings_of(meta)
    if frontend == "network":
        check_proposal_model(meta)
    network = NetworkFrontend(s.proposal_checkpoint, s.proposal_count, batch=s.proposal_batch) \
        if frontend == "network" else None
    return Executor(s, build.make_scorer(s), network)


def _top(poses, scores, top: int) -> TopGrasps:
    order = np.argsort(-np.asarray(scores), kind="stable")[:top]
    return TopGrasps(np.asarray(poses, np.float64)[order], np.asarray(scores, np.float32)[order])


@dataclasses.dataclass(frozen=True)
class Redrawn:
    """The oracle's n = 2 cloud: the recorded initial view fused with its chosen view `view`
    drawn again (`rows.redrawn_outcome`'s draw, on which the build scores the oracle). A class of
    its own, so that it never equals a tuple of recorded views as a dict key."""

    view: int


def key_views(ep, key, settings) -> list:
    """The rendered views of a cloud's key: a tuple of recorded view indices or `Redrawn`."""
    if isinstance(key, Redrawn):
        again = world_episode.redraw_view(ep, key.view, rows.REDRAW_STREAM)
        return [ep.views[ep.initial], rows.calibrate_view(ep, again, settings)]
    return [ep.views[i] for i in key]


def network_top(ep, keys, ex: Executor, seed: int, top: int) -> dict:
    """cloud key -> `TopGrasps` of the network's proposals on each fused target cloud (`key_views`),
    ranked by the scorer; proposed and scored in the order of `keys` from seed +
    `PROPOSAL_SEED_OFFSET`."""
    clouds = [world_scene.fuse(key_views(ep, v, ex.settings)).target().points for v in keys]
    seed = seed + PROPOSAL_SEED_OFFSET
    proposed = ex.frontend.propose(clouds, seed)
    if not any(len(p.poses) for p in proposed):          # nothing to score, nothing to execute
        return {v: _top(p.poses, p.scores, top) for v, p in zip(keys, proposed)}
    scored = ex.scorer.score(clouds, [p.poses for p in proposed],
                             [p.contacts for p in proposed],
                             ScoringTask(ep.class_name, ep.task, ep.region), seed)
    return {v: _top(p.poses, c.scores, top) for v, p, c in zip(keys, proposed, scored)}


def mesh_top(ep, keys, ex: Executor, seed: int, top: int) -> dict:
    """cloud key -> `TopGrasps` of the mesh rule's candidates (`rows.score_views` on the views of
    each key, anchored from the stream `MESH_STREAM`) from the episode's pool (the build's:
    `rows.episode_candidates` on the stream the build draws it from)."""
    if not keys:
        return {}
    candidates = rows.episode_candidates(ep, ex.settings,
                                         np.random.default_rng([seed, rows.CANDIDATE_STREAM]))
    scored = rows.score_views(ep, ex.scorer, candidates,
                              [key_views(ep, v, ex.settings) for v in keys], ex.settings,
                              np.random.default_rng([seed, MESH_STREAM]), seed)
    return {v: _top(candidates.pool.poses[c.candidates], c.scores, top)
            for v, c in zip(keys, scored)}


def _stored_top(tables: dict, e: int, p: int, origin, top: int) -> TopGrasps:
    """The build's stored candidates of policy p's first view (`chosen_grasp_*`), world frame."""
    keep = np.asarray(tables["chosen_grasp_mask"][e, p, :top])
    poses = np.zeros((int(keep.sum()), 4, 4))
    poses[:, :3] = tables["chosen_grasp_poses"][e, p, :top][keep]
    poses[:, 3, 3] = 1.0
    poses[:, :3, 3] += origin
    return TopGrasps(poses, np.asarray(tables["chosen_grasp_scores"][e, p, :top][keep]))


def cloud_keys(tables: dict, meta: dict, e: int) -> list[list]:
    """[P][n - 1] the cloud key of each policy's n = 1, 2, 3 views (`policy_views`; None where it
    took no view), the oracle's n = 2 a `Redrawn`: it is executed on the draw it is scored on."""
    views = policy_views(tables, e)
    if "oracle" in meta["policies"]:
        row = views[meta["policies"].index("oracle")]
        row[1] = Redrawn(int(tables["redraw_view"][e]))
    return views


def top_grasps(tables: dict, meta: dict, e: int, ep, ex: Executor, frontend: str,
               top: int) -> tuple[list, dict]:
    """(`cloud_keys(tables, meta, e)`, cloud key -> `TopGrasps` of every cloud in it) of episode
    `e`, whose episode `ep` is `rows.make_episode` of its pair and seed."""
    views = cloud_keys(tables, meta, e)
    seed = int(tables["episode_seed"][e])
    recorded = {v for row in views for v in row if v is not None and not isinstance(v, Redrawn)}
    redrawn = [v for row in views for v in row if isinstance(v, Redrawn)]
    if frontend == "network":
        return views, network_top(ep, sorted(recorded) + redrawn, ex, seed, top)
    origin = ep.fused([ep.initial]).target().points.mean(0)
    names = meta["policies"]
    grasps = {views[names.index("initial")][0]: _stored_top(tables, e, names.index("initial"),
                                                            origin, top)}
    for p, row in enumerate(views):
        if not isinstance(row[1], Redrawn):
            grasps.setdefault(row[1], _stored_top(tables, e, p, origin, top))
    # A build stores no grasp of three views, nor of the redrawn view: they are drawn here.
    fresh = sorted({row[2] for row in views if row[2] is not None} - set(grasps))
    return views, {**grasps, **mesh_top(ep, fresh + redrawn, ex, seed, top)}


def episode_execution(tables: dict, meta: dict, e: int, ex: Executor, frontend: str,
                      top: int = 1, threads: int | None = None) -> dict:
    """Executes the top `top` grasps of every policy of episode `e` after n = 1, 2, 3 views (each
    distinct cloud's once): name -> array as `executed.RECORD`."""
    if frontend not in FRONTENDS:
        raise ValueError(f"--frontend: expected one of {list(FRONTENDS)}, got {frontend!r}")
    pair = meta["pairs"][int(tables["pair"][e])]
    ep = rows.make_episode(pair, int(tables["episode_seed"][e]), ex.settings)
    views, grasps = top_grasps(tables, meta, e, ep, ex, frontend, top)
    keys = list(grasps)
    world = np.concatenate([grasps[v].poses for v in keys]).reshape(-1, 4, 4)
    out = PhysicsJudge(ep, threads).execute(world)
    start = dict(zip(keys, np.cumsum([0] + [len(grasps[v].poses) for v in keys])))
    shape = (len(views), NUM_VIEWS, top)
    record = {"outcome": np.full(shape, NOT_RUN, np.int8), "success": np.zeros(shape, bool),
              "task_success": np.zeros(shape, bool),
              **{n: np.full(shape, np.nan, np.float32)
                 for n in ("slip", "slip_angle", "force", "score")},
              "poses": np.zeros(shape + (3, 4), np.float32),
              "views": views_array(policy_views(tables, e)),
              "episode_seed": np.int64(tables["episode_seed"][e]),
              "outcome_names": np.array(sim.OUTCOME_NAMES)}
    origin = ep.fused([ep.initial]).target().points.mean(0)
    for p, row in enumerate(views):
        for n, v in enumerate(row):
            if v is None:
                continue
            g = grasps[v]
            k, at = len(g.poses), slice(start[v], start[v] + len(g.poses))
            record["outcome"][p, n] = NO_GRASP
            record["outcome"][p, n, :k] = out.outcome[at]
            for name in ("success", "task_success", "slip", "slip_angle", "force"):
                record[name][p, n, :k] = getattr(out, name)[at]
            record["score"][p, n, :k] = g.scores
            record["poses"][p, n, :k] = g.poses[:, :3]
            record["poses"][p, n, :k, :, 3] -= origin
    return record


def _episodes(tables: dict, limit: int | None) -> list:
    pair = np.asarray(tables["pair"])
    if limit is None:
        return list(range(len(pair)))
    return [e for p in np.unique(pair) for e in np.flatnonzero(pair == p)[:limit]]


def check_options(frontend: str | None, top: int, limit: int | None = None,
                  workers: int | None = None, ray: str | None = None,
                  ray_workers: int | None = None) -> None:
    """ValueError naming the first bad option (by its command-line flag: `workers` is
    --workers, the rollout threads); `frontend` None is the folder's (`folder_frontend`). A
    `ray` address is checked as build checks it (`cluster.check_address`: Ray installed, a
    HOST:PORT reached)."""
    if frontend is not None and frontend not in FRONTENDS:
        raise ValueError(f"--frontend: expected one of {list(FRONTENDS)}, got {frontend!r}")
    for flag, value in (("--top", top), ("--limit", limit), ("--workers", workers),
                        ("--ray-workers", ray_workers)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                  or value < 1):
            raise ValueError(f"{flag}: expected a positive number, got {value!r}")
    if ray is None and ray_workers is not None:
        raise ValueError("--ray-workers: the number of Ray workers, only with --ray")
    if ray == "local" and ray_workers is not None and ray_workers > build.max_workers():
        raise ValueError(f"--ray-workers: expected at most {build.max_workers()} (this "
                         f"machine's CPUs) with --ray local, got {ray_workers}")
    if ray is not None:
        cluster.check_address(ray)


def folder_frontend(meta: dict) -> str:
    """The executed frontend of a folder's own: 'network' for a `--proposals network` build,
    'mesh' for the mesh rules'."""
    return "network" if outcomes.headline_table(meta) == "ap_net" else "mesh"


def _save_execution(directory, tables: dict, meta: dict, e: int, ex: Executor, frontend: str,
                    top: int, threads: int | None) -> str:
    """Executes episode `e` (`episode_execution`) and writes its file atomically
    (`executed.episode_file`); returns its progress line."""
    record = episode_execution(tables, meta, e, ex, frontend, top, threads)

    def write(f):
        buffer = io.BytesIO()
        np.savez(buffer, **record)
        f.write(buffer.getvalue())

    write_atomic(episode_file(directory, frontend, top, e), write)
    ok = record["task_success"][:, :, 0].sum(0)
    return (f"{frontend} episode {e} ({meta['pairs'][int(tables['pair'][e])]}): task "
            f"successes of the policies' top grasps at n = 1, 2, 3: {ok.tolist()}")


# Each Ray actor's tables, executor and options (its models are loaded once per actor).
_ACTOR: dict = {}


def _actor_start(directory: Path, frontend: str, top: int, threads: int | None) -> None:
    """Sets up a Ray actor's process: the tables of the build in `directory` (which every node
    sees at the same path) and the `Executor` of `frontend`."""
    bench = outcomes.load_benchmark(directory)
    tables, meta = bench.tables, bench.meta
    _ACTOR.update(tables=tables, meta=meta, ex=make_executor(meta, frontend), frontend=frontend,
                  top=top, threads=threads)


def _execute_job(job, progress: bool = True) -> str | None:
    """Executes and saves the episode `job` = (DIR, pair, e) in a started actor
    (`_actor_start`); its progress line when `progress`."""
    directory, _, e = job
    a = _ACTOR
    line = _save_execution(directory, a["tables"], a["meta"], e, a["ex"], a["frontend"],
                           a["top"], a["threads"])
    return line if progress else None


def execute_build(directory, frontend: str | None = None, top: int = 1,
                  limit: int | None = None, threads: int | None = None,
                  progress: bool = True, ray: str | None = None,
                  workers: int | None = None) -> int:
    """Executes every episode of the build in `directory` that has no file for `frontend` (None:
    `folder_frontend`) and `top` yet (the first `limit` per pair when given); returns how many
    it executed.

    Args:
      threads: each episode's MuJoCo rollout threads (None: the CPU count; with `ray`, 1).
      progress: a bar and one line per episode executed.
      ray: execute on Ray actors instead: 'local', 'auto' or a cluster's HOST:PORT
        (`planner.bench.cluster`; `directory` on a filesystem every node sees); None: here.
      workers: with `ray`, the actors (None: the cluster's CPUs; with 'local', this machine's).

    Raises:
      ValueError: a bad option (named by its flag: `check_options`; Ray missing or an address
        not reached, named as --ray), or `top` above the grasps a build stores (mesh
        frontend). FileNotFoundError / ValueError: no readable build. build.WorkerLostError: the
        actors executing one episode died `cluster.MAX_TRIES` times.
    """
    check_options(frontend, top, limit, threads, ray, workers)
    bench = outcomes.load_benchmark(directory)
    tables, meta = bench.tables, bench.meta
    frontend = frontend or folder_frontend(meta)
    if frontend == "network":
        check_proposal_model(meta, directory)
    k = tables["chosen_grasp_poses"].shape[2]
    if frontend == "mesh" and top > k:
        raise ValueError(f"--top: expected 1 to {k} (the grasps a build keeps), got {top}")
    todo = []
    for e in _episodes(tables, limit):
        path = episode_file(directory, frontend, top, e)
        if path.exists():
            check_record(read_record(path), tables, e, path)     # not an earlier build's
        else:
            todo.append(e)
    if not todo:
        return 0
    episode_file(directory, frontend, top, 0).parent.mkdir(exist_ok=True)
    with tqdm(total=len(todo), desc=f"benchmark execute {frontend}",
              disable=not progress) as bar:
        if ray is not None:
            directory = Path(directory).absolute()
            jobs = [(directory, meta["pairs"][int(tables["pair"][e])], e) for e in todo]
            start = functools.partial(_actor_start, directory, frontend, top,
                                      1 if threads is None else threads)
            cluster.build_with_ray(jobs, start,
                                   functools.partial(_execute_job, progress=progress),
                                   ray, bar, workers, build.WorkerLostError, _EXECUTE)
        else:
            ex = make_executor(meta, frontend)
            for e in todo:
                line = _save_execution(directory, tables, meta, e, ex, frontend, top, threads)
                if progress:
                    with bar.external_write_mode():
                        print(line, flush=True)
                bar.update()
    return len(todo)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", metavar="DIR", help="a built benchmark folder")
    ap.add_argument("--frontend", default=None, choices=FRONTENDS,
                    help="who proposes the executed grasps (default: the folder's frontend)")
    ap.add_argument("--top", type=int, default=1, help="grasps of each policy to execute")
    ap.add_argument("--limit", type=int, default=None, help="episodes per pair (default all)")
    ap.add_argument("--workers", type=int, default=None, help="rollout threads")
    ap.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                    help="on Ray workers: local, auto or HOST:PORT")
    ap.add_argument("--ray-workers", type=int, default=None, metavar="N", help="Ray workers")
    args = ap.parse_args(argv)
    execute_build(args.dir, args.frontend, args.top, args.limit, args.workers,
                  ray=args.ray, workers=args.ray_workers)
    print(write_table_iv(args.dir, args.top).read_text(), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
