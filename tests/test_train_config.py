"""Config loading and `--set` overrides: every bad setting, config file and config argument is
named (the file and its line)."""

import dataclasses
import sys
from pathlib import Path

import pytest
from fakes import tiny_config

from jaxgrasp import cli
from train.augment import AugmentConfig
from train.config import DataConfig, ExperimentConfig, TrainConfig, apply_overrides, load_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_overrides_nested_and_typed():
    cfg = load_config("configs/ci_tiny.py")
    new = apply_overrides(cfg, ["train.steps=7", "train.lr=1", "augment.rotate_axes=[2]",
                                "data.root=/tmp/x",
                                "model.arch=v1", "augment.enabled=false", "model.contact_k=2"])
    assert new.train.steps == 7 and new.train.lr == 1.0 and isinstance(new.train.lr, float)
    assert new.augment.rotate_axes == (2,) and new.data.root == "/tmp/x" and new.model.arch == "v1"
    assert new.augment.enabled is False and new.model.contact_k == 2
    assert cfg.train.steps != 7  # frozen, untouched


@pytest.mark.parametrize("item, words", [
    ("train.stepz=3", "train.stepz"),
    ("nope.steps=3", "nope.steps"),
    ("train.steps.x=3", "train.steps.x"),
    ("train.steps=abc", "train.steps"),
    ("train.steps", "key=value"),
])
def test_bad_overrides_name_themselves(item, words):
    with pytest.raises(ValueError, match=words.replace(".", r"\.")):
        apply_overrides(load_config("configs/ci_tiny.py"), [item])


def test_round_trip_json():
    for name in ("ci_tiny", "small", "paper"):
        cfg = load_config(f"configs/{name}.py")
        again = ExperimentConfig.from_dict(cfg.to_dict())
        assert again.to_dict() == cfg.to_dict()
        assert dataclasses.asdict(again.train) == dataclasses.asdict(cfg.train)
    d = load_config("configs/ci_tiny.py").to_dict()
    d["train"]["bogus"] = 1
    with pytest.raises(ValueError, match="train.bogus"):
        ExperimentConfig.from_dict(d)


@pytest.mark.parametrize("section, changes, message", [
    (TrainConfig, dict(steps=True), "train.steps: expected an integer >= 1, got True"),
    (TrainConfig, dict(steps=2.5), "train.steps: expected an integer >= 1, got 2.5"),
    (TrainConfig, dict(lr=float("inf")), "train.lr: expected a number > 0, got inf"),
    (TrainConfig, dict(lr_floor=0.01), "train.lr_floor: expected a number in [0, 0.001], got 0.01"),
    (TrainConfig, dict(lr_decay=0.0), "train.lr_decay: expected a number in (0, 1], got 0"),
    (DataConfig, dict(fold=1.0), "data.fold: expected an integer in [0, 3], got 1.0"),
    (DataConfig, dict(cloud_points=2**19 + 1),
     "data.cloud_points: expected an integer in [1, 524288], got 524289"),
    (AugmentConfig, dict(rotate_axes=(2.0,)),
     "augment.rotate_axes: expected an integer in [0, 2], got 2.0"),
    (AugmentConfig, dict(rotate_axes=2),
     "augment.rotate_axes: expected a tuple of axes among 0, 1, 2, got 2"),
    (AugmentConfig, dict(warp_segments=True),
     "augment.warp_segments: expected an integer >= 1, got True"),
    (AugmentConfig, dict(scale_hi=0.5), "augment.scale_hi: expected a number >= 0.8, got 0.5"),
])
def test_sections_refuse_wrong_types_and_ranges_naming_the_field(section, changes, message):
    with pytest.raises(ValueError) as err:
        section(**changes)
    assert str(err.value) == message


def test_a_config_folder_does_not_shadow_installed_modules(tmp_path, monkeypatch):
    """A file beside the config named like an installed module is not what `import` finds; the
    config's own modules (`common.py`, here `helpers.py`) still import, and sys.path is restored."""
    monkeypatch.delitem(sys.modules, "colorsys", raising=False)  # so that its import looks again
    for name in ("colorsys", "json"):
        (tmp_path / f"{name}.py").write_text("raise RuntimeError('shadowed')\n")
    (tmp_path / "helpers.py").write_text("STEPS = 3\n")
    (tmp_path / "exp.py").write_text(
        "import colorsys, json\nfrom helpers import STEPS\nfrom train.config import load_config\n"
        f"def get_config():\n    return load_config({str(CONFIGS / 'ci_tiny.py')!r})\n")
    path_before = list(sys.path)
    assert load_config(tmp_path / "exp.py") == load_config(CONFIGS / "ci_tiny.py")
    assert sys.path == path_before


@pytest.mark.parametrize("item, message", [
    ("model.num_points=1000000000000",
     "model.num_points: expected an integer in [1, 524288], got 1000000000000"),
    ("model.head_mlp=[-4]", "model.head_mlp[0]: expected an integer in [1, 16384], got -4"),
    ("model.gcn_layers=[16, -1]", "model.gcn_layers[1]: expected an integer in [1, 16384], got -1"),
    ("train.lr=1" + "0" * 400,
     "config key 'train.lr': expected a float, got an integer too large for one"),
])
def test_overrides_out_of_range_name_the_field(item, message):
    with pytest.raises(ValueError) as err:
        apply_overrides(load_config(CONFIGS / "ci_tiny.py"), [item])
    assert str(err.value) == message


@pytest.mark.parametrize("section", ["train", "data", "augment", "model"])
def test_a_section_that_is_not_an_object_is_named(section):
    d = load_config(CONFIGS / "ci_tiny.py").to_dict()
    d[section] = [1, 2]
    with pytest.raises(ValueError, match=f"^{section}: expected an object"):
        ExperimentConfig.from_dict(d)


@pytest.mark.parametrize("item", [
    "train.pairs_per_batch=0", "train.grasps_per_pair=0", "train.log_every=0",
    "train.eval_every=0", "train.checkpoint_every=0", "train.steps=0", "train.steps=-5",
    "train.schedule='linear'", "train.lr=0", "train.lr=-1e-3", "train.lr_decay=1.5",
    "train.seed=-1", "train.omega=-1", "data.split='x'", "data.fold=4", "data.cloud_points=0",
    "augment.jitter_clip=1", "augment.jitter_clip=2.5", "augment.scale_lo=0",
    "augment.scale_lo=-1", "augment.scale_hi=0.5", "augment.max_dropout=1",
    "augment.rotate_axes=[3]", "model.arch='v3'", "model.num_points=0",
    "model.num_points=2000000000", "model.dense_points=0", "model.contact_k=0",
    "model.embedding_dim=-1", "model.gcn_dropout=1.0", "model.score_chunk=0",
    "data.cloud_points=1000000000", "train.lr_floor=1.0", "augment.warp=0.5",
    "augment.translate=1.0",
])
def test_out_of_range_settings_name_the_field(item):
    key = item.split("=")[0]
    with pytest.raises(ValueError, match=key.replace(".", r"\.") + ": expected"):
        apply_overrides(tiny_config(), [item])


@pytest.mark.parametrize("section, name", [("train", "lr"), ("train", "omega"),
                                           ("augment", "scale_lo")])
def test_nan_settings_name_the_field(section, name):
    cfg = tiny_config()
    with pytest.raises(ValueError, match=f"{section}.{name}: expected"):
        dataclasses.replace(getattr(cfg, section), **{name: float("nan")})


def test_a_config_file_with_a_syntax_error_is_one_line_naming_it(tmp_path, capsys):
    bad = tmp_path / "bad.py"
    bad.write_text("def get_config(arg=None):\n    return (\n")
    assert cli.main(["train", "--config", str(bad)]) == 1
    err = capsys.readouterr().err.strip()
    assert f"{bad}:" in err and "syntax error" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("source, argument, message", [
    # A file that fails when run: its line.
    ("X = 1\n\ndef get_config(arg=None):\n    return undefined_name\n", "",
     "config file {file}:4: NameError"),
    # A file without variants takes no argument.
    ("def get_config():\n    return None\n", ":v1", "takes no argument, got 'v1'"),
])
def test_a_config_file_that_fails_names_its_line_or_its_argument(tmp_path, source, argument,
                                                                 message):
    file = tmp_path / "exp.py"
    file.write_text(source)
    with pytest.raises(ValueError, match=message.format(file=file)):
        load_config(f"{file}{argument}")


def test_a_config_argument_picks_a_variant_and_a_bad_one_is_named():
    assert load_config(f"{CONFIGS / 'small.py'}:v1").model.arch == "v1"
    assert load_config(CONFIGS / "small.py").model.arch == "v2"
    with pytest.raises(ValueError, match="config argument 'v3'"):
        load_config(f"{CONFIGS / 'small.py'}:v3")
