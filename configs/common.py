"""The base of the configs: what `small` and `paper` share, and their variants by argument.

`configs/<name>.py:<arg>` passes `<arg>` to `get_config`; the variants here are the architectures:
'v2' (the default, GCNGrasp-v2) and 'v1' (the GCNGrasp-v1 baseline). The model sizes are the
presets of `jaxgrasp.models` (`paper_config`, `small_config`, `tiny_config`); a config file picks
one and sets the train, data and augment sections around it.
"""

from jaxgrasp.models import ModelConfig
from jaxgrasp.models.config import ARCHS
from train.augment import AugmentConfig
from train.config import DataConfig, ExperimentConfig, TrainConfig


def arch_of(arg: str | None) -> str:
    """The architecture a config argument names (None: 'v2')."""
    if arg is None:
        return "v2"
    if arg not in ARCHS:
        raise ValueError(f"config argument {arg!r}: expected one of {ARCHS}")
    return arg


def train_config(**changes) -> TrainConfig:
    """GCNGrasp-v1's optimisation (Adam 1e-3, x0.7 every 2e4 grasp samples, floor 1e-5), 4 pairs
    a step."""
    return TrainConfig(**{"pairs_per_batch": 4, "lr": 1e-3, "schedule": "v1", **changes})


def data_config(**changes) -> DataConfig:
    """The world of `jaxgrasp make-dataset` in data/world, instance split, fold 0."""
    return DataConfig(**{"root": "data/world", "split": "i", "fold": 0, **changes})


def experiment(model: ModelConfig, arch: str, train: TrainConfig, data: DataConfig,
               augment: AugmentConfig) -> ExperimentConfig:
    """The experiment of a preset's model sizes (`jaxgrasp.models`, the one source of them) built
    as architecture `arch`."""
    return ExperimentConfig(model=model.replace(arch=arch), train=train, data=data, augment=augment)
