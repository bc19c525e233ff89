"""small: the shipped model; 1024 points, single-scale SA; trains on 2 CPU cores in ~15 minutes.

    jaxgrasp make-dataset --out data/world
    jaxgrasp train --config configs/small.py --workdir runs/small_v2_i0 --export jaxgrasp/assets/models/small

SPEC §4's augmentation in the model's unit frame (z rotation; `train.augment`), training on complete
shapes and on rendered partial views (`data.partial_views`), the affordance loss in the unit frame
with omega = 1, a cosine schedule over the run. Measurements: `results/` and the shipped model's README.
Add `--set data.split=t` (or o) and `--set data.fold=1` for the other splits and folds.
"""

from jaxgrasp.models import small_config
from train.augment import AugmentConfig
from train.config import DataConfig, ExperimentConfig, TrainConfig


def get_config() -> ExperimentConfig:
    return ExperimentConfig(
        model=small_config(),
        train=TrainConfig(
            model="v2", steps=3000, pairs_per_batch=4, grasps_per_pair=25, lr=1e-3, schedule="cosine",
            warmup_steps=100, omega=1.0, eval_every=500, checkpoint_every=250, log_every=50,
        ),
        # Task1 synthetic negatives would be 2/3 of the pairs and are never evaluated; on a CPU
        # budget the steps go to the Stage-2 pairs.
        data=DataConfig(root="data/world", split="i", fold=0, cloud_points=2048, synthetic_negatives=False,
                        partial_views=6, partial_prob=0.4),
        augment=AugmentConfig(),
    )
