"""ci_tiny: the tiny model, a few steps; for tests and CI, seconds on one CPU core.

    jaxgrasp train --config configs/ci_tiny.py --workdir runs/ci_tiny
"""

from jaxgrasp.models import tiny_config
from train.augment import AugmentConfig
from train.config import DataConfig, ExperimentConfig, TrainConfig


def get_config() -> ExperimentConfig:
    return ExperimentConfig(
        model=tiny_config(),
        train=TrainConfig(
            model="v2", steps=30, pairs_per_batch=4, grasps_per_pair=8, lr=3e-3, schedule="v1",
            eval_every=30, checkpoint_every=10, log_every=5,
        ),
        data=DataConfig(root="data/world", split="i", fold=0, cloud_points=256),
        augment=AugmentConfig(),
    )
