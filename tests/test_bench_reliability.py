"""Benchmark folders under concurrency, kills and full disks: one writer at a time, studies tied
to their tables, deletions that never follow a link, workers that die reported, every write
resumable, and bounds checked before any work. Real processes where a race or a kill is tested
(released together by a barrier file); a full disk is an injected ENOSPC."""

import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

import planner
from jaxgrasp import cli, files
from planner.bench import build, outcomes, sweep
from tests.fakes import TINY_BENCHMARK as TINY

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, JAX_PLATFORMS="cpu",
           PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))


@pytest.fixture(scope="module")
def built(tiny_benchmark):
    """The tiny benchmark (tests/conftest.py), one episode; read-only."""
    return tiny_benchmark().folder


@pytest.fixture
def copy(built, tmp_path):
    folder = tmp_path / "copy"
    shutil.copytree(built, folder)
    return folder


@pytest.fixture
def synthetic(outcome_folder):
    """The synthetic outcome folder (tests/conftest.py: 8 episodes, 6 views); read-only."""
    return outcome_folder


@pytest.fixture
def fake(synthetic, tmp_path):
    folder = tmp_path / "fake"
    shutil.copytree(synthetic, folder)
    return folder


def _full_disk():
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


# ------------------------------------------------------------------ 1. one writer per folder

# Holds the lock of argv[2] from the moment the barrier file argv[1] appears, for 1 s.
_HOLDER = """
import sys, time
from pathlib import Path
from jaxgrasp.files import FolderInUseError, folder_lock
go, folder = Path(sys.argv[1]), sys.argv[2]
(go.parent / f"ready-{sys.argv[3]}").touch()
while not go.exists():
    time.sleep(0.001)
try:
    with folder_lock(folder, "--out", shared=sys.argv[4] == "shared"):
        print("held", flush=True)
        time.sleep(float(sys.argv[5]))
except FolderInUseError as err:
    print(err)
    sys.exit(3)
"""


def _holders(tmp_path, folder, modes, seconds=1.0):
    go = tmp_path / "go"
    procs = [subprocess.Popen([sys.executable, "-c", _HOLDER, str(go), str(folder), str(i), mode,
                               str(seconds)], env=ENV, stdout=subprocess.PIPE, text=True)
             for i, mode in enumerate(modes)]
    while len(list(tmp_path.glob("ready-*"))) < len(procs):
        assert all(p.poll() is None for p in procs)
        time.sleep(0.01)
    go.touch()
    return procs


def test_two_writers_released_together_one_is_refused_naming_the_other(tmp_path):
    folder = tmp_path / "b"
    folder.mkdir()
    procs = _holders(tmp_path, folder, ["alone", "alone"])
    outs = [p.communicate(timeout=60)[0] for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 3], outs
    winner = procs[[p.returncode for p in procs].index(0)]
    refused = outs[[p.returncode for p in procs].index(3)]
    assert f"in use by process {winner.pid} (" in refused and "--wait" in refused
    assert [p.name for p in folder.iterdir()] == []     # the holders' notes are gone


def test_readers_share_the_lock(tmp_path):
    folder = tmp_path / "b"
    folder.mkdir()
    procs = _holders(tmp_path, folder, ["shared", "shared"])
    assert [p.wait(timeout=60) for p in procs] == [0, 0]


def test_a_build_is_refused_while_another_writes_its_folder_or_waits(copy, tmp_path, capsys):
    holder = _holders(tmp_path, copy, ["alone"], seconds=2.0)[0]
    assert holder.stdout.readline() == "held\n"
    argv = ["benchmark", "build", "--out", str(copy), "--oracle", "--pairs", "cup:drink"]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert f"is in use by process {holder.pid} (-c {tmp_path / 'go'} {copy} 0 alone 2.0)" in err
    assert err.count("\n") == 1
    # --wait: the build starts once the holder is done (here: a resume of another build is
    # refused as ever, after the wait).
    started = time.monotonic()
    assert cli.main([*argv, "--wait"]) == 1
    assert "holds another benchmark" in capsys.readouterr().err
    assert holder.wait(timeout=60) == 0 and time.monotonic() - started > 0.5


def test_a_row_of_another_seed_is_built_again(copy):
    path = copy / "episodes" / "cup-drink-000.npz"
    with np.load(path) as data:
        row = {k: data[k] for k in data.files}
    np.savez(path, **{**row, "episode_seed": row["episode_seed"] + 1})
    with pytest.warns(UserWarning, match=r"again: .*episode seed \d+, expected pair 0 .* seed"):
        benchmark = build.build_benchmark(copy, build.BuildSettings(**TINY), progress=False)
    assert benchmark.tables["episode_seed"][0] == row["episode_seed"]


# ------------------------------------------------- 2. studies tied to their tables; storage URLs

def _tune(folder, *extra):
    return cli.main(["tune", str(folder), "--params", "task_w_unknown", "--trials", "2",
                     "--batch", "1", *extra])


def test_a_study_is_not_resumed_on_rebuilt_tables(fake, capsys):
    assert _tune(fake) == 0
    first = outcomes.tables_fingerprint(fake)
    with np.load(fake / "outcomes.npz") as data:
        tables = {k: data[k] for k in data.files}
    tables["ap"] = tables["ap"][:, ::-1].copy()          # another build of the same settings
    np.savez(fake / "outcomes.npz", **tables)
    capsys.readouterr()
    assert _tune(fake, "--trials", "3") == 1
    err = capsys.readouterr().err
    assert first in err and outcomes.tables_fingerprint(fake) in err and "built again" in err


def test_a_folder_name_with_url_characters_keeps_its_study_inside(synthetic, tmp_path):
    folder = tmp_path / "q?x%41#y"
    shutil.copytree(synthetic, folder)
    assert _tune(folder) == 0
    assert (folder / "tune" / "study.db").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["q?x%41#y"]


def test_overwrite_removes_studies_and_never_follows_a_linked_episodes(copy, tmp_path):
    for name in ("tune/study.db", "tune/tune_curve.png", "sweep/sweep.npz"):
        (copy / name).parent.mkdir(exist_ok=True)
        (copy / name).write_bytes(b"old")
    (copy / "tune" / "notes.txt").write_text("mine")
    other = tmp_path / "other"          # another folder's files, episodes/ a link to them
    shutil.move(copy / "episodes", other)
    (copy / "episodes").symlink_to(other, target_is_directory=True)
    before = {p.name: p.read_bytes() for p in other.iterdir()}
    with pytest.warns(UserWarning, match=r"removed the tune of the replaced tables"):
        build.build_benchmark(copy, build.BuildSettings(**{**TINY, "seed": 4}), overwrite=True,
                              progress=False)
    assert {p.name: p.read_bytes() for p in other.iterdir()} == before
    assert not (copy / "episodes").is_symlink()
    assert sorted(p.name for p in (copy / "tune").iterdir()) == ["notes.txt"]
    assert not (copy / "sweep").exists()


@pytest.mark.parametrize("spell", ["same", "relative", "link"])
def test_merge_refuses_an_out_that_is_one_of_its_parts(copy, tmp_path, monkeypatch, spell):
    before = {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    out = {"same": copy, "relative": Path("copy"), "link": tmp_path / "link"}[spell]
    if spell == "link":
        out.symlink_to(copy)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=r"merge: OUT .* is the part"):
        build.merge_shards(out, [copy], overwrite=True)
    assert {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()} == before


# ------------------------------------------------------------------------- 4. workers that die

def _stall(out, pair, k):
    """A worker's episode that records its pid and stalls (or returns, for the episodes listed
    in STALL_RETURN)."""
    if str(k) in os.environ.get("STALL_RETURN", "").split(","):
        return
    (Path(os.environ["STALL_DIR"]) / f"stall-{k}").write_text(str(os.getpid()))
    time.sleep(60)


def _pid_of(folder, k, timeout=120):
    path = folder / f"stall-{k}"
    deadline = time.monotonic() + timeout
    while not (path.is_file() and path.read_text()):
        assert time.monotonic() < deadline, f"no worker started episode {k}"
        time.sleep(0.05)
    return int(path.read_text())


def test_a_killed_worker_ends_the_build_naming_its_episode_and_a_rerun_resumes(tmp_path,
                                                                              monkeypatch):
    monkeypatch.setenv("STALL_DIR", str(tmp_path))
    monkeypatch.setenv("STALL_RETURN", "0")
    monkeypatch.setattr(build, "_build_episode", _stall)
    s = build.BuildSettings(**{**TINY, "episodes": 2})
    killer = threading.Thread(target=lambda: os.kill(_pid_of(tmp_path, 1), signal.SIGKILL))
    killer.start()
    with pytest.raises(build.WorkerLostError, match=r"episode cup:drink #1 \(worker \d+, killed "
                                                    r"by SIGKILL\).*rerun the same command"):
        build.build_benchmark(tmp_path / "b", s, progress=False, workers=2)
    killer.join()
    monkeypatch.undo()
    benchmark = build.build_benchmark(tmp_path / "b", s, progress=False)
    assert len(benchmark.tables["pair"]) == 2


_PARENT = """
import os, sys
import tests.test_bench_reliability as t
from planner.bench import build
from tests.fakes import TINY_BENCHMARK as TINY
build._build_episode = t._stall
build.build_benchmark(sys.argv[1], build.BuildSettings(**{**TINY, "episodes": 2}),
                      progress=False, workers=2)
"""


def test_killing_the_parent_stops_its_workers(tmp_path):
    parent = subprocess.Popen([sys.executable, "-c", _PARENT, str(tmp_path / "b")], cwd=ROOT,
                              env={**ENV, "STALL_DIR": str(tmp_path)})
    try:
        workers = [psutil.Process(_pid_of(tmp_path, k)) for k in (0, 1)]
    finally:
        parent.kill()
        parent.wait()
    deadline = time.monotonic() + 10
    while any(_running(w) for w in workers):
        assert time.monotonic() < deadline, "a worker outlived its parent"
        time.sleep(0.1)


def _running(process) -> bool:
    try:
        return process.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


# ------------------------------------------------- 5. resumable after a kill or a full disk

def test_a_full_disk_at_the_tables_names_the_file_and_the_same_call_resumes(copy,
                                                                            monkeypatch):
    (copy / "outcomes.npz").unlink()
    stale = [copy / ".outcomes.npz.k1ll3d.tmp", copy / "episodes" / ".cup-drink-000.npz.x.tmp"]
    for path in stale:
        path.write_bytes(b"half")
    real = np.savez_compressed

    def full(f, **arrays):
        f.write(b"partial")
        raise _full_disk()

    monkeypatch.setattr(np, "savez_compressed", full)
    with pytest.raises(OSError) as failed:
        build.build_benchmark(copy, build.BuildSettings(**TINY), progress=False)
    assert cli.os_error_line(failed.value) == f"{copy / 'outcomes.npz'}: No space left on device"
    monkeypatch.setattr(np, "savez_compressed", real)
    build.build_benchmark(copy, build.BuildSettings(**TINY), progress=False)
    assert not any(path.exists() for path in stale)
    assert not list(copy.rglob("*.tmp"))


def test_an_overwrite_killed_midway_finishes_on_the_rerun(copy, monkeypatch):
    (copy / "results.json").write_text("{}")
    other = build.BuildSettings(**{**TINY, "seed": 4})

    def killed(out):
        raise KeyboardInterrupt

    monkeypatch.setattr(build, "_remove_studies", killed)
    with pytest.raises(KeyboardInterrupt):
        build.build_benchmark(copy, other, overwrite=True, progress=False)
    assert json.loads((copy / "meta.json").read_text())[build.REPLACING] is True
    monkeypatch.undo()
    benchmark = build.build_benchmark(copy, other, progress=False)   # no --overwrite needed
    assert benchmark.meta["settings"]["seed"] == 4 and build.REPLACING not in benchmark.meta
    assert benchmark.tables["episode_seed"][0] == build.episode_seed(4, "cup:drink", 0)


def test_a_merge_stopped_by_a_full_disk_resumes(copy, tmp_path, monkeypatch):
    meta = json.loads((copy / "meta.json").read_text())
    (copy / "meta.json").write_text(json.dumps({**meta, "shard": [1, 1]}))   # a 1-of-1 shard
    real = files.write_atomic
    episode = "cup-drink-000.npz"

    def full(path, write):
        if Path(path).name == episode:
            raise _full_disk()
        real(path, write)

    monkeypatch.setattr(build, "write_atomic", full)
    with pytest.raises(OSError, match="No space"):
        build.merge_shards(tmp_path / "m", [copy])
    assert (tmp_path / "m" / "meta.json").is_file()      # the folder is a benchmark: resumable
    monkeypatch.setattr(build, "write_atomic", real)
    merged = build.merge_shards(tmp_path / "m", [copy])
    assert len(merged.tables["pair"]) == 1


def test_a_sweep_stopped_by_a_full_disk_keeps_the_old_sweep(fake, monkeypatch, capsys):
    argv = ["sweep", str(fake), "--grid", "task_w_unknown=0:1:3"]
    assert cli.main(argv) == 0
    before = (fake / "sweep" / "sweep.npz").read_bytes()
    with np.load(fake / "sweep" / "sweep.npz") as data:
        assert str(data["tables"]) == outcomes.tables_fingerprint(fake)
    (fake / "sweep" / ".sweep.npz.k1ll3d.tmp").write_bytes(b"")
    real = np.savez

    def full(f, **arrays):
        real(f, **arrays)
        raise _full_disk()

    monkeypatch.setattr(np, "savez", full)
    assert cli.main(argv) == 1
    assert "sweep.npz: No space left on device" in capsys.readouterr().err
    assert (fake / "sweep" / "sweep.npz").read_bytes() == before
    assert not list((fake / "sweep").glob("*.tmp"))


# -------------------------------------------- 6. tables printed even when nothing can be written

def test_run_prints_its_tables_when_it_cannot_write(copy, monkeypatch, capsys):
    def full(path, *args):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(files, "write_text_atomic", full)
    monkeypatch.setattr("planner.bench.figures.write_atomic", full)
    assert cli.main(["benchmark", "run", str(copy)]) == 0
    out, err = capsys.readouterr()
    assert "mean of pairs" in out
    assert f"could not write {copy / 'results.json'} (No space left on device)" in err
    assert f"could not write {copy / 'benchmark.png'} (No space left on device)" in err
    assert not (copy / "results.json").exists()


# --------------------------------------------------------------------- 7. bounds before work

@pytest.mark.parametrize("args, message", [
    (["--episodes", "100000000"], r"--episodes: expected an integer in \[1, 1000\]"),
    (["--views", "5000"], r"--views: expected an integer in \[2, 256\]"),
    (["--seed", str(10**12)], r"--seed: expected an integer in \[0, 4294967295\]"),
    (["--workers", "100000"], r"--workers: expected an integer in \[1, \d+\]"),
])
def test_builds_beyond_the_bounds_are_refused_at_once(tmp_path, capsys, args, message):
    started = time.monotonic()
    assert cli.main(["benchmark", "build", "--out", str(tmp_path / "b"), "--oracle",
                     *args]) == 1
    assert time.monotonic() - started < 1.0
    assert re.search(message, capsys.readouterr().err)
    assert not (tmp_path / "b").exists()


def test_an_out_under_a_file_is_one_line(tmp_path, capsys):
    (tmp_path / "afile").write_text("")
    assert cli.main(["benchmark", "build", "--out", str(tmp_path / "afile" / "sub"),
                     "--oracle", "--quick"]) == 1
    assert f"cannot create {tmp_path / 'afile' / 'sub'}: {tmp_path / 'afile'} is a file" in \
        capsys.readouterr().err


def test_episode_seeds_keep_their_values_and_refuse_a_thousandth_episode():
    # today's formula, which the reported folders were built with
    code = ([c.name for c in build.catalog.CLASSES].index("cup") * 100
            + build.catalog.TASKS.index("drink"))
    for seed, k in ((0, 0), (1, 999), (7, 31)):
        assert build.episode_seed(seed, "cup:drink", k) == (seed * 10_000 + code) * 1000 + k
    with pytest.raises(ValueError, match=r"episode: expected an integer in \[0, 999\]"):
        build.episode_seed(0, "cup:drink", 1000)


def test_a_sweep_beyond_the_memory_is_refused_before_any_work(fake, monkeypatch):
    monkeypatch.setattr(sweep, "memory_bytes", lambda: 1 << 20)
    data = outcomes.load_benchmark(fake)
    fields, settings = sweep.grid_settings([sweep.parse_grid("percentile=80:95:40")])
    started = time.monotonic()
    with pytest.raises(ValueError, match=r"--grid: one episode of this sweep needs an estimated "
                                         r"\d+ MiB .*more than the 1 MiB"):
        sweep.best_indices(data, fields, settings)
    assert time.monotonic() - started < 1.0


def test_candidate_views_beyond_the_limit_are_refused_at_once():
    started = time.monotonic()
    with pytest.raises(ValueError, match=r"n: expected an integer in \[1, 4096\]"):
        planner.candidate_views(32768, 0.5, 10.0, 80.0)
    assert time.monotonic() - started < 1.0
