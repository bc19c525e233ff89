"""Experiment configuration: frozen dataclasses, loaded from `configs/<name>.py`, overridable.

An experiment is `ExperimentConfig(model, train, data, augment)`. Configs are Python files with a
`get_config(arg=None) -> ExperimentConfig`, as in big_vision: `configs/small.py:v1` passes 'v1'
as `arg` (a variant of the file's config). A config file is code, run as it is loaded: use only
config files from a trusted source. `--set train.steps=100 --set model.num_points=512`
overrides nested fields (values parsed as Python literals, checked against the field's type); an
unknown key is an error that names it. Every section checks its ranges when it is built (also after
an override) with the one range rule, `jaxgrasp.validation.check_range`, naming the field.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
import inspect
import json
import sys
import traceback
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from jaxgrasp.models import ModelConfig
from jaxgrasp.models.config import MAX_POINTS
from jaxgrasp.models.loading import model_section
from jaxgrasp.validation import check_range
from train.augment import AugmentConfig

SCHEDULES = ("v1", "cosine")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimisation and loop settings (the `train` section).

    Attributes:
      steps: optimizer steps.
      pairs_per_batch: Bt, object-task pairs per step (one encoder pass each for v2).
      grasps_per_pair: B, grasp slots per pair; a pair with more grasps gets a random subset each
        step, one with fewer is padded (grasp_mask).
      lr: peak learning rate of Adam.
      schedule: 'v1' (lr x lr_decay every lr_decay_samples grasp samples, floor lr_floor) or
        'cosine' (warmup_steps linear warmup, then cosine to lr_floor).
      clip_norm: global gradient-norm clip.
      omega: weight of the affordance loss (v2 only).
      balance_classes: class-balanced pair sampling (each object class equally likely).
      seed: everything random (init, data order, augmentation, dropout) derives from it.
      eval_every: steps between validation mAP evaluations (and best-checkpoint updates).
      checkpoint_every: steps between latest-checkpoint saves.
      log_every: steps between JSONL metric records.
      val_pairs: at most this many validation pairs are scored at each evaluation (0 = all).
    """

    SECTION: typing.ClassVar[str] = "train"
    steps: int = 1000
    pairs_per_batch: int = 4
    grasps_per_pair: int = 25
    lr: float = 1e-3
    schedule: str = "v1"
    lr_decay: float = 0.7
    lr_decay_samples: int = 20000
    lr_floor: float = 1e-5
    warmup_steps: int = 0
    clip_norm: float = 1.0
    omega: float = 0.1
    balance_classes: bool = True
    seed: int = 0
    eval_every: int = 200
    checkpoint_every: int = 100
    log_every: int = 10
    val_pairs: int = 0

    def __post_init__(self):
        for name in ("steps", "pairs_per_batch", "grasps_per_pair", "lr_decay_samples",
                     "eval_every", "checkpoint_every", "log_every"):
            check_range(f"train.{name}", getattr(self, name), 1, integer=True)
        for name in ("warmup_steps", "seed", "val_pairs"):
            check_range(f"train.{name}", getattr(self, name), 0, integer=True)
        check_range("train.lr", self.lr, 0.0, low_open=True)
        check_range("train.clip_norm", self.clip_norm, 0.0, low_open=True)
        check_range("train.lr_floor", self.lr_floor, 0.0, self.lr)
        check_range("train.lr_decay", self.lr_decay, 0.0, 1.0, low_open=True)
        check_range("train.omega", self.omega, 0.0)
        if self.schedule not in SCHEDULES:
            raise ValueError(f"train.schedule: expected one of {SCHEDULES}, got {self.schedule!r}")


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Where the TaskGrasp-format data lives and which split trains.

    Attributes:
      root: data folder (the one holding `taskgrasp/` and `knowledge_graph/`).
      split: 'i', 'o' or 't'; fold: 0..3.
      cloud_points: points stored per object on device (at most
        `jaxgrasp.models.config.MAX_POINTS`); each step draws `model.num_points` of them.
      synthetic_negatives: train on task1 False/Weak False pairs as all-negative pairs.
      partial_views: rendered partial views per training object
        (`train.partial_views.training_views`); 0 trains on complete shapes only.
      partial_prob: probability that a training sample uses one of its object's partial views.
    """

    SECTION: typing.ClassVar[str] = "data"
    root: str = "data/world"
    split: str = "i"
    fold: int = 0
    cloud_points: int = 2048
    synthetic_negatives: bool = True
    partial_views: int = 0
    partial_prob: float = 0.5

    def __post_init__(self):
        if self.split not in ("i", "o", "t"):
            raise ValueError(f"data.split: expected 'i', 'o' or 't', got {self.split!r}")
        check_range("data.fold", self.fold, 0, 3, integer=True)
        check_range("data.cloud_points", self.cloud_points, 1, MAX_POINTS, integer=True)
        check_range("data.partial_views", self.partial_views, 0, integer=True)
        check_range("data.partial_prob", self.partial_prob, 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """model: the architecture (`model.arch`, v1 / v2) and its sizes; the rest as above."""

    model: ModelConfig
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    data: DataConfig = dataclasses.field(default_factory=DataConfig)
    augment: AugmentConfig = dataclasses.field(default_factory=AugmentConfig)

    def to_dict(self) -> dict:
        return {
            "model": self.model.to_dict(),
            "train": dataclasses.asdict(self.train),
            "data": dataclasses.asdict(self.data),
            "augment": dataclasses.asdict(self.augment),
        }

    @classmethod
    def from_dict(cls, d: dict) -> ExperimentConfig:
        """Inverse of `to_dict`; reads configs written before `model.arch` (`train.model`) too.

        Raises:
          ValueError: an unknown section or key, a section that is not an object, or a value of
            the wrong type or out of range, naming it.
        """
        known = {"model", "train", "data", "augment"}
        if not isinstance(d, dict):
            raise ValueError(f"config: expected an object with sections {sorted(known)}, "
                             f"got {d!r:.100}")
        if unknown := set(d) - known:
            raise ValueError(f"unknown config section(s) {sorted(unknown)}; "
                             f"expected {sorted(known)}")
        sections = {name: d.get(name, {}) for name in ("train", "data", "augment")}
        for name, section in sections.items():
            if not isinstance(section, dict):
                raise ValueError(f"{name}: expected an object, got {section!r:.100}")
        train = {k: v for k, v in sections["train"].items() if k != "model"}
        return cls(
            model=ModelConfig.from_dict(model_section(d)),
            train=_from_dict(TrainConfig, train, "train"),
            data=_from_dict(DataConfig, sections["data"], "data"),
            augment=_from_dict(AugmentConfig, sections["augment"], "augment"),
        )

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


def _from_dict(cls, d: dict, prefix: str):
    names = {f.name: f for f in dataclasses.fields(cls)}
    if unknown := set(d) - set(names):
        raise ValueError(f"unknown config key(s) {[f'{prefix}.{k}' for k in sorted(unknown)]}")
    hints = typing.get_type_hints(cls)
    return cls(**{k: _coerce(f"{prefix}.{k}", v, hints[k]) for k, v in d.items()})


def load_config(spec: str | Path, expected: type = ExperimentConfig):
    """`get_config(arg)` of a config file: 'configs/small.py' (arg None) or 'configs/small.py:v1'.
    It must return an `expected` (the proposal network's trainer expects its own experiment).

    The file is Python and runs with the rights of the caller: load only config files from a
    trusted source. Its folder is importable while it runs (so configs share `common.py`), after
    the installed modules, so that a file there named like one (`json.py`) does not replace it.

    Raises:
      FileNotFoundError: no such file; ValueError: the file does not run (naming the file and line),
      has no get_config(), or builds an invalid config (naming the field).
    """
    path_s, _, arg = str(spec).partition(":")
    path = Path(path_s)
    if not path.is_file():
        raise FileNotFoundError(f"config file {path} does not exist")
    try:
        config = _call_get_config(_run_config_file(path), path, arg or None)
    except SyntaxError as err:
        raise ValueError(f"config file {path}:{err.lineno}: syntax error: {err.msg}") from None
    except ValueError:
        raise  # a field out of range, named by the section that checks it
    except Exception as err:  # noqa: BLE001 - any failure of the file's code is the file's
        line = next((f.lineno for f in reversed(traceback.extract_tb(err.__traceback__))
                     if Path(f.filename) == path.resolve()), "?")
        raise ValueError(f"config file {path}:{line}: {type(err).__name__}: {err}") from None
    if not isinstance(config, expected):
        raise ValueError(f"config file {path}: get_config() returned {type(config).__name__}, "
                         f"expected {'an' if expected.__name__[0] in 'AEIOU' else 'a'} "
                         f"{expected.__name__}")
    return config


def _call_get_config(module: types.ModuleType, path: Path, arg: str | None):
    if not hasattr(module, "get_config"):
        raise ValueError(f"config file {path} has no get_config()")
    if not inspect.signature(module.get_config).parameters:  # a file without variants
        if arg is not None:
            raise ValueError(f"config file {path}: get_config() takes no argument, got {arg!r}")
        return module.get_config()
    return module.get_config(arg)


def _run_config_file(path: Path) -> types.ModuleType:
    """Runs the config file as a module, its folder last on sys.path while it runs (after the
    installed modules, so that a `json.py` beside it does not replace the standard one)."""
    folder = str(path.resolve().parent)
    spec = importlib.util.spec_from_file_location(f"_jaxgrasp_config_{path.stem}", path.resolve())
    module = importlib.util.module_from_spec(spec)
    sys.path.append(folder)
    try:
        spec.loader.exec_module(module)
    finally:
        # the last copy is ours; an earlier one (the folder was on the path already) stays
        del sys.path[len(sys.path) - 1 - sys.path[::-1].index(folder)]
    return module


def apply_overrides(cfg, overrides: Sequence[str]):
    """Returns `cfg` with each 'a.b.c=value' in `overrides` applied to the nested dataclasses.

    Raises:
      ValueError: malformed override, unknown key (named), or a value of the wrong type.
    """
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"override {item!r}: expected key=value, e.g. train.steps=100")
        cfg = _set(cfg, key.strip().split("."), raw.strip(), key.strip())
    return cfg


def _set(node, path: list[str], raw: str, full_key: str):
    if not dataclasses.is_dataclass(node):
        raise ValueError(f"unknown config key {full_key!r}: {type(node).__name__} has no fields")
    fields = {f.name: f for f in dataclasses.fields(node)}
    name = path[0]
    if name not in fields:
        raise ValueError(f"unknown config key {full_key!r} (valid here: {sorted(fields)})")
    if len(path) > 1:
        return dataclasses.replace(
            node, **{name: _set(getattr(node, name), path[1:], raw, full_key)})
    hint = typing.get_type_hints(type(node))[name]
    return dataclasses.replace(node, **{name: _coerce(full_key, _parse(raw), hint)})


def _parse(raw: str):
    try:
        return ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        if raw in ("true", "false"):
            return raw == "true"
        return raw


def _coerce(key: str, value, hint):
    """Checks `value` against the field type `hint`; ints pass for floats, lists for tuples."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        hint = next(a for a in args if a is not type(None))
        origin = typing.get_origin(hint)
    if hint is Any:
        return value
    if origin is tuple or hint is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"config key {key!r}: expected a tuple, got {value!r}")
        return tuple(value)
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        try:
            return float(value)
        except OverflowError:
            raise ValueError(f"config key {key!r}: expected a float, got an integer too large "
                             "for one") from None
    if (isinstance(hint, type) and not isinstance(value, hint)
            or (hint is int and isinstance(value, bool))):
        raise ValueError(f"config key {key!r}: expected {hint.__name__}, got {value!r}")
    return value
