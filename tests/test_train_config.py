"""Config loading and `--set` overrides."""

import dataclasses
import sys
from pathlib import Path

import pytest

from train.augment import AugmentConfig
from train.config import DataConfig, ExperimentConfig, TrainConfig, apply_overrides, load_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_overrides_nested_and_typed():
    cfg = load_config("configs/ci_tiny.py")
    new = apply_overrides(cfg, ["train.steps=7", "train.lr=1", "augment.rotate_axes=[2]", "data.root=/tmp/x",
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
    (DataConfig, dict(cloud_points=2**19 + 1), "data.cloud_points: expected an integer in [1, 524288], got 524289"),
    (AugmentConfig, dict(rotate_axes=(2.0,)), "augment.rotate_axes: expected an integer in [0, 2], got 2.0"),
    (AugmentConfig, dict(rotate_axes=2), "augment.rotate_axes: expected a tuple of axes among 0, 1, 2, got 2"),
    (AugmentConfig, dict(warp_segments=True), "augment.warp_segments: expected an integer >= 1, got True"),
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
    ("model.num_points=1000000000000", "model.num_points: expected an integer in [1, 524288], got 1000000000000"),
    ("model.head_mlp=[-4]", "model.head_mlp[0]: expected an integer in [1, 16384], got -4"),
    ("model.gcn_layers=[16, -1]", "model.gcn_layers[1]: expected an integer in [1, 16384], got -1"),
    ("train.lr=1" + "0" * 400, "config key 'train.lr': expected a float, got an integer too large for one"),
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
