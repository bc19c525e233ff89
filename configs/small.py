"""small: the shipped model; 1024 points, single-scale SA; trains on 2 CPU cores in minutes.

The shipped `jaxgrasp/assets/models/small/` was produced by (data.root = data/world, the world of
`make_dataset(out, 5, 0)`):

    jaxgrasp train --config configs/small.py --workdir runs/small_v2_i0 --export jaxgrasp/assets/models/small

The v1 baseline of the same size (v1 pays one encoder pass per grasp, so it gets 8 grasp slots
per pair and 80 steps, about the same wall-clock as v2's 800):

    jaxgrasp train --config configs/small.py --set train.model=v1 --set train.grasps_per_pair=8 \
        --set train.steps=80 --set train.eval_every=40 --set train.checkpoint_every=20 --workdir runs/small_v1_i0

Add `--set data.split=t` for the task split.

omega = 5 rather than SPEC's 0.1: the affordance loss is in m^2 (about 0.02 at the start). The
loss scale is not what holds the affordance field back, though (omega = 100 gave the same E_peak).

No augmentation (`augment.enabled=False`, not SPEC §4's): with any of it (the z rotation alone, or
the point dropout alone) the affordance field stays at the uniform one at this budget, even on the
training pairs (300-step runs, split i: E_peak on the training pairs 0.39-0.42 against 0.422 for a
uniform field, on the test pairs 0.42-0.44 against 0.434); without it 0.32-0.35 and 0.36-0.37. The
final 800-step models reach test E_peak 0.272 (i) / 0.296 (t), and mAP rose too (split i, complete:
mAP_ins 90.7 against 75.2, E_peak 0.272 against 0.351 for the same run with z rotation; README of
the shipped model). The world's
objects are already stored at random yaws (`jaxgrasp.data.writer`), as the planner's targets are,
so the model still sees many orientations. Re-enable it with `--set augment.enabled=True`
(z rotation only: `--set augment.rotate_axes=[2]`).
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
        # No augmentation (see the docstring): the world's objects already sit at random yaws, and
        # any of SPEC §4's augmentations keeps the affordance field at the uniform one at this budget.
        augment=AugmentConfig(enabled=False),
    )
