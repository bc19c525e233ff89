"""Bad input, faults and misuse of the train layer.

Every failure names the argument or file, and nothing on disk is lost. The runs share the tiny
config of the other training tests, so the train step compiles once per process.
"""

import dataclasses
import io
import json
import os
import shutil
import subprocess
import sys
import types
from pathlib import Path

import jax
import numpy as np
import pytest
from fakes import FakeTaskGrasp, tiny_config

from jaxgrasp import cli
from jaxgrasp.models import CheckpointMismatchError, load_model
from train import checkpoint, loop
from train.checkpoint import (
    CHECKPOINTS,
    ConfigChangedError,
    CorruptCheckpointError,
    WorkdirLockedError,
    check_export_target,
    export_model,
)
from train.config import apply_overrides, load_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.fixture
def run(tiny_run):
    """The shared tiny run (tests/conftest.py): stopped at step 20, step 10 kept beside; read-only."""
    return tiny_run


@pytest.fixture
def workdir(tiny_workdir):
    """A private copy of the run's workdir."""
    return tiny_workdir


def _train(run, workdir, cfg=None, **kw):
    data, graph, base, _, _ = run
    return loop.train(cfg or base, workdir, data=data, graph=graph, progress=False, **kw)


# ---------------------------------------------------------------- 2: --export


def test_export_refuses_a_folder_that_is_not_a_model_folder(run, tmp_path):
    target = tmp_path / "mine"
    target.mkdir()
    (target / "notes.txt").write_text("keep me")
    with pytest.raises(ValueError, match="not a model folder"):
        export_model(run[3], target)
    with pytest.raises(ValueError, match="is a file"):
        check_export_target(target / "notes.txt")
    assert (target / "notes.txt").read_text() == "keep me"


def test_export_replaces_a_model_folder_and_a_failed_export_keeps_the_old_one(run, tmp_path, monkeypatch):
    out = export_model(run[3], tmp_path / "model")
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def broken_save(self, *args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(checkpoint.ocp.StandardCheckpointer, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        export_model(run[3], out)
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    monkeypatch.undo()
    export_model(run[3], out)  # a model folder is replaced
    assert load_model(out)[2] == run[2].model
    assert [p.name for p in tmp_path.iterdir()] == ["model"]  # nothing left beside it


# ---------------------------------------------------------------- 4: resume with another config


def test_resuming_with_the_other_architecture_fails_and_leaves_config_json(run, workdir):
    recorded = (workdir / "config.json").read_bytes()
    with pytest.raises(CheckpointMismatchError, match="model.arch: checkpoint 'v2' vs config 'v1'"):
        _train(run, workdir, apply_overrides(run[2], ["model.arch=v1"]))
    assert (workdir / "config.json").read_bytes() == recorded
    assert load_model(workdir)[2] == run[2].model  # still loadable


def test_a_changed_train_section_is_refused_unless_allowed(run, workdir):
    recorded = (workdir / "config.json").read_bytes()
    other = apply_overrides(run[2], ["train.lr=0.5", "augment.translate=0.05"])
    with pytest.raises(ConfigChangedError, match=r"train\.lr: checkpoint 0.003 vs config 0.5(.|\n)*--allow-config-change"):
        _train(run, workdir, other)
    assert (workdir / "config.json").read_bytes() == recorded
    only_augment = apply_overrides(run[2], ["augment.translate=0.05"])
    result = _train(run, workdir, only_augment, stop_after=20, allow_config_change=True)  # no new steps
    assert result["step"] == 20
    assert json.loads((workdir / "config.json").read_text())["augment"]["translate"] == 0.05


def test_a_config_json_written_before_model_arch_is_read(run, workdir):
    d = json.loads((workdir / "config.json").read_text())
    d["train"]["model"] = d["model"].pop("arch")
    (workdir / "config.json").write_text(json.dumps(d))
    assert checkpoint.read_config(workdir) == run[2]
    assert load_model(workdir)[2].arch == "v2"


# ---------------------------------------------------------------- 5: corrupt checkpoints


def _truncate(paths):
    for p in paths:
        with open(p, "r+b") as f:
            f.truncate(max(p.stat().st_size // 2, 1))


@pytest.mark.usefixtures("failed_restores")
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize("damage", ["data", "metadata"])
def test_a_corrupt_latest_checkpoint_falls_back_to_the_newest_intact_one(run, workdir, damage):
    step20 = workdir / CHECKPOINTS / "20" / "default"
    if damage == "data":
        files = [p for p in step20.rglob("*") if p.is_file() and p.parent.name == "d"]
    else:
        files = [step20 / "_METADATA"]
    assert files
    _truncate(files)
    with pytest.warns(UserWarning, match="checkpoint step 20 is unreadable.*resuming from step 10"):
        resumed = _train(run, workdir, stop_after=20)
    assert (workdir / "corrupt_checkpoints" / "20").is_dir()  # set aside, not deleted
    for a, b in zip(jax.tree.leaves(resumed["state"]), jax.tree.leaves(run[4]["state"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # and the resume is still exact


def test_a_truncated_metadata_without_an_intact_step_is_not_called_a_config_mismatch(run, workdir):
    shutil.rmtree(workdir / CHECKPOINTS / "10")
    _truncate([workdir / CHECKPOINTS / "20" / "default" / "_METADATA"])
    with pytest.raises(CorruptCheckpointError, match="20 is unreadable") as err:
        _train(run, workdir)
    assert not isinstance(err.value, CheckpointMismatchError)


# ---------------------------------------------------------------- 6: NaN data, strict JSON


def test_nan_in_a_validation_cloud_is_named_before_training(run, tmp_path):
    data = FakeTaskGrasp()
    _, val, _ = data.split("i", 0)
    bad = val[0].obj
    data._clouds[bad][5, 1] = np.nan
    with pytest.raises(ValueError, match=f"validation: the cloud of object.*{bad}"):
        loop.train(run[2], tmp_path, data=data, graph=run[1], progress=False)
    assert not (tmp_path / CHECKPOINTS).exists()


def test_metrics_records_are_strict_json():
    fake_run = types.SimpleNamespace(log=io.StringIO())
    loop.write_record(fake_run, {"step": 3, "event": "val", "E_peak": float("nan"), "mAP": np.float32(0.5)})
    rec = json.loads(fake_run.log.getvalue(), parse_constant=lambda c: pytest.fail(f"bare {c}"))
    assert rec == {"step": 3, "event": "val", "E_peak": None, "mAP": 0.5}


# ---------------------------------------------------------------- 8: settings


@pytest.mark.parametrize("item", [
    "train.pairs_per_batch=0", "train.grasps_per_pair=0", "train.log_every=0", "train.eval_every=0",
    "train.checkpoint_every=0", "train.steps=0", "train.steps=-5", "train.schedule='linear'",
    "train.lr=0", "train.lr=-1e-3", "train.lr_decay=1.5", "train.seed=-1", "train.omega=-1",
    "data.split='x'", "data.fold=4", "data.cloud_points=0",
    "augment.jitter_clip=1", "augment.jitter_clip=2.5", "augment.scale_lo=0", "augment.scale_lo=-1",
    "augment.scale_hi=0.5", "augment.max_dropout=1", "augment.rotate_axes=[3]",
    "model.arch='v3'", "model.num_points=0", "model.num_points=2000000000", "model.dense_points=0",
    "model.contact_k=0", "model.embedding_dim=-1", "model.gcn_dropout=1.0", "model.score_chunk=0",
    "data.cloud_points=1000000000", "train.lr_floor=1.0", "augment.warp=0.5", "augment.translate=1.0",
])
def test_out_of_range_settings_name_the_field(item):
    key = item.split("=")[0]
    with pytest.raises(ValueError, match=key.replace(".", r"\.") + ": expected"):
        apply_overrides(tiny_config(), [item])


@pytest.mark.parametrize("section, name", [("train", "lr"), ("train", "omega"), ("augment", "scale_lo")])
def test_nan_settings_name_the_field(section, name):
    cfg = tiny_config()
    with pytest.raises(ValueError, match=f"{section}.{name}: expected"):
        dataclasses.replace(getattr(cfg, section), **{name: float("nan")})


# ---------------------------------------------------------------- 11: lock, metrics on resume


def test_a_workdir_in_use_is_refused(run, workdir):
    (workdir / "lock").write_text(f"{os.getppid()}\n")  # a live process
    log = (workdir / "metrics.jsonl").read_bytes()
    with pytest.raises(WorkdirLockedError, match=f"in use by process {os.getppid()}"):
        _train(run, workdir)
    assert (workdir / "metrics.jsonl").read_bytes() == log
    assert (workdir / "lock").read_text().strip() == str(os.getppid())


def test_a_stale_lock_is_taken_over_and_released(run, workdir):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (workdir / "lock").write_text(f"{dead.pid}\n")
    with pytest.warns(UserWarning, match=f"stale lock of process {dead.pid}"):
        _train(run, workdir, stop_after=20)
    assert not (workdir / "lock").exists()


def test_resume_cuts_metrics_back_to_the_restored_step(run, workdir):
    path = workdir / "metrics.jsonl"
    logged = path.read_text()
    with path.open("a") as f:  # a run killed after step 20's checkpoint had logged further
        f.write(json.dumps({"step": 30, "loss": 0.1}) + "\n" + '{"step": 40, "lo')
    _train(run, workdir, stop_after=20)
    assert path.read_text() == logged
    assert all(json.loads(line)["step"] <= 20 for line in logged.splitlines())


# ---------------------------------------------------------------- 13: CLI


def test_a_config_file_with_a_syntax_error_is_one_line_naming_it(tmp_path, capsys):
    bad = tmp_path / "bad.py"
    bad.write_text("def get_config(arg=None):\n    return (\n")
    assert cli.main(["train", "--config", str(bad)]) == 1
    err = capsys.readouterr().err.strip()
    assert f"{bad}:" in err and "syntax error" in err and len(err.splitlines()) == 1


def test_a_config_file_that_fails_when_run_names_its_line(tmp_path):
    bad = tmp_path / "typo.py"
    bad.write_text("X = 1\n\ndef get_config(arg=None):\n    return undefined_name\n")
    with pytest.raises(ValueError, match=f"config file {bad}:4: NameError"):
        load_config(bad)
    plain = tmp_path / "plain.py"  # a file without variants takes no argument
    plain.write_text("def get_config():\n    return None\n")
    with pytest.raises(ValueError, match="takes no argument, got 'v1'"):
        load_config(f"{plain}:v1")


def test_a_config_argument_picks_a_variant_and_a_bad_one_is_named():
    assert load_config(f"{CONFIGS / 'small.py'}:v1").model.arch == "v1"
    assert load_config(CONFIGS / "small.py").model.arch == "v2"
    with pytest.raises(ValueError, match="config argument 'v3'"):
        load_config(f"{CONFIGS / 'small.py'}:v3")


@pytest.mark.parametrize("content", ["{not json", '{"a": 1}', "[1, 2]"])
def test_evaluate_merge_of_a_wrong_json_names_the_file(tmp_path, capsys, content):
    path = tmp_path / "results.json"
    path.write_text(content)
    assert cli.main(["evaluate", "--merge", str(path)]) == 1
    err = capsys.readouterr().err.strip()
    assert f"--merge {path}" in err and len(err.splitlines()) == 1


def test_a_negative_seed_names_the_argument(capsys):
    assert cli.main(["evaluate", "--seed", "-1", "--merge", "x.json"]) == 1
    assert "--seed: expected an integer >= 0, got -1" in capsys.readouterr().err
