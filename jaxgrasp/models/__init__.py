"""GCNGrasp-v1 (classifier baseline, O(B)) and GCNGrasp-v2 (the paper's model, O(1) in B).

Call contract (docs/DESIGN.md):

    model = GCNGraspV2(tiny_config(), num_nodes=graph.num_nodes)
    variables = model.init(rng, batch, train=False)
    out = model.apply(variables, batch, train=False)                      # ModelOutput
    out, updates = model.apply(variables, batch, train=True, rngs={'dropout': key},
                               mutable=['batch_stats'])

    model, variables, config, graph = load_model()          # the shipped small model
    scored = score_grasps(model, variables, graph, [cloud], [poses], 'pan.n.01', 'pour')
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
    "SAConfig",
    "check_input",
    "build_model",
    "dummy_input",
    "init_variables",
    "load_model",
    "paper_config",
    "score_batch",
    "score_grasps",
    "small_config",
    "tiny_config",
]
