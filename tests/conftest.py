"""Session fixtures: the expensive artefacts that several test files read, built once per run,
and a compilation cache of the run.

Each fixture is read-only. A test that trains on, locks, damages or rewrites one works on a copy
in its own `tmp_path` (`tiny_workdir` is that copy for the tiny run; a tiny benchmark's folder is
copied with `shutil.copytree`).

XLA's persistent compilation cache lives in a temporary folder of the run (removed at its end,
so every run starts empty, as from a fresh clone): a program compiled once is loaded, not
compiled again, when a later test builds it through another jit wrapper (a new lambda, a model
loaded again) or in a subprocess (the environment variables carry the folder there). Every
program is kept, however quickly it compiled: a spawned build worker or command-line subprocess
compiles hundreds of small ones.
"""

from __future__ import annotations

import gc
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, NamedTuple

import pytest
from fakes import TINY_BENCHMARK, FakeTaskGrasp, tiny_config
from outcome_tables import make_outcome_folder

_CACHE_ENV = "JAX_COMPILATION_CACHE_DIR"
_MIN_TIME_ENV = "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"
_cache_dir = pytest.StashKey[str]()


def pytest_configure(config):
    """Points JAX (here and in subprocesses) at a new cache folder before anything compiles."""
    import jax

    path = config.stash[_cache_dir] = tempfile.mkdtemp(prefix="jaxgrasp-tests-xla-cache-")
    os.environ[_CACHE_ENV] = path
    os.environ[_MIN_TIME_ENV] = "0"
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


@pytest.fixture
def failed_restores():
    """For a test that makes orbax fail a restore (damaged files): orbax leaves that restore's
    read coroutines to the garbage collector, whose report of them (an unraisable exception, and
    once in a while CPython's "AST constructor recursion depth mismatch" in whatever compiles at
    that moment) would land in a later test. Collected here, at the end of the test, where the
    test's own filter applies (`@pytest.mark.filterwarnings("ignore::pytest.
    PytestUnraisableExceptionWarning")` beside `@pytest.mark.usefixtures("failed_restores")`)."""
    yield
    gc.collect()


def pytest_unconfigure(config):
    shutil.rmtree(config.stash[_cache_dir], ignore_errors=True)
    os.environ.pop(_CACHE_ENV, None)
    os.environ.pop(_MIN_TIME_ENV, None)


class TinyRun(NamedTuple):
    """The tiny training run: what it was trained on, and what it left."""

    data: FakeTaskGrasp
    graph: Any  # jaxgrasp.graph.KnowledgeGraph of `data`
    config: Any  # train.config.ExperimentConfig: fakes.tiny_config()
    workdir: Path  # config.json, graph.json, metrics.jsonl, checkpoints/10 and checkpoints/20
    result: dict  # loop.train's return at step 20: {'state': TrainState, 'step': 20, ...}


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> TinyRun:
    """`fakes.tiny_config()` trained on `FakeTaskGrasp()` and stopped at step 20 as if interrupted,
    with step 10's checkpoint kept beside step 20's (as a best checkpoint would be).

    Read-only: train on, lock or damage `tiny_workdir` (a copy) instead.
    """
    from train import loop
    from train.checkpoint import CHECKPOINTS
    from train.data import graph_of

    data = FakeTaskGrasp()
    graph = graph_of(data)
    config = tiny_config()
    workdir = tmp_path_factory.mktemp("tiny_run")
    loop.train(config, workdir, data=data, graph=graph, progress=False, stop_after=10)
    step10 = tmp_path_factory.mktemp("tiny_run_step10") / "10"
    shutil.copytree(workdir / CHECKPOINTS / "10", step10)
    result = loop.train(config, workdir, data=data, graph=graph, progress=False, stop_after=20)
    shutil.copytree(step10, workdir / CHECKPOINTS / "10")
    return TinyRun(data, graph, config, workdir, result)


@pytest.fixture
def tiny_workdir(tiny_run, tmp_path) -> Path:
    """A private copy of `tiny_run.workdir` (in `tmp_path / 'work'`), free to train on or damage."""
    out = tmp_path / "work"
    shutil.copytree(tiny_run.workdir, out)
    return out


@pytest.fixture(scope="session")
def tiny_benchmark(tmp_path_factory):
    """`tiny_benchmark(**changes)`: `fakes.TINY_BENCHMARK` with `changes` built (a
    `planner.bench.Benchmark`), once per run for each set of changes. The test modules differ only
    in what they need (more episodes, more candidates, the network frontend), so every build has
    the same array shapes and compiles nothing another one compiled.

    Read-only: copy the folder before building into it or damaging it (`benchmark run` on it
    adds only results.json and the figure, which no build reads).
    """
    from planner.bench import build

    built = {}

    def get(**changes):
        key = tuple(sorted(changes.items()))
        if key not in built:
            out = tmp_path_factory.mktemp("tiny_benchmark") / "b"
            built[key] = build.build_benchmark(
                out, build.BuildSettings(**{**TINY_BENCHMARK, **changes}), progress=False)
        return built[key]

    return get


@pytest.fixture(scope="session")
def outcome_folder(tmp_path_factory) -> Path:
    """A synthetic benchmark outcome folder (`outcome_tables.make_outcome_folder`: 8 episodes of
    4 instances, 6 recorded views each), for sweeps and tuning.

    Read-only: copy it (or the files a test rewrites) into `tmp_path` first.
    """
    return make_outcome_folder(tmp_path_factory.mktemp("outcomes") / "bench", episodes=8, views=6)
