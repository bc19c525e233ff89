"""`jaxgrasp benchmark build`: a folder of outcome tables, one row per episode (`rows.build_row`).

    benchmark = build_benchmark('runs/bench', BuildSettings.quick())   # -> Benchmark
    benchmark.tables['ap']                                             # [E, R]

One protocol per folder (`BuildSettings.protocol`, recorded in meta.json's settings). Each episode
is saved as it finishes (`DIR/episodes/`), so an interrupted build resumes; `outcomes.npz` is
assembled at the end (`planner.bench.outcomes`). `workers` builds episodes in that many processes;
`shard=(k, n)` builds the k-th of n disjoint parts in its own folder, and `merge_shards` joins
them: a row depends only on its pair, its seed and the settings, so every way of building gives
the same tables (but the decision times).
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
from tqdm import tqdm

from jaxgrasp._checks import check_range
from jaxgrasp.files import check_writable, write_atomic, write_text_atomic
from jaxgrasp.models.loading import read_json
from jaxgrasp.world import catalog
from jaxgrasp.world import episode as world_episode
from planner.bench import instrument, outcomes, policies, rows
from planner.bench.frontend import NetworkFrontend
from planner.bench.scoring import ModelScorer, OracleScorer

PAPER_PAIRS = ("pan:pour", "watering_can:dispense", "brush:brush", "cup:drink")
SMALL_PART_PAIRS = ("mug:pour", "kettle:pour", "knife:cut", "hammer:hammer")
PAIR_SETS = {"paper": PAPER_PAIRS, "small": SMALL_PART_PAIRS,
             "all": PAPER_PAIRS + SMALL_PART_PAIRS}


@dataclasses.dataclass(frozen=True)
class BuildSettings:
    """What a benchmark folder is built from (all of it recorded in meta.json).

    Attributes:
      pairs: 'class:task' pairs. episodes: per pair. views: R recorded views per episode.
      protocol: 'paper', 'hidden' or 'clutter' (`jaxgrasp.world.episode`).
      noise: the depth views' sensor noise, times VGN's model (0: none).
      seed: every episode seed derives from it (build tuning episodes from another seed than the
        reported ones). checkpoint: model folder (None: the shipped one); oracle: score with
        `OracleScorer` instead of a model (tests, and a model-free upper bound).
      image_scale: of the 640x480 camera.
      proposals: the frontend whose AP is the headline (`outcomes.HEADLINES`): 'network' (the
        proposal network of `proposal_checkpoint`, None: the shipped one, `proposal_count` per
        cloud), or one of the mesh rules that bound it, 'mesh' (one observed contact) and
        'mesh-both' (both); the mesh rules are tabulated in every build, the network only
        with 'network'.
      calibrate: take each noisy view's depth scale from the table (`rows.calibrate_view`).
      hidden_draws: the scene draws a hidden episode may take to find an initial view that sees
        under 30 % of the task region; an episode without one is excluded (meta.json lists it).
      candidates: grasps anchored at observed contacts per scored cloud (at most);
        both_contacts: anchor at both contacts instead of one; pool_contacts: mesh contacts the
        episode's grasp pool is sampled from; fixed_grasps: the fixed grasps scored on every cloud;
        truth_grasps: the episode's ground-truth task grasps (T, spread over the task region);
        match_radius: how near (m, between grasp centres) a task-correct candidate reaches one.
      cloud_points, obstacle_points: N and M of the planner inputs.
      grid_size, grid_extent, box_margin: the occupancy grid and the target box padding (m).
    """

    pairs: tuple = PAPER_PAIRS + SMALL_PART_PAIRS
    episodes: int = 30
    views: int = 48
    protocol: str = "paper"
    noise: float = 1.0
    seed: int = 0
    checkpoint: str | None = None
    oracle: bool = False
    image_scale: float = 0.4
    proposals: str = "network"
    proposal_checkpoint: str | None = None
    proposal_count: int = 128
    calibrate: bool = True
    hidden_draws: int = 16
    candidates: int = 128
    both_contacts: bool = False
    pool_contacts: int = 6000
    fixed_grasps: int = 32
    truth_grasps: int = 64
    match_radius: float = 0.02
    cloud_points: int = 2048
    obstacle_points: int = 4096
    grid_size: int = 40
    grid_extent: float = 0.4
    box_margin: float = 0.03

    @staticmethod
    def quick(**kw) -> BuildSettings:
        """The `--quick` variant: 2 episodes per pair, 12 views, 240x180 images."""
        return BuildSettings(**{"episodes": 2, "views": 12, "image_scale": 0.375, **kw})


def parse_pairs(text: str) -> tuple:
    """'paper' / 'small' / 'all' or 'class:task,class:task' -> checked pairs; ValueError naming
    the bad one."""
    if text in PAIR_SETS:
        return PAIR_SETS[text]
    pairs = tuple(p.strip() for p in text.split(",") if p.strip())
    if not pairs:
        raise ValueError(f"--pairs: expected class:task[,class:task...] or one of "
                         f"{sorted(PAIR_SETS)}, got {text!r}")
    for p in pairs:
        if p.count(":") != 1:
            raise ValueError(f"--pairs: {p!r} is not class:task")
        world_episode.check_pair(*p.split(":"))
    return pairs


def check_settings(s: BuildSettings) -> None:
    """ValueError naming the first setting out of range (by its CLI argument where it has one)
    or a bad pair."""
    check_range("--episodes", s.episodes, 1, integer=True)
    check_range("--views", s.views, 2, integer=True)  # a policy needs a view besides the initial
    check_range("--seed", s.seed, 0, integer=True)
    check_range("--noise", s.noise, 0)
    world_episode.check_protocol(s.protocol)
    if s.proposals not in outcomes.HEADLINES:
        raise ValueError(f"--proposals: expected one of {list(outcomes.HEADLINES)}, got "
                         f"{s.proposals!r}")
    for name in ("candidates", "pool_contacts", "cloud_points", "obstacle_points", "grid_size",
                 "proposal_count", "hidden_draws"):
        check_range(f"BuildSettings.{name}", getattr(s, name), 1, integer=True)
    check_range("BuildSettings.fixed_grasps", s.fixed_grasps, 0, integer=True)
    check_range("BuildSettings.truth_grasps", s.truth_grasps, 1, integer=True)
    check_range("BuildSettings.match_radius", s.match_radius, 0, low_open=True)
    for name in ("image_scale", "grid_extent"):
        check_range(f"BuildSettings.{name}", getattr(s, name), 0, low_open=True)
    check_range("BuildSettings.box_margin", s.box_margin, 0)
    for p in s.pairs:
        world_episode.check_pair(*p.split(":"))
    twice = sorted({p for p in s.pairs if s.pairs.count(p) > 1})
    if twice:
        raise ValueError(f"--pairs: {twice[0]} is listed twice")


def episode_seed(seed: int, pair: str, k: int) -> int:
    """Stable per (seed, pair, k): independent of which other pairs are built."""
    cls, task = pair.split(":")
    code = [c.name for c in catalog.CLASSES].index(cls) * 100 + catalog.TASKS.index(task)
    return (seed * 10_000 + code) * 1000 + k


def _settings_json(s: BuildSettings) -> dict:
    return {**dataclasses.asdict(s), "pairs": list(s.pairs)}


#: What a build and `jaxgrasp benchmark run [--html]` write in its folder (besides episodes/):
#: all that `--overwrite` removes.
OWN_FILES = (outcomes.OUTCOMES, outcomes.META, outcomes.RESULTS, outcomes.FIGURE, "report.html",
             instrument.INSTRUMENT_FILE)


def prepare_folder(out: Path, s: BuildSettings, model: dict, overwrite: bool,
                   shard=None) -> None:
    """Creates `out`, resumes a build of the same settings, model and shard, refuses another
    benchmark unless `overwrite` (then only the files a build writes are removed: `OWN_FILES`
    and its episode files; anything else of the user's stays), and refuses a non-empty folder
    that holds no benchmark even with `overwrite`."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: {out} exists and is not a folder")
    meta_path = out / outcomes.META
    if out.is_dir() and any(out.iterdir()):
        problem = _not_a_benchmark(meta_path)
        if problem:
            raise ValueError(f"--out: {out} is not empty and holds no benchmark ({problem}); "
                             "choose an empty or new folder (--overwrite only replaces a "
                             "benchmark)")
        old = outcomes.parse_meta(meta_path)
        same = (old.get("settings") == _settings_json(s) and old.get("model") == model
                and old.get("shard") == (list(shard) if shard else None))
        if not same and not overwrite:
            raise ValueError(f"--out: {out} holds another benchmark (its meta.json settings or "
                             "model differ); pass --overwrite to replace it, or choose another "
                             "folder")
        if not same:
            _remove_build_files(out)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    check_writable(out, "--out")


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
    """Removes what a build wrote in `out`: `OWN_FILES`, the episode files (by their names),
    and episodes/ itself when that leaves it empty."""
    for name in OWN_FILES:
        (out / name).unlink(missing_ok=True)
    episodes = out / "episodes"
    if episodes.is_dir():
        for path in episodes.iterdir():
            if EPISODE_NAME.fullmatch(path.name) and not path.is_dir():
                path.unlink()
        if not any(episodes.iterdir()):
            episodes.rmdir()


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
    return NetworkFrontend(s.proposal_checkpoint, s.proposal_count)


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
    return model


@dataclasses.dataclass(frozen=True)
class Benchmark:
    """A built benchmark folder and its loaded outcome tables (a path-like: `Path(benchmark)`).

    Attributes:
      folder: the folder (meta.json, outcomes.npz, episodes/).
      tables: name -> array, as `planner.bench.outcomes.ARRAYS` names them.
      meta: meta.json (pairs, policies, settings, model, seeds).
    """

    folder: Path
    tables: dict
    meta: dict

    def __fspath__(self) -> str:
        return os.fspath(self.folder)


def load_benchmark(folder) -> Benchmark:
    """The `Benchmark` of a built folder, its tables checked (`outcomes.load_outcomes`)."""
    tables, meta = outcomes.load_outcomes(folder)
    return Benchmark(Path(folder), tables, meta)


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


#: An episode file's name, class-task-k.npz, or a temp file of one that a killed build left
#: (today's `write_atomic` names, and the fixed .tmp.npz of format 3's builds).
EPISODE_NAME = re.compile(r"[a-z_]+-[a-z_ ]+-\d{3,}\.(npz|excluded\.json)"
                          r"|\.[a-z_]+-[a-z_ ]+-\d{3,}\.(npz|excluded\.json)\.\w+\.tmp"
                          r"|[a-z_]+-[a-z_ ]+-\d{3,}\.tmp\.npz")


def _episode_path(out: Path, pair: str, k: int) -> Path:
    return out / "episodes" / f"{pair.replace(':', '-')}-{k:03d}.npz"


def excluded_path(out: Path, pair: str, k: int) -> Path:
    """The record (JSON: pair, episode, seed, reason) of an episode its protocol excluded."""
    return out / "episodes" / f"{pair.replace(':', '-')}-{k:03d}.excluded.json"


def _excluded(out: Path, pair: str, k: int) -> dict | None:
    """The exclusion record of an episode, or None when it has none."""
    path = excluded_path(out, pair, k)
    return read_json(path) if path.is_file() else None


def episode_problem(path: Path, meta: dict) -> str | None:
    """Why the episode file `path` cannot be used as a row of the tables of `meta` (damaged, not
    an npz, an array missing, as an earlier version of the format wrote it, or of another shape
    or out of range), or None when it can; a missing file is 'missing'."""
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
    return None


def _episode_done(path: Path, meta: dict) -> bool:
    """Whether the episode file `path` holds a usable row; one that does not is built again,
    saying why (a killed build's or an earlier format's file)."""
    problem = episode_problem(path, meta)
    if problem and problem != "missing":
        warnings.warn(f"building episode {path.name} again: {problem}", stacklevel=2)
    return problem is None


def _meta(s: BuildSettings, model: dict, jobs, shard) -> dict:
    seeds = {p: [episode_seed(s.seed, p, k) for q, k in jobs if q == p] for p in s.pairs}
    meta = {"kind": outcomes.KIND, "format_version": outcomes.FORMAT_VERSION, "pairs": list(s.pairs),
            "policies": list(policies.POLICIES), "settings": _settings_json(s), "model": model,
            "seeds": {"seed": s.seed, "episodes": seeds}}
    return meta if shard is None else {**meta, "shard": list(shard)}


# Each worker process holds its own scorer (a model is loaded once per process).
_WORKER: dict = {}


def _worker_start(s: BuildSettings, scorer=None, frontend=None) -> None:
    """Sets this process's settings, scorer and frontend (new ones unless given)."""
    _WORKER.update(settings=s, scorer=scorer or make_scorer(s),
                   frontend=frontend or make_frontend(s), config=policies.PolicyConfig())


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


def _build_job(job) -> None:
    _build_episode(*job)


def _assemble(out: Path, jobs, meta: dict) -> bool:
    """Stacks the episode files of `jobs` into outcomes.npz and writes meta.json with the
    excluded episodes; False (meta.json only) when every one was excluded and `meta` is a
    shard's (a whole build with no row is an error)."""
    loaded, excluded = [], []
    for pair, k in jobs:
        record = _excluded(out, pair, k)
        if record is not None:
            excluded.append(record)
            continue
        path = _episode_path(out, pair, k)
        problem = episode_problem(path, meta)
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


def build_benchmark(out, s: BuildSettings, overwrite: bool = False, progress: bool = True,
                    workers: int = 1, shard: tuple[int, int] | None = None) -> Benchmark:
    """Builds (or resumes) the benchmark folder `out`. See the module docstring.

    Args:
      workers: processes that build episodes (each loads the model and compiles once).
      shard: (k, n): build only the k-th of n disjoint parts of the episodes (`merge_shards`).

    Raises:
      ValueError: bad settings, pairs, workers or shard, or `out` holds another benchmark and
        not `overwrite`.
      ModelNotFoundError: no model folder (and not `s.oracle`).
    """
    out = Path(out)
    check_settings(s)
    check_shard(shard)
    check_range("--workers", workers, 1, integer=True)
    scorer = make_scorer(s)
    model = _model_meta(s, scorer)
    jobs = episode_jobs(s, shard)
    meta = _meta(s, model, jobs, shard)
    prepare_folder(out, s, model, overwrite, shard)
    outcomes.write_meta(out, meta)
    todo = [(out, pair, k) for pair, k in jobs if _excluded(out, pair, k) is None
            and not _episode_done(_episode_path(out, pair, k), meta)]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="benchmark build",
               disable=not progress)
    if workers == 1 or len(todo) <= 1:
        _worker_start(s, scorer)
        for job in todo:
            _build_job(job)
            bar.update()
    else:
        context = multiprocessing.get_context("spawn")
        with context.Pool(min(workers, len(todo)), _worker_start, (s,)) as pool:
            for _ in pool.imap_unordered(_build_job, todo):
                bar.update()
    bar.close()
    if not _assemble(out, jobs, meta):
        return Benchmark(out, {}, outcomes.read_meta(out))   # a shard of excluded episodes only
    return load_benchmark(out)


def merge_shards(out, parts, overwrite: bool = False) -> Benchmark:
    """Joins the shard folders `parts` (built with the same settings and model, `shard` 1..n each
    exactly once) into the benchmark folder `out`, as one build of all of them would be.

    Raises:
      ValueError: naming the part that is no shard, of other settings or model, repeated, or
        missing, or `out` holds another benchmark and not `overwrite`.
    """
    parts = [Path(p) for p in parts]
    if not parts:
        raise ValueError("merge: name at least one shard folder")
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
    out = Path(out)
    prepare_folder(out, s, first["model"], overwrite)
    for part, meta in zip(parts, metas):
        for pair, k in episode_jobs(s, tuple(meta["shard"])):
            source, target = _episode_path(part, pair, k), _episode_path(out, pair, k)
            if excluded_path(part, pair, k).is_file():
                source, target = excluded_path(part, pair, k), excluded_path(out, pair, k)
            if not source.is_file():
                raise ValueError(f"merge: {part} lacks {source.name} (its build has not finished)")
            data = source.read_bytes()
            write_atomic(target, lambda f, data=data: f.write(data))
    meta = _meta(s, first["model"], jobs, None)
    outcomes.write_meta(out, meta)
    _assemble(out, jobs, meta)
    return load_benchmark(out)


def settings_of(meta: dict) -> BuildSettings:
    """The `BuildSettings` recorded in a meta.json (unchecked: see `check_settings`)."""
    fields = {f.name for f in dataclasses.fields(BuildSettings)}
    values = {k: v for k, v in meta["settings"].items() if k in fields}
    return BuildSettings(**{**values, "pairs": tuple(values["pairs"])})
