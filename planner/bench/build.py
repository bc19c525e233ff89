"""`jaxgrasp benchmark build`: a folder of outcome tables, one row per episode (`rows.build_row`).

    benchmark = build_benchmark('runs/bench', BuildSettings.quick())   # -> Benchmark
    benchmark.tables['ap']                                             # [E, R]

One protocol per folder (`BuildSettings.protocol`, recorded in meta.json's settings). Each episode
is saved as it finishes (`DIR/episodes/`), so an interrupted build resumes; `outcomes.npz` is
assembled at the end (`planner.bench.outcomes`). `workers` builds episodes in that many processes;
`shard=(k, n)` builds the k-th of n disjoint parts in its own folder, and `merge_shards` joins
them: a row depends only on its pair, its seed and the settings, so every way of building gives
the same tables (but the decision times).

A folder is written by one build or merge at a time (`jaxgrasp.files.folder_lock`; `wait` waits
for the holder instead of refusing). meta.json is written first, atomically, so a build killed at
any point (or stopped by a full disk) resumes with the same command; an `overwrite` marks it
(`REPLACING`) until the old files are gone. Every row's pair and episode seed are checked against
meta.json before it is used. Bounds (`MAX_EPISODES`, `MAX_VIEWS`, `MAX_SEED`, `max_workers`) are
checked before any work.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import multiprocessing
import os
import re
import signal
import threading
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
from tqdm import tqdm

from jaxgrasp.files import (
    check_writable,
    folder_digest,
    folder_lock,
    is_lock_note,
    read_json,
    remove_own_file,
    remove_stale_temps,
    write_atomic,
    write_text_atomic,
)
from jaxgrasp.models.proposing import DEFAULT_PROPOSAL_DIR
from jaxgrasp.validation import check_range
from jaxgrasp.world import catalog
from jaxgrasp.world import episode as world_episode
from planner.bench import cluster, instrument, outcomes, policies, rows
from planner.bench.frontend import NetworkFrontend
from planner.bench.scoring import ModelScorer, OracleScorer
from planner.bench.settings import (  # noqa: F401  (the build's settings, re-exported)
    MAX_EPISODES,
    MAX_SEED,
    MAX_VIEWS,
    PAIR_SETS,
    PAPER_PAIRS,
    SMALL_PART_PAIRS,
    BuildSettings,
    check_settings,
    parse_pairs,
)


def episode_seed(seed: int, pair: str, k: int) -> int:
    """Stable per (seed, pair, k): independent of which other pairs are built; distinct for
    distinct (seed, pair, k) within the bounds, which it checks (k < `MAX_EPISODES`: k is the
    seed's last three digits, so k = 1000 would repeat the next pair's first episode)."""
    check_range("episode", k, 0, MAX_EPISODES - 1, integer=True)
    check_range("--seed", seed, 0, MAX_SEED, integer=True)
    cls, task = pair.split(":")
    code = [c.name for c in catalog.CLASSES].index(cls) * 100 + catalog.TASKS.index(task)
    return (seed * 10_000 + code) * 1000 + k


def _settings_json(s: BuildSettings) -> dict:
    return {**dataclasses.asdict(s), "pairs": list(s.pairs)}


#: What a build and `jaxgrasp benchmark run [--html]` write in its folder (besides episodes/):
#: all that `--overwrite` removes (meta.json last: it is replaced by the new build's).
OWN_FILES = (outcomes.OUTCOMES, outcomes.META, outcomes.RESULTS, outcomes.FIGURE, "report.html",
             instrument.INSTRUMENT_FILE)
#: meta.json's mark of a folder whose old build an `--overwrite` has not finished removing.
REPLACING = "replacing"


def make_folder(out: Path, argument: str = "--out") -> Path:
    """Creates the folder `out` (and its parents); ValueError naming `argument` when it, or the
    nearest existing folder above it, is a file."""
    existing = next(path for path in (out, *out.absolute().parents) if path.exists())
    if not existing.is_dir():
        raise ValueError(f"{argument}: {existing} exists and is not a folder" if existing == out
                         else f"{argument}: cannot create {out}: {existing} is a file")
    out.mkdir(parents=True, exist_ok=True)
    return out


def prepare_folder(out: Path, meta: dict, overwrite: bool) -> None:
    """Resumes in the folder `out` a build of `meta`'s settings, model and shard, refuses another
    benchmark unless `overwrite` (then only the files a build writes are removed: `OWN_FILES`,
    its episode files and the studies of its tables, `outcomes.STUDY_FILES`; anything else of
    the user's stays), and refuses a non-empty folder that holds no benchmark even with
    `overwrite`. Writes `meta` (meta.json) before episodes/, so that a folder with episodes has
    one. Call it holding the folder's lock."""
    check_writable(out, "--out")
    meta_path = out / outcomes.META
    if any(not is_lock_note(path) for path in out.iterdir()):
        problem = _not_a_benchmark(meta_path)
        if problem:
            raise ValueError(f"--out: {out} is not empty and holds no benchmark ({problem}); "
                             "choose an empty or new folder (--overwrite only replaces a "
                             "benchmark)")
        old = outcomes.parse_meta(meta_path)
        same = all(old.get(key) == meta.get(key) for key in ("settings", "model", "shard"))
        if not same and not overwrite:
            raise ValueError(f"--out: {out} holds another benchmark (its meta.json settings or "
                             "model differ); pass --overwrite to replace it, or choose another "
                             "folder")
        if not same or old.get(REPLACING):
            outcomes.write_meta(out, {**meta, REPLACING: True})
            _remove_build_files(out)
    outcomes.write_meta(out, meta)
    (out / "episodes").mkdir(exist_ok=True)
    _remove_episode_temps(out)


def _not_a_benchmark(meta_path: Path) -> str | None:
    """Why the folder of `meta_path` holds no benchmark, or None when it does."""
    if not meta_path.is_file():
        return "no meta.json"
    try:
        meta = outcomes.parse_meta(meta_path)
    except ValueError as err:
        return str(err)
    return None if outcomes.is_benchmark_meta(meta) else \
        f"{meta_path} has no \"kind\": \"{outcomes.KIND}\""


def _remove_build_files(out: Path) -> None:
    """Removes what a build wrote in `out` but meta.json: `OWN_FILES`, the episode files (by
    their names), episodes/ itself when that leaves it empty, and the studies of its tables
    (`_remove_studies`). Never follows a link: a link is removed as a link (an episodes/ that is
    one too, and the folder it points to is left alone)."""
    for name in OWN_FILES:
        if name != outcomes.META:
            remove_own_file(out / name)
    episodes = out / "episodes"
    if episodes.is_symlink():
        remove_own_file(episodes)
    elif episodes.is_dir():
        for path in episodes.iterdir():
            if EPISODE_NAME.fullmatch(path.name):
                remove_own_file(path)
        if not any(episodes.iterdir()):
            episodes.rmdir()
    _remove_studies(out)


def _remove_studies(out: Path) -> None:
    """Removes the default tune/ and sweep/ folders' files (`outcomes.STUDY_FILES`: a study or
    sweep of the tables being replaced), saying so; a link is removed as a link."""
    for sub, names in outcomes.STUDY_FILES.items():
        folder = out / sub
        if folder.is_symlink():
            remove_own_file(folder)
        elif folder.is_dir():
            for name in names:
                remove_own_file(folder / name)
                remove_stale_temps(folder / name)
            with contextlib.suppress(OSError):
                folder.rmdir()     # only when nothing of the user's is left in it
        else:
            continue
        warnings.warn(f"--overwrite: removed the {sub} of the replaced tables ({folder})",
                      stacklevel=3)


def _remove_episode_temps(out: Path) -> None:
    """Removes the temp files of episode writes that a killed build left in episodes/."""
    episodes = out / "episodes"
    if episodes.is_dir() and not episodes.is_symlink():
        for path in episodes.iterdir():
            if EPISODE_TEMP.fullmatch(path.name):
                remove_own_file(path)


def make_scorer(s: BuildSettings):
    """The settings' scorer; the model scores a cloud's candidates, fixed grasps and proposals in
    one block."""
    if s.oracle:
        return OracleScorer()
    proposals = s.proposal_count if s.proposals == "network" else 0
    return ModelScorer(s.checkpoint, grasp_chunk=s.candidates + s.fixed_grasps + proposals)


def make_frontend(s: BuildSettings) -> NetworkFrontend | None:
    """The proposal network of a 'network' build; None for the mesh frontends."""
    if s.proposals != "network":
        return None
    return NetworkFrontend(s.proposal_checkpoint, s.proposal_count, batch=s.proposal_batch)


def _model_meta(s: BuildSettings, scorer) -> dict:
    if s.oracle:
        model = {"source": "oracle (world part labels)"}
    else:
        export = scorer.path / "export.json"
        # The folder as given (not resolved), so a build resumes from another checkout.
        model = {"path": s.checkpoint or "jaxgrasp/assets/models/small (shipped)",
                 "export": read_json(export) if export.is_file() else None}
    if s.proposals == "network":
        model["proposals"] = s.proposal_checkpoint or "jaxgrasp/assets/models/proposals (shipped)"
        model["proposals_digest"] = proposal_digest(s)
    return model


def proposal_digest(s: BuildSettings) -> str:
    """`files.folder_digest` of the settings' proposal model (default: the shipped one): its
    config.json and variables/, what `load_proposal_model` reads (a README may change). Recorded
    in a network build's meta.json so that its episodes are resumed and executed only with the
    model that built them."""
    return folder_digest(Path(s.proposal_checkpoint) if s.proposal_checkpoint
                         else DEFAULT_PROPOSAL_DIR, include=("config.json", "variables"))


def episode_jobs(s: BuildSettings, shard: tuple[int, int] | None = None) -> list[tuple[str, int]]:
    """The (pair, k) episodes of a build, in table order; of shard (k, n) every n-th from k - 1."""
    jobs = [(p, k) for p in s.pairs for k in range(s.episodes)]
    return jobs if shard is None else jobs[shard[0] - 1::shard[1]]


def check_shard(shard) -> None:
    """ValueError naming --shard unless it is (k, n) with 1 <= k <= n."""
    if shard is None:
        return
    k, n = shard
    check_range("--shard N", n, 1, integer=True)
    check_range("--shard K", k, 1, n, integer=True)


#: A temp file of an episode file that a killed build left (today's `write_atomic` names, and
#: the fixed .tmp.npz of format 3's builds).
EPISODE_TEMP = re.compile(r"\.[a-z_]+-[a-z_ ]+-\d{3,}\.(npz|excluded\.json)\.\w+\.tmp"
                          r"|[a-z_]+-[a-z_ ]+-\d{3,}\.tmp\.npz")
#: An episode file's name, class-task-k.npz, or a temp file of one.
EPISODE_NAME = re.compile(r"[a-z_]+-[a-z_ ]+-\d{3,}\.(npz|excluded\.json)|"
                          + EPISODE_TEMP.pattern)


def _episode_path(out: Path, pair: str, k: int) -> Path:
    return out / "episodes" / f"{pair.replace(':', '-')}-{k:03d}.npz"


def excluded_path(out: Path, pair: str, k: int) -> Path:
    """The record (JSON: pair, episode, seed, reason) of an episode its protocol excluded."""
    return out / "episodes" / f"{pair.replace(':', '-')}-{k:03d}.excluded.json"


def _expected_seed(meta: dict, pair: str, k: int) -> int:
    return episode_seed(meta["settings"]["seed"], pair, k)


def _excluded(out: Path, pair: str, k: int, meta: dict) -> dict | None:
    """The exclusion record of an episode, or None when it has none or one of another episode
    (another seed or pair: built again, saying so)."""
    path = excluded_path(out, pair, k)
    if not path.is_file():
        return None
    record = read_json(path)
    want = {"pair": pair, "episode": k, "seed": _expected_seed(meta, pair, k)}
    if not isinstance(record, dict) or any(record.get(key) != v for key, v in want.items()):
        warnings.warn(f"building episode {path.name} again: its record is of another episode "
                      f"(expected {want})", stacklevel=2)
        return None
    return record


def episode_problem(path: Path, meta: dict, pair: str, k: int) -> str | None:
    """Why the episode file `path` cannot be used as row (pair, k) of the tables of `meta`
    (damaged, not an npz, an array missing, as an earlier version of the format wrote it, of
    another shape or out of range, or of another pair or episode seed than meta.json's), or None
    when it can; a missing file is 'missing'."""
    if not path.is_file():
        return "missing"
    try:
        row = outcomes.read_npz(path, "")
        outcomes.check_tables({k: np.asarray(v)[None] for k, v in row.items()}, meta, str(path))
    except ValueError as err:
        return str(err).removesuffix("; ")
    views = meta["settings"]["views"]
    if row["ap"].shape != (views,):
        return f"{path}: holds {row['ap'].shape[0]} views, expected {views}"
    seed, index = _expected_seed(meta, pair, k), meta["pairs"].index(pair)
    if int(row["episode_seed"]) != seed or int(row["pair"]) != index:
        return (f"{path}: holds the row of pair {int(row['pair'])} with episode seed "
                f"{int(row['episode_seed'])}, expected pair {index} ({pair}) with seed {seed} "
                "(meta.json's)")
    return None


def _episode_done(path: Path, meta: dict, pair: str, k: int) -> bool:
    """Whether the episode file `path` holds a usable row (pair, k); one that does not is built
    again, saying why (a killed build's, an earlier format's or another build's file)."""
    problem = episode_problem(path, meta, pair, k)
    if problem and problem != "missing":
        warnings.warn(f"building episode {path.name} again: {problem}", stacklevel=2)
    return problem is None


def _meta(s: BuildSettings, model: dict, jobs, shard) -> dict:
    seeds = {p: [episode_seed(s.seed, p, k) for q, k in jobs if q == p] for p in s.pairs}
    meta = {
        "kind": outcomes.KIND,
        "format_version": outcomes.FORMAT_VERSION,
        "pairs": list(s.pairs),
        "policies": list(policies.POLICIES),
        "settings": _settings_json(s),
        "model": model,
        "seeds": {"seed": s.seed, "episodes": seeds},
    }
    return meta if shard is None else {**meta, "shard": list(shard)}


# Each worker process holds its own scorer (a model is loaded once per process).
_WORKER: dict = {}


def _worker_start(s: BuildSettings, scorer=None, frontend=None, build=None, started=None,
                  parent: int | None = None) -> None:
    """Sets this process's settings, scorer, frontend (new ones unless given) and episode
    builder (`_build_episode` unless given). A worker process also gets the queue `started` on
    which it says which episode it starts, and the pid of its `parent`, without which it exits
    (a parent that is killed leaves no worker behind)."""
    _WORKER.update(settings=s, scorer=scorer or make_scorer(s),
                   frontend=frontend or make_frontend(s), config=policies.PolicyConfig(),
                   build=build or _build_episode, started=started)
    if parent is not None:
        threading.Thread(target=_exit_without, args=(parent,), daemon=True).start()


def _exit_without(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


def _build_episode(out: Path, pair: str, k: int) -> None:
    """Builds and saves one episode row with this process's scorer, or the record of its
    exclusion when its protocol finds no qualifying draw (`excluded_path`)."""
    s = _WORKER["settings"]
    seed = episode_seed(s.seed, pair, k)
    try:
        row = rows.build_row(pair, seed, s, _WORKER["scorer"], _WORKER["config"],
                             _WORKER["frontend"])
    except world_episode.NoQualifyingDraw as err:
        record = {"pair": pair, "episode": k, "seed": seed, "reason": str(err)}
        write_text_atomic(excluded_path(out, pair, k), json.dumps(record))
        return
    row["pair"] = np.int32(s.pairs.index(pair))
    write_atomic(_episode_path(out, pair, k), lambda f: np.savez(f, **row))
    remove_own_file(excluded_path(out, pair, k))   # a record of another build's episode


def _build_job(job) -> None:
    if _WORKER["started"] is not None:
        _WORKER["started"].put((os.getpid(), job[1], job[2]))
    _WORKER["build"](*job)


class WorkerLostError(ValueError):
    """A worker process of a build died (killed, out of memory); the finished episodes stay."""


def _build_in_workers(todo, s: BuildSettings, workers: int, bar) -> None:
    """Builds the episodes `todo` in `workers` spawned processes, each with its own scorer.

    A worker that dies ends the build with `WorkerLostError` naming the episode it was building
    (the others are stopped; what they finished is saved, so a rerun resumes); an error in an
    episode stops the others and is raised as the one-process build raises it.
    """
    context = multiprocessing.get_context("spawn")
    started = context.SimpleQueue()
    pool = ProcessPoolExecutor(min(workers, len(todo)), mp_context=context,
                               initializer=_worker_start,
                               initargs=(s, None, None, _build_episode, started, os.getpid()))
    done, processes = set(), {}
    try:
        futures = {pool.submit(_build_job, job): job[1:] for job in todo}
        processes = dict(getattr(pool, "_processes", None) or {})  # for the exit codes
        for future in as_completed(futures):
            future.result()
            done.add(futures[future])
            bar.update()
    except BrokenProcessPool:
        pool.shutdown(wait=True)
        raise _worker_lost(started, done, processes, len(todo)) from None
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _worker_lost(started, done: set, processes: dict, total: int) -> WorkerLostError:
    """The error of a pool whose worker died: which episode it was building (by the workers'
    `started` notices and their exit codes), or those in flight when that is not known."""
    running = {}
    while not started.empty():
        pid, pair, k = started.get()
        running[pid] = (pair, k)
    running = {pid: job for pid, job in running.items() if job not in done}
    stopped = (0, -signal.SIGTERM)   # the pool stops the other workers with SIGTERM
    dead = {pid: p.exitcode for pid, p in processes.items()
            if p.exitcode is not None and p.exitcode not in stopped and pid in running}
    lost = dead or dict.fromkeys(running, None)
    what = "; ".join(
        f"{running[pid][0]} #{running[pid][1]}"
        + (f" (worker {pid}, {_exit_reason(code)})" if code is not None else "")
        for pid, code in sorted(lost.items())) or "an unknown episode"
    return WorkerLostError(
        f"benchmark build: a worker process died while building episode {what} (killed, e.g. "
        f"out of memory: try fewer --workers); {len(done)} of the {total} episodes to build "
        "were saved: rerun the same command to resume")


def _exit_reason(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def max_workers() -> int:
    """The most --workers a build takes: the CPU count. Each worker loads the model and compiles
    the episode once, so workers beyond the cores add their memory and compile time, no speed."""
    return os.cpu_count() or 1


def _assemble(out: Path, jobs, meta: dict) -> bool:
    """Stacks the episode files of `jobs` into outcomes.npz and writes meta.json with the
    excluded episodes; False (meta.json only) when every one was excluded and `meta` is a
    shard's (a whole build with no row is an error)."""
    loaded, excluded = [], []
    for pair, k in jobs:
        record = _excluded(out, pair, k, meta)
        if record is not None:
            excluded.append(record)
            continue
        path = _episode_path(out, pair, k)
        problem = episode_problem(path, meta, pair, k)
        if problem:
            raise ValueError(f"{path}: {problem}; rerun `jaxgrasp benchmark build` with the same "
                             "settings to build it again")
        loaded.append(outcomes.read_npz(path, ""))
    if not loaded:
        if "shard" in meta:
            outcomes.write_meta(out, {**meta, "excluded": excluded})
            return False
        raise ValueError(f"{out}: every episode was excluded ({excluded[0]['reason']}); no table "
                         "to assemble")
    tables = {name: np.stack([r[name] for r in loaded]) for name in outcomes.ARRAYS}
    meta = {**meta, "excluded": excluded}
    outcomes.save_outcomes(out, tables, meta)
    write_text_atomic(out / instrument.INSTRUMENT_FILE,
                      instrument.instrument_checks(tables, meta).format() + "\n")
    return True


#: The files a build writes in its folder whose killed writes' temp files it removes.
_TEMPS = OWN_FILES


def build_benchmark(out, s: BuildSettings, overwrite: bool = False, progress: bool = True,
                    workers: int | None = None, shard: tuple[int, int] | None = None,
                    wait: bool = False, ray: str | None = None) -> outcomes.Benchmark:
    """Builds (or resumes) the benchmark folder `out`. See the module docstring.

    Args:
      workers: processes that build episodes (each loads the model and compiles once), at most
        `max_workers()` (None: 1); with `ray`, the Ray workers (None: the cluster's CPUs).
      shard: (k, n): build only the k-th of n disjoint parts of the episodes (`merge_shards`).
      wait: wait for another process that writes `out` instead of refusing.
      ray: build on Ray workers instead: 'local', 'auto' or a cluster's HOST:PORT
        (`planner.bench.cluster`); None: on this machine's processes.

    Raises:
      ValueError: bad settings, pairs, workers or shard, or `out` holds another benchmark and
        not `overwrite`.
      FolderInUseError: another process writes `out` (and not `wait`).
      WorkerLostError: a worker process died (with `ray`: one episode's, `cluster.MAX_TRIES`
        times).
      ModelNotFoundError: no model folder (and not `s.oracle`).
    """
    out = Path(out)
    check_settings(s)
    check_shard(shard)
    if ray is not None:
        cluster.check_address(ray)
    if workers is not None or ray is None:
        workers = 1 if workers is None else workers
        check_range("--workers", workers, 1, max_workers() if ray in (None, "local") else None,
                    integer=True)
    scorer = make_scorer(s)
    model = _model_meta(s, scorer)
    jobs = episode_jobs(s, shard)
    meta = _meta(s, model, jobs, shard)
    with folder_lock(make_folder(out), "--out", wait=wait, temps=[out / n for n in _TEMPS]):
        prepare_folder(out, meta, overwrite)
        todo = [(out, pair, k) for pair, k in jobs if _excluded(out, pair, k, meta) is None
                and not _episode_done(_episode_path(out, pair, k), meta, pair, k)]
        bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="benchmark build",
                   disable=not progress)
        if ray is not None and todo:
            cluster.build_with_ray(todo, functools.partial(_worker_start, s, build=_build_episode),
                                   _build_job, ray, bar, workers, WorkerLostError)
        elif workers == 1 or len(todo) <= 1:
            _worker_start(s, scorer, build=_build_episode)
            for job in todo:
                _build_job(job)
                bar.update()
        else:
            _build_in_workers(todo, s, workers, bar)
        bar.close()
        if not _assemble(out, jobs, meta):
            # A shard of excluded episodes only.
            return outcomes.Benchmark(out, {}, outcomes.read_meta(out))
        return outcomes.load_benchmark(out)


def _check_not_a_part(out: Path, parts) -> None:
    """ValueError when `out` is one of `parts` (the same folder by any path or link)."""
    if not out.exists():
        return
    for part in parts:
        if part.exists() and os.path.samefile(out, part):
            raise ValueError(f"merge: OUT {out} is the part {part}; merge into another folder")


def merge_shards(out, parts, overwrite: bool = False, wait: bool = False) -> outcomes.Benchmark:
    """Joins the shard folders `parts` (built with the same settings and model, `shard` 1..n each
    exactly once) into the benchmark folder `out`, as one build of all of them would be. Holds
    `out`'s lock alone and the parts' shared (no build writes them meanwhile).

    Raises:
      ValueError: naming the part that is no shard, of other settings or model, repeated, or
        missing, `out` is one of the parts, or `out` holds another benchmark and not
        `overwrite`.
      FolderInUseError: another process writes `out` or a part (and not `wait`).
    """
    parts = [Path(p) for p in parts]
    out = Path(out)
    if not parts:
        raise ValueError("merge: name at least one shard folder")
    _check_not_a_part(out, parts)
    with contextlib.ExitStack() as held:
        for part in parts:
            if part.is_dir():
                held.enter_context(folder_lock(part, "merge", shared=True, wait=wait))
        return _merge_locked(out, parts, overwrite, wait)


def _merge_locked(out: Path, parts: list[Path], overwrite: bool, wait: bool) -> outcomes.Benchmark:
    metas = [outcomes.read_meta(p) for p in parts]
    first = metas[0]
    for part, meta in zip(parts, metas):
        if "shard" not in meta:
            raise ValueError(f"merge: {part} is not a shard (built without --shard)")
        if meta["settings"] != first["settings"] or meta["model"] != first["model"]:
            raise ValueError(f"merge: {part} was built with other settings or another model "
                             f"than {parts[0]}")
    n = first["shard"][1]
    got = sorted(m["shard"][0] for m in metas)
    if any(m["shard"][1] != n for m in metas) or got != list(range(1, n + 1)):
        raise ValueError(f"merge: expected shards 1..{n} of {n} once each, got "
                         f"{[tuple(m['shard']) for m in metas]}")
    s = settings_of(first)
    check_settings(s)
    jobs = episode_jobs(s)
    meta = _meta(s, first["model"], jobs, None)
    with folder_lock(make_folder(out, "OUT"), "OUT", wait=wait,
                     temps=[out / n for n in _TEMPS]):
        _check_not_a_part(out, parts)   # again: a link made meanwhile
        prepare_folder(out, meta, overwrite)
        for part, part_meta in zip(parts, metas):
            for pair, k in episode_jobs(s, tuple(part_meta["shard"])):
                source, target = _episode_path(part, pair, k), _episode_path(out, pair, k)
                if excluded_path(part, pair, k).is_file():
                    source, target = excluded_path(part, pair, k), excluded_path(out, pair, k)
                if not source.is_file():
                    raise ValueError(f"merge: {part} lacks {source.name} (its build has not "
                                     "finished)")
                data = source.read_bytes()
                write_atomic(target, lambda f, data=data: f.write(data))
        _assemble(out, jobs, meta)
        return outcomes.load_benchmark(out)


def settings_of(meta: dict) -> BuildSettings:
    """The `BuildSettings` recorded in a meta.json (unchecked: see `check_settings`)."""
    fields = {f.name for f in dataclasses.fields(BuildSettings)}
    values = {k: v for k, v in meta["settings"].items() if k in fields}
    return BuildSettings(**{**values, "pairs": tuple(values["pairs"])})
