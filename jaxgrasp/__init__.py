"""jaxgrasp: task-oriented grasping with affordance-guided view planning (GCNGrasp-VP) in JAX.

Subpackages: `jaxgrasp.ops` (point-cloud ops), `jaxgrasp.gripper`, `jaxgrasp.modules`,
`jaxgrasp.graph`, `jaxgrasp.models` (GCNGrasp-v1/v2), `jaxgrasp.world` (synthetic world),
`jaxgrasp.data` (TaskGrasp reader/writer). The view planner is the sibling package `planner`,
training and evaluation the package `train`.
"""

__version__ = "0.1.0"
