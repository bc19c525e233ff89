r"""small: the shipped model (`jaxgrasp/assets/models/small/`): 1024 points, single-scale SA,
sized for CPUs.

    jaxgrasp make-dataset --out data/world
    jaxgrasp train --config configs/small.py --workdir runs/small_v2_i0 \
        --export jaxgrasp/assets/models/small
    jaxgrasp train --config configs/small.py:v1 --workdir runs/small_v1_i0

docs/spec.md#4's augmentation in the model's unit frame (z rotation; `train.augment`) plus a
proportion
warp (warp=1.5: height and one horizontal axis stretched piecewise), complete shapes and
rendered partial views (`data.partial_views`), the affordance loss in the unit frame, a cosine
schedule over the run. Add `--set data.split=t` (or o) and `--set data.fold=1` for the other splits
and folds. Measurements: `results/` and the shipped model's README.
"""

from common import arch_of, data_config, experiment, train_config

from jaxgrasp.models import small_config
from train.augment import AugmentConfig


def get_config(arg: str | None = None):
    arch = arch_of(arg)
    common = {"schedule": "cosine", "warmup_steps": 100, "omega": 1.0}
    if arch == "v1":
        # v1 pays one encoder pass per grasp (v2 one per pair): 8 grasp slots per pair.
        train = train_config(steps=400, grasps_per_pair=8, eval_every=200, checkpoint_every=100,
                             log_every=20, **common)
    else:
        # Every grasp of a pair a step (the default world labels 64 per object): v2 encodes the
        # pair once for all of them.
        train = train_config(steps=8000, grasps_per_pair=64, eval_every=500,
                             checkpoint_every=250, log_every=50, **common)
    return experiment(
        small_config(), arch, train,
        # Task1 synthetic negatives are never evaluated: the steps go to the Stage-2 pairs.
        data_config(cloud_points=2048, synthetic_negatives=False, partial_views=6,
                    partial_prob=0.4),
        # The proportion warp (train.augment, a departure from docs/spec.md#4): the generator draws
        # each
        # class from one family of proportions; warped training reaches shapes outside it.
        augment=AugmentConfig(warp=1.5),
    )
