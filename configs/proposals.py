r"""proposals: the grasp-proposal network (Contact-GraspNet style) on the synthetic world.

    jaxgrasp train-proposals --config configs/proposals.py \
        --export jaxgrasp/assets/models/proposals
    jaxgrasp train-proposals --config configs/proposals.py:tiny --workdir runs/proposals_tiny

The default is the shipped model (`proposal_small_config`, trained on the 2-core CPU: see
jaxgrasp/assets/models/proposals/README.md); 'tiny' is a minutes-long run on three classes for
tests and CI. The data (`data.root`) is built on the first run and reused (resumable).
"""

from jaxgrasp.models.proposer import proposal_small_config, proposal_tiny_config
from train.proposal_data import ProposalDataConfig
from train.proposal_train import ProposalExperiment, ProposalTrainConfig


def get_config(arg: str | None = None) -> ProposalExperiment:
    if arg is None:
        return ProposalExperiment(proposal_small_config(), ProposalTrainConfig(),
                                  ProposalDataConfig())
    if arg == "tiny":
        return ProposalExperiment(
            proposal_tiny_config(),
            ProposalTrainConfig(steps=20, batch=2, eval_every=10, checkpoint_every=5, log_every=5),
            ProposalDataConfig(root="data/proposals_tiny", classes=("mug", "knife"),
                               instances_per_class=2, single_views=1, fused_views=1,
                               max_points=256, max_grasps=64, pool_contacts=1500, val_instances=1))
    raise ValueError(f"config argument {arg!r}: expected None or 'tiny'")
