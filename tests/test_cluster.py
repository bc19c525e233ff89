"""`jaxgrasp benchmark build --ray`: a tiny build on a real local Ray (loopback, 2 CPUs) gives the
tables of a one-process build, also when a worker is killed mid-episode; a worker that keeps
dying ends the build naming --ray and its episode, and the build resumes; bad addresses and a
missing Ray are one line each, the unreachable address at once. `benchmark execute --ray` on 2
workers writes the bytes of a one-process execute, and fails as a build does. Skipped without
Ray."""

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from jaxgrasp import cli
from planner.bench import build, cluster
from tests.test_bench_folders import TINY
from tests.test_benchmark import _same_tables

ray = pytest.importorskip("ray")
# pytest imports this file as a top-level module that a Ray worker cannot import: its episode
# builders travel by value.
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
SETTINGS = build.BuildSettings(**{**TINY, "episodes": 2})


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The one-process build that every Ray build must equal."""
    out = tmp_path_factory.mktemp("one") / "b"
    build.build_benchmark(out, SETTINGS, progress=False)
    return out


@pytest.fixture(scope="module")
def local_ray(reference):
    """A local Ray of 2 CPUs, started as `--ray local` starts one (after the reference, whose
    compiled programs the workers load from the run's cache); the builds join it."""
    assert cluster._connect(ray, "local", 2)
    yield
    ray.shutdown()


def _die_once(out, pair, k):
    """Episode 1 kills its worker the first time (a marker beside OUT), then builds."""
    marker = Path(out).parent / f"died-{k}"
    if k == 1 and not marker.exists():
        marker.touch()
        os.kill(os.getpid(), signal.SIGKILL)
    build._build_episode(out, pair, k)


def _always_die(out, pair, k):
    """Episode 1 kills every worker that starts it; the others build."""
    if k == 1:
        (Path(out).parent / f"tries-{os.getpid()}").touch()
        os.kill(os.getpid(), signal.SIGKILL)
    build._build_episode(out, pair, k)


def test_a_ray_build_on_loopback_equals_a_one_process_build(local_ray, reference, tmp_path,
                                                            capsys):
    assert ray.get_runtime_context().gcs_address.startswith("127.0.0.1:")
    assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
    build.build_benchmark(tmp_path / "r", SETTINGS, ray="local", workers=2)
    _same_tables(reference, tmp_path / "r")
    assert "2/2" in capsys.readouterr().err     # the build's bar, one update per episode


def test_a_worker_killed_mid_episode_is_replaced_and_its_episode_built_again(
        local_ray, reference, tmp_path, monkeypatch):
    monkeypatch.setattr(build, "_build_episode", _die_once)
    build.build_benchmark(tmp_path / "r", SETTINGS, progress=False, ray="local", workers=2)
    assert (tmp_path / "died-1").is_file()
    _same_tables(reference, tmp_path / "r")


def test_a_worker_that_keeps_dying_ends_the_build_and_a_rerun_resumes(local_ray, reference,
                                                                      tmp_path, monkeypatch):
    monkeypatch.setattr(build, "_build_episode", _always_die)
    with pytest.raises(build.WorkerLostError,
                       match=r"--ray local: the Ray worker building episode cup:drink #1 died 3 "
                             r"times .* rerun the same command to resume"):
        build.build_benchmark(tmp_path / "r", SETTINGS, progress=False, ray="local", workers=2)
    assert len(list(tmp_path.glob("tries-*"))) == cluster.MAX_TRIES
    monkeypatch.undo()
    build.build_benchmark(tmp_path / "r", SETTINGS, progress=False)
    _same_tables(reference, tmp_path / "r")


def test_more_workers_than_the_cluster_has_cpus_is_refused(local_ray, tmp_path):
    with pytest.raises(ValueError, match=r"--workers 5: the Ray cluster at --ray auto has 2 CPUs"):
        build.build_benchmark(tmp_path / "r", SETTINGS, progress=False, ray="auto", workers=5)


@pytest.mark.parametrize("address,message", [
    ("127.0.0.1:1", "--ray 127.0.0.1:1: cannot reach a Ray cluster there (Connection refused)"),
    ("head-node", "--ray: expected local, auto or HOST:PORT"),
    ("127.0.0.1:70000", "--ray: expected local, auto or HOST:PORT"),
])
def test_a_bad_address_is_one_line_at_once_and_writes_nothing(tmp_path, capsys, address, message):
    started = time.monotonic()
    assert cli.main(["benchmark", "build", "--out", str(tmp_path / "x"), "--oracle",
                     "--ray", address]) == 1
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert time.monotonic() - started < 30 and not (tmp_path / "x").exists()


# A build against argv[1], a port that accepts connections but never answers, given 3 s.
_SILENT = """
import sys
from jaxgrasp import cli
from planner.bench import cluster
cluster.CONNECT_SECONDS = 3
sys.exit(cli.main(["benchmark", "build", "--out", sys.argv[2], "--oracle", "--ray", sys.argv[1]]))
"""


def test_an_address_that_never_answers_is_given_up_on(tmp_path):
    root = Path(__file__).resolve().parents[1]
    # Ray would dial the machine's own address for 127.0.0.1 (its switch keeps it on loopback).
    env = dict(os.environ, JAX_PLATFORMS="cpu", RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0",
               PYTHONPATH=os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]))
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)      # the kernel completes the handshakes; nothing ever answers
        address = f"127.0.0.1:{silent.getsockname()[1]}"
        started = time.monotonic()
        done = subprocess.run([sys.executable, "-c", _SILENT, address, str(tmp_path / "x")],
                              env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done.stderr[-2000:]
    assert f"--ray {address}: no Ray cluster answered within 3 s" in done.stderr
    assert time.monotonic() - started < 60


def test_without_ray_the_build_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)    # `import ray` fails as where it is absent
    assert cli.main(["benchmark", "build", "--out", str(tmp_path / "x"), "--oracle",
                     "--ray"]) == 1
    err = capsys.readouterr().err
    assert "--ray: Ray is not installed" in err and "pip install -e '.[cluster]'" in err


@pytest.fixture(scope="module")
def executed_here(reference, tmp_path_factory):
    """The reference build (a copy) executed in one process by the network frontend, 2 episodes
    (before the Ray tests' actors execute, so they load its compiled programs)."""
    pytest.importorskip("mujoco")
    from planner.bench import execution

    out = tmp_path_factory.mktemp("executed") / "b"
    shutil.copytree(reference, out)
    assert execution.execute_build(out, "network", progress=False) == 2
    return out


def _unexecuted(reference, tmp_path) -> Path:
    out = tmp_path / "b"
    shutil.copytree(reference, out)
    return out


def _executed_files(out) -> dict:
    return {p.name: p.read_bytes() for p in sorted((Path(out) / "executed").glob("*.npz"))}


def test_an_execute_on_ray_writes_the_files_of_a_one_process_execute(
        executed_here, local_ray, reference, tmp_path, capsys):
    out = _unexecuted(reference, tmp_path)
    assert cli.main(["benchmark", "execute", str(out), "--frontend", "network", "--ray",
                     "--ray-workers", "2"]) == 0
    want = _executed_files(executed_here)
    assert len(want) == 2 and _executed_files(out) == want
    got = capsys.readouterr()
    assert "2/2" in got.err                             # the bar, one update per episode
    for e in (0, 1):                                    # each episode's line, from the driver
        assert f"network episode {e} (cup:drink): task successes" in got.out


def _always_die_executing(job, progress=True):
    """Episode 1 kills every worker that starts it; the others execute."""
    from planner.bench import execution

    if job[2] == 1:
        (Path(job[0]).parent / f"tries-{os.getpid()}").touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return execution._execute_job(job, progress)


def test_an_execute_worker_that_keeps_dying_ends_it_naming_ray_and_a_rerun_resumes(
        executed_here, local_ray, reference, tmp_path, monkeypatch):
    from planner.bench import execution

    out = _unexecuted(reference, tmp_path)
    monkeypatch.setattr(execution, "_execute_job", _always_die_executing)
    with pytest.raises(build.WorkerLostError,
                       match=r"^benchmark execute --ray local: the Ray worker executing "
                             r"episode 1 \(cup:drink\) died 3 times .* try fewer --ray-workers; "
                             r"[01] of the 2 episodes to execute were saved: rerun the same"):
        execution.execute_build(out, "mesh", progress=False, ray="local", workers=2)
    assert len(list(tmp_path.glob("tries-*"))) == cluster.MAX_TRIES
    monkeypatch.undo()
    done = execution.execute_build(out, "mesh", progress=False)
    assert done in (1, 2) and len(_executed_files(out)) == 2


def test_an_execute_on_more_workers_than_the_cluster_has_cpus_is_refused(
        executed_here, local_ray, reference, tmp_path):
    from planner.bench import execution

    with pytest.raises(ValueError, match=r"--ray-workers 5: the Ray cluster at --ray auto has 2"):
        execution.execute_build(_unexecuted(reference, tmp_path), "mesh", progress=False,
                                ray="auto", workers=5)


@pytest.mark.parametrize("flags,message", [
    (["--ray", "127.0.0.1:1"],
     "--ray 127.0.0.1:1: cannot reach a Ray cluster there (Connection refused)"),
    (["--ray", "head-node"], "--ray: expected local, auto or HOST:PORT"),
    (["--ray-workers", "2"], "--ray-workers: the number of Ray workers, only with --ray"),
    (["--ray", "--ray-workers", "0"], "--ray-workers: expected a positive number, got 0"),
    (["--ray", "--ray-workers", "9999"], "--ray-workers: expected at most"),
])
def test_bad_execute_ray_options_are_one_line_at_once(tmp_path, capsys, flags, message):
    pytest.importorskip("mujoco")
    started = time.monotonic()
    assert cli.main(["benchmark", "execute", str(tmp_path / "x"), *flags]) == 1
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert time.monotonic() - started < 30


def test_without_ray_execute_names_the_extra(tmp_path, capsys, monkeypatch):
    pytest.importorskip("mujoco")
    monkeypatch.setitem(sys.modules, "ray", None)
    assert cli.main(["benchmark", "execute", str(tmp_path / "x"), "--ray"]) == 1
    err = capsys.readouterr().err
    assert "--ray: Ray is not installed" in err and "pip install -e '.[cluster]'" in err
