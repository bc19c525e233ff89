"""small: the shipped model; 1024 points, single-scale SA; trains on 2 CPU cores.

    jaxgrasp train --config configs/small.py --workdir runs/small_v2_i0 --export jaxgrasp/assets/models/small
    jaxgrasp train --config configs/small.py:v1 --workdir runs/small_v1_i0

Add `--set data.split=t` for the task split.
"""

from common import arch_of, data_config, experiment, train_config

from jaxgrasp.models import small_config
from train.augment import AugmentConfig


def get_config(arg: str | None = None):
    arch = arch_of(arg)
    if arch == "v1":
        # v1 pays one encoder pass per grasp: 8 grasp slots per pair and a tenth of v2's steps
        # keep the wall-clock about the same.
        train = train_config(steps=80, grasps_per_pair=8, omega=5.0, eval_every=40, checkpoint_every=20, log_every=20)
    else:
        # omega = 5 rather than SPEC's 0.1: the affordance loss is in m^2.
        train = train_config(steps=800, grasps_per_pair=25, omega=5.0, eval_every=200, checkpoint_every=100, log_every=20)
    return experiment(
        small_config(), arch, train,
        # Task1 synthetic negatives would be 2/3 of the pairs and are never evaluated; on a CPU
        # budget the steps go to the Stage-2 pairs.
        data_config(cloud_points=2048, synthetic_negatives=False),
        augment=AugmentConfig(enabled=False),
    )
