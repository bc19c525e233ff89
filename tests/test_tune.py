"""`jaxgrasp tune`: study resumption on SQLite, refused resumption with another setup, two workers
started together on a fresh SQLite and a real PostgreSQL, splits, bad input."""

import glob
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from jaxgrasp import cli
from planner.bench import sweep, tune
from planner.bench.outcomes import load_benchmark

optuna = pytest.importorskip("optuna")
ROOT = Path(__file__).resolve().parents[1]


def test_split_by_instance_keeps_instances_together():
    instance = np.array([3, 3, 1, 1, 7, 7, 2, 9, 9, 4])
    tuning, held = tune.split_by_instance(instance, 0.3, seed=1)
    assert sorted(np.concatenate([tuning, held]).tolist()) == list(range(10))
    assert not set(instance[tuning]) & set(instance[held]) and len(held) > 0


def test_tune_resumes_the_sqlite_study_and_scores_trials_exactly(outcome_folder, tmp_path,
                                                                  capsys):
    out = tmp_path / "t"
    base = ["tune", str(outcome_folder), "--params", "w1,w2", "--batch", "3", "--out", str(out)]
    assert cli.main(base + ["--trials", "4"]) == 0
    assert "4 complete trials (4 told now)" in capsys.readouterr().out
    assert cli.main(base + ["--trials", "7"]) == 0
    text = capsys.readouterr().out
    assert "7 complete trials (3 told now)" in text and "paper" in text
    assert (out / "tune_curve.png").stat().st_size > 1000
    study = optuna.load_study(study_name="planner", storage=f"sqlite:///{out / 'study.db'}")
    trials = tune.completed(study)
    assert len(trials) == 7
    # Every told value is the tuning-split objective of its setting, planned on its own (one
    # setting a call, as the held-out row is: no compile beyond the command's).
    outcomes = load_benchmark(outcome_folder)
    tuning, _ = tune.split_by_instance(outcomes.instance, 0.3, 0)
    want = []
    for t in trials:
        setting = np.array([[t.params["w1"], t.params["w2"]]])
        best = sweep.best_indices(outcomes, ["w1", "w2"], setting, episodes=tuning)
        # The default: the folder's headline, the network frontend's AP.
        want.append(sweep.score(outcomes, best, "ap_net", tuning).mean())
    np.testing.assert_allclose([t.value for t in trials], want, rtol=1e-6)


@pytest.mark.parametrize("args,message", [
    (["--storage", "postgresql+psycopg://nobody@127.0.0.1:1/none"], "cannot open the study"),
    (["--params", "w1,colour"], "unknown"),
    (["--params", "w1=1:0"], "empty or NaN"),
    (["--params", "w2=-1:1"], "PlannerConfig.w2"),
    (["--params", "w1=0:inf"], "--params 'w1=0:inf': expected a finite number, got inf"),
    (["--trials", "0"], "--trials"),
    (["--batch", "0"], "--batch"),
    (["--chunk", "-2"], "--chunk"),
    (["--held-out", "1"], "--held-out"),
    (["--seed", "-1"], "--seed: expected an integer in [0, 4294967295], got -1"),
])
def test_tune_bad_input_one_line_exit_1(outcome_folder, tmp_path, capsys, args, message):
    rc = cli.main(["tune", str(outcome_folder), "--out", str(tmp_path / "t")] + args)
    err = capsys.readouterr().err
    assert rc == 1 and message in err and len(err.strip().splitlines()) == 1
    if "--storage" not in args:
        assert not (tmp_path / "t").exists()   # checked before anything is written


def test_tune_refuses_to_resume_a_study_with_another_setup(outcome_folder, tmp_path, capsys):
    # Task-NBV's weights: looked up, no planner compile.
    base = ["tune", str(outcome_folder), "--out", str(tmp_path / "t"), "--batch", "2"]
    assert cli.main(base + ["--params", "task_w_unknown", "--trials", "2"]) == 0
    capsys.readouterr()
    for args, differs in [
        (["--params", "task_w_unknown", "--objective", "ap"],
         "--objective ap (the study's: ap_net)"),
        (["--params", "task_w_unknown,task_w_rear"],
         "--params task_w_unknown=0:2,task_w_rear=0:2 (the study's: task_w_unknown=0:2)"),
        (["--params", "task_w_unknown=0:0.5"],
         "--params task_w_unknown=0:0.5 (the study's: task_w_unknown=0:2)"),
        (["--params", "task_w_unknown", "--seed", "3", "--held-out", "0.5"],
         "--held-out 0.5 (the study's: 0.3); --seed 3 (the study's: 0)"),
    ]:
        assert cli.main(base + args + ["--trials", "4"]) == 1
        err = capsys.readouterr().err
        assert f"holds trials of another setup: {differs}; resume it" in err, err
        assert "use another --study name or --out" in err and len(err.strip().splitlines()) == 1
    study = optuna.load_study(study_name="planner", storage=f"sqlite:///{tmp_path / 't/study.db'}")
    assert len(study.get_trials()) == 2   # refused before any trial ran
    assert cli.main(base + ["--params", "task_w_unknown", "--trials", "3"]) == 0
    assert "3 complete trials (1 told now)" in capsys.readouterr().out


def _postgres_bin():
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    return Path(found[-1]).parent if found else None


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def postgres():
    """A PostgreSQL server on loopback in a temporary folder; yields its SQLAlchemy URL."""
    bindir = _postgres_bin()
    if bindir is None:
        pytest.skip("PostgreSQL binaries absent (/usr/lib/postgresql/*/bin; apt-get install "
                    "postgresql)")
    pytest.importorskip("psycopg")
    root = tempfile.mkdtemp(prefix="jaxgrasp-pg-")
    os.chmod(root, 0o777)
    # postgres refuses to run as root: run it as 'nobody' then.
    as_user = ["runuser", "-u", "nobody", "--"] if os.geteuid() == 0 else []
    user = "nobody" if as_user else os.environ.get("USER", "postgres")
    data, port = f"{root}/data", _free_port()
    run = lambda *cmd: subprocess.run(as_user + list(cmd), check=True, capture_output=True,
                                      timeout=120)
    try:
        run(str(bindir / "initdb"), "-D", data, "-A", "trust", "-U", user)
        run(str(bindir / "pg_ctl"), "-D", data, "-l", f"{root}/log", "-w", "-o",
            f"-p {port} -k {root} -c listen_addresses=127.0.0.1", "start")
        yield f"postgresql+psycopg://{user}@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run(as_user + [str(bindir / "pg_ctl"), "-D", data, "-m", "immediate", "stop"],
                       capture_output=True, timeout=60)
        shutil.rmtree(root, ignore_errors=True)


# A worker that waits, just before it opens the storage, until the test lets all start at once.
_WORKER = """
import os, sys, time
from pathlib import Path
from jaxgrasp import cli
from planner.bench import tune

go, opened = Path(sys.argv[1]), tune.open_study

def open_together(*args, **kwargs):
    (go.parent / f"ready-{os.getpid()}").touch()
    while not go.exists():
        time.sleep(0.001)
    return opened(*args, **kwargs)

tune.open_study = open_together
sys.exit(cli.main(sys.argv[2:]))
"""


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_two_workers_started_together_on_a_fresh_storage(outcome_folder, tmp_path, request,
                                                         backend):
    storage = (f"sqlite:///{tmp_path / 'study.db'}" if backend == "sqlite"
               else request.getfixturevalue("postgres"))
    env = dict(os.environ, JAX_PLATFORMS="cpu",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    go = tmp_path / "go"
    # Task-NBV's weights are looked up: no planner compile in the workers.
    cmd = [sys.executable, "-c", _WORKER, str(go), "tune", str(outcome_folder), "--storage",
           storage, "--study", "shared", "--params", "task_w_unknown", "--trials", "6",
           "--batch", "1"]
    workers = [subprocess.Popen(cmd + ["--out", str(tmp_path / f"w{i}")], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
               for i in range(2)]
    deadline = time.monotonic() + 300
    while len(list(tmp_path.glob("ready-*"))) < 2 and time.monotonic() < deadline:
        assert all(w.poll() is None for w in workers), workers[0].communicate()[1][-2000:]
        time.sleep(0.01)
    go.touch()
    outs = [w.communicate(timeout=600) for w in workers]
    for w, (out, err) in zip(workers, outs):
        assert w.returncode == 0, err[-2000:]
    told = [int(re.search(r"\((\d+) told now\)", out).group(1)) for out, _ in outs]
    study = optuna.load_study(study_name="shared", storage=storage)
    trials = tune.completed(study)
    assert len(trials) >= 6 and sum(told) == len(trials) == len(study.get_trials())
    numbers = [t.number for t in study.get_trials()]
    assert len(set(numbers)) == len(numbers)
