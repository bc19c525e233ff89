"""paper: SPEC §4 sizes (v1's PointNet++ MSG encoder, 4096 points, E = 300); needs a GPU.

    jaxgrasp train --config configs/paper.py --workdir runs/paper_v2_i0
    jaxgrasp train --config configs/paper.py --set train.model=v1 --workdir runs/paper_v1_i0

GCNGrasp-v1's optimisation: Adam 1e-3, x0.7 every 2e4 samples, floor 1e-5, 16 samples per batch
(v1: 16 grasps; v2: pairs of up to 25 grasps, so 4 pairs ~ 100 grasps per step).
"""

from jaxgrasp.models import paper_config
from train.augment import AugmentConfig
from train.config import DataConfig, ExperimentConfig, TrainConfig


def get_config() -> ExperimentConfig:
    return ExperimentConfig(
        model=paper_config(),
        train=TrainConfig(
            model="v2", steps=50000, pairs_per_batch=4, grasps_per_pair=25, lr=1e-3, schedule="v1",
            omega=0.1, eval_every=2000, checkpoint_every=500, log_every=50,
        ),
        data=DataConfig(root="data/world", split="i", fold=0, cloud_points=8192),
        augment=AugmentConfig(),
    )
