"""Config loading and `--set` overrides."""

import dataclasses

import pytest

from train.config import ExperimentConfig, apply_overrides, load_config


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
