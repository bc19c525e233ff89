"""small: the shipped model; 1024 points, single-scale SA; trains on 2 CPU cores in minutes.

The shipped `jaxgrasp/assets/models/small/` was produced by:

    jaxgrasp train --config configs/small.py --workdir runs/small_v2_i0 --export jaxgrasp/assets/models/small

The v1 baseline of the same size (v1 pays one encoder pass per grasp, so it gets 8 grasp slots
per pair and 80 steps, about the same wall-clock as v2's 800):

    jaxgrasp train --config configs/small.py --set train.model=v1 --set train.grasps_per_pair=8 \
        --set train.steps=80 --set train.eval_every=40 --set train.checkpoint_every=20 --workdir runs/small_v1_i0

omega = 5 rather than SPEC's 0.1: the affordance loss is in m^2 (about 0.02 at the start); 5 gave
better mAP than 0.1 on both splits at this budget (README tables).
Add `--set data.split=t` for the task split.
"""

from jaxgrasp.models import small_config
from train.augment import AugmentConfig
from train.config import DataConfig, ExperimentConfig, TrainConfig


def get_config() -> ExperimentConfig:
    return ExperimentConfig(
        model=small_config(),
        train=TrainConfig(
            model="v2", steps=800, pairs_per_batch=4, grasps_per_pair=25, lr=1e-3, schedule="v1",
            omega=5.0, eval_every=200, checkpoint_every=100, log_every=20,
        ),
        # Task1 synthetic negatives would be 2/3 of the pairs and are never evaluated; on a CPU
        # budget the steps go to the Stage-2 pairs.
        data=DataConfig(root="data/world", split="i", fold=0, cloud_points=2048, synthetic_negatives=False),
        # Our world's object frames are z-up (SPEC §1), as the planner's are; rotating about x and
        # y too (SPEC §4's full TaskGrasp augmentation: --set augment.rotate_axes=[0,1,2]) costs
        # 10+ mAP points on the i split at this budget (README tables).
        augment=AugmentConfig(rotate_axes=(2,)),
    )
