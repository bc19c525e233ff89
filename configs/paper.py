"""paper: docs/spec.md#4 sizes (v1's PointNet++ MSG encoder, 4096 points, E = 300), sized for a GPU.

    jaxgrasp train --config configs/paper.py --workdir runs/paper_v2_i0
    jaxgrasp train --config configs/paper.py:v1 --workdir runs/paper_v1_i0

Both architectures draw 4 pairs of up to 25 grasps a step (up to 100 grasps); v2 scores a pair's
grasps in one encoder pass, v1 encodes each grasp.
"""

from common import arch_of, data_config, experiment, train_config

from jaxgrasp.models import paper_config
from train.augment import AugmentConfig


def get_config(arg: str | None = None):
    return experiment(
        paper_config(), arch_of(arg),
        train_config(steps=50000, grasps_per_pair=25, omega=0.1, eval_every=2000,
                     checkpoint_every=500, log_every=50),
        data_config(cloud_points=8192),
        augment=AugmentConfig(),
    )
