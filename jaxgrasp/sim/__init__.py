"""Grasp execution in MuJoCo (docs/spec.md#12): the physics judge of a grasp.

    from jaxgrasp import sim
    obj, body = sim.world_object("mug", 0)            # PartMesh and its convex pieces
    scene = sim.build_scene(body)                     # one compiled model per object
    out = sim.execute(scene, poses, allowed=("handle",))
    out.success, out.task_success, out.outcome        # [G] each; see `sim.OUTCOME_NAMES`

`objects` decomposes the world's objects (one geom set per part), `gripper` is the free-floating
parallel-jaw gripper in the project's gripper frame, `protocol` the close-lift-tug protocol and its
outcomes, `execution` the batched rollouts. Needs the `[sim]` extra (mujoco, coacd).
"""

from jaxgrasp.sim.execution import Outcomes, Scene, build_scene, execute
from jaxgrasp.sim.objects import (
    DENSITY,
    Decomposition,
    SimObject,
    placed_pieces,
    sim_object,
    world_object,
)
from jaxgrasp.sim.protocol import (
    COLLISION,
    DROPPED,
    HELD,
    OUTCOME_NAMES,
    SLIPPED,
    UNSTABLE,
    Physics,
    Protocol,
)

__all__ = [
    "COLLISION",
    "DENSITY",
    "DROPPED",
    "HELD",
    "OUTCOME_NAMES",
    "SLIPPED",
    "UNSTABLE",
    "Decomposition",
    "Outcomes",
    "Physics",
    "Protocol",
    "Scene",
    "SimObject",
    "build_scene",
    "execute",
    "placed_pieces",
    "sim_object",
    "world_object",
]
