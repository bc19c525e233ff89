"""ci_tiny: the tiny model (`tiny_config`) for 30 steps, for tests and CI.

    jaxgrasp train --config configs/ci_tiny.py --workdir runs/ci_tiny
"""

from common import arch_of, data_config, experiment, train_config

from jaxgrasp.models import tiny_config
from train.augment import AugmentConfig


def get_config(arg: str | None = None):
    return experiment(
        tiny_config(), arch_of(arg),
        train_config(steps=30, grasps_per_pair=8, lr=3e-3, eval_every=30, checkpoint_every=10,
                     log_every=5),
        data_config(cloud_points=256),
        augment=AugmentConfig(),
    )
