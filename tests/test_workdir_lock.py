"""The workdir lock: of processes taking over a stale lock at the same moment, exactly one gets
it; a training run refuses a workdir in use and takes over a stale lock."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from train import loop
from train.checkpoint import WorkdirLock, WorkdirLockedError

# A contender: waits for the barrier file, then takes the lock. The check whether the old owner
# lives is slowed down, so that every contender has seen the dead owner before any takes over
# (the window a takeover by unlink and re-create leaves open). The winner holds the lock until
# the test lets it go, so that a late contender finds it held, not released.
_CONTENDER = """
import sys, time, warnings
from pathlib import Path
from train import checkpoint

alive = checkpoint._alive
def slow_alive(pid):
    time.sleep(0.5)
    return alive(pid)
checkpoint._alive = slow_alive
workdir, barrier, release, ready = (Path(a) for a in sys.argv[1:])
ready.touch()
while not barrier.exists():
    time.sleep(0.001)
try:
    with warnings.catch_warnings(record=True), checkpoint.WorkdirLock(workdir):
        print("got", flush=True)
        while not release.exists():
            time.sleep(0.01)
except checkpoint.WorkdirLockedError as err:
    print("refused:", err, flush=True)
"""


def _dead_pid() -> int:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    return dead.pid


def _wait_for(predicate, what: str, seconds: float = 120.0):
    end = time.monotonic() + seconds
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def test_contenders_for_a_stale_lock_get_it_exactly_once(tmp_path):
    workdir, barrier, release = tmp_path / "work", tmp_path / "go", tmp_path / "release"
    workdir.mkdir()
    (workdir / "lock").write_text(f"{_dead_pid()}\n")
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ,
           "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
    args = [str(workdir), str(barrier), str(release)]
    procs = [subprocess.Popen([sys.executable, "-c", _CONTENDER, *args,
                               str(tmp_path / f"ready-{i}")],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for i in range(3)]
    try:
        _wait_for(lambda: len(list(tmp_path.glob("ready-*"))) == len(procs),
                  "the contenders to start")
        barrier.touch()
        _wait_for(lambda: sum(p.poll() is not None for p in procs) >= len(procs) - 1,
                  "the refused ones")
        release.touch()
        results = [p.communicate(timeout=60) for p in procs]
    finally:
        for p in procs:
            p.kill()
    outs = [out for out, _ in results]
    assert sum(out.startswith("got") for out in outs) == 1, results
    assert sum(out.startswith("refused:") and "is in use by" in out for out in outs) == 2, results
    assert not (workdir / "lock").exists()  # the winner released it


def test_the_lock_names_its_live_owner_and_is_taken_over_from_a_dead_one(tmp_path):
    pid = _dead_pid()
    (tmp_path / "lock").write_text(f"{pid}\n")
    with pytest.warns(UserWarning, match=f"stale lock of process {pid}"), WorkdirLock(tmp_path):
        assert (tmp_path / "lock").read_text() == f"{os.getpid()}\n"
        with pytest.raises(WorkdirLockedError, match=f"in use by process {os.getpid()}"):
            WorkdirLock(tmp_path).__enter__()
    assert not (tmp_path / "lock").exists()


def _train(tiny_run, workdir, **kw):
    return loop.train(tiny_run.config, workdir, data=tiny_run.data, graph=tiny_run.graph,
                      progress=False, **kw)


def test_a_workdir_in_use_is_refused(tiny_run, tiny_workdir):
    (tiny_workdir / "lock").write_text(f"{os.getppid()}\n")  # a live process
    log = (tiny_workdir / "metrics.jsonl").read_bytes()
    with pytest.raises(WorkdirLockedError, match=f"in use by process {os.getppid()}"):
        _train(tiny_run, tiny_workdir)
    assert (tiny_workdir / "metrics.jsonl").read_bytes() == log
    assert (tiny_workdir / "lock").read_text().strip() == str(os.getppid())


def test_a_stale_lock_is_taken_over_and_released(tiny_run, tiny_workdir):
    pid = _dead_pid()
    (tiny_workdir / "lock").write_text(f"{pid}\n")
    with pytest.warns(UserWarning, match=f"stale lock of process {pid}"):
        _train(tiny_run, tiny_workdir, stop_after=20)
    assert not (tiny_workdir / "lock").exists()
