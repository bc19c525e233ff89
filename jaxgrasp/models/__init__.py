"""GCNGrasp-v1 (classifier baseline, O(B)) and GCNGrasp-v2 (the paper's model, O(1) in B).

Call contract (docs/DESIGN.md):

    model = GCNGraspV2(tiny_config(), num_nodes=graph.num_nodes)
    variables = model.init(rng, batch, train=False)
    out = model.apply(variables, batch, train=False)                      # ModelOutput
    out, updates = model.apply(variables, batch, train=True, rngs={'dropout': key},
                               mutable=['batch_stats'])

    model, variables, config, graph = load_model()          # the shipped small model
    scored = score_grasps(model, variables, graph, [cloud], [poses], 'pan.n.01', 'pour')

    net, net_variables, net_config = load_proposal_model()  # the shipped proposal network
    proposals = propose_grasps(net, net_variables, cloud, count=128, key=jax.random.PRNGKey(0))
"""

from jaxgrasp.models.config import (
    ModelConfig,
    SAConfig,
    paper_config,
    small_config,
    tiny_config,
)
from jaxgrasp.models.loading import (
    DEFAULT_MODEL_DIR,
    CheckpointMismatchError,
    build_model,
    init_variables,
    load_model,
)
from jaxgrasp.models.proposer import ProposalConfig, ProposalNet, ProposalOutput, grasp_poses
from jaxgrasp.models.proposing import Proposals, load_proposal_model, propose_grasps
from jaxgrasp.models.scoring import GraspScores, score_batch, score_grasps
from jaxgrasp.models.types import ModelInput, ModelOutput, check_input, dummy_input
from jaxgrasp.models.v1 import GCNGraspV1
from jaxgrasp.models.v2 import Encoding, GCNGraspV2

__all__ = [
    "DEFAULT_MODEL_DIR",
    "CheckpointMismatchError",
    "Encoding",
    "GCNGraspV1",
    "GCNGraspV2",
    "GraspScores",
    "ModelConfig",
    "ModelInput",
    "ModelOutput",
    "ProposalConfig",
    "ProposalNet",
    "ProposalOutput",
    "Proposals",
    "SAConfig",
    "check_input",
    "build_model",
    "dummy_input",
    "grasp_poses",
    "init_variables",
    "load_model",
    "load_proposal_model",
    "paper_config",
    "propose_grasps",
    "score_batch",
    "score_grasps",
    "small_config",
    "tiny_config",
]
