"""An episode's target in MuJoCo, where the episode placed it: the simulated scene that Table IV
executes grasps in (`execution`), and the physics judge of `--judge physics` (`PhysicsJudge`).

    judge = PhysicsJudge(ep)                      # the target's scene, its occluders in clutter
    judge.holds(poses)                            # [G] bool: task success of world poses [G, 4, 4]
    judge.confirmed(labels, poses)                # labels [G]: a 1 that does not hold becomes -1

The target executes as its `sim.world_object` in its own frame (`placement` recovers the episode's
placement from the meshes), a `clutter` episode's occluders as static obstacles where the episode
placed them (`obstacle_pieces`), each grasp from the full opening (`EXECUTION_OPENING`) under the
default protocol and physics. The simulation's results do not depend on its threads (tested in
`jaxgrasp.sim`), so a build with this judge stays the same whatever its workers.
"""

from __future__ import annotations

import numpy as np

from jaxgrasp import sim
from jaxgrasp.models.proposing import EXECUTION_OPENING
from jaxgrasp.world import catalog, shapes
from jaxgrasp.world.episode import NoQualifyingDraw

__all__ = ["NoTaskGraspHolds", "PhysicsJudge", "obstacle_pieces", "placement"]


class NoTaskGraspHolds(NoQualifyingDraw):
    """No task-correct grasp of an episode's pool holds in simulation: the episode has no ground
    truth under `--judge physics`, and a build lists it as excluded, with this reason."""


def placement(placed: shapes.PartMesh, original: shapes.PartMesh) -> np.ndarray:
    """The rigid 4x4 transform taking `original` onto `placed` (the same mesh moved)."""
    a, b = original.mesh.vertices, placed.mesh.vertices
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, cb - rot @ ca
    return out


def obstacle_pieces(ep, to_object: np.ndarray) -> list:
    """The convex pieces [V, 3] of the episode's occluders (none outside `clutter`), each where
    the episode placed it, in the target's object frame (`to_object` [4, 4] takes the world
    there): the static obstacles of its simulated scene."""
    return [piece for placed in ep.scene.occluders
            for piece in sim.placed_pieces(placed, to_object)]


class PhysicsJudge:
    """The episode `ep`'s target in simulation, for its (class, task): which grasps hold on the
    task's parts. `threads`: the simulation's (None: its default)."""

    def __init__(self, ep, threads: int | None = None):
        obj, body = sim.world_object(ep.class_name, ep.shape_seed)
        self.to_object = np.linalg.inv(placement(ep.scene.target, obj))
        self.scene = sim.build_scene(body, obstacles=obstacle_pieces(ep, self.to_object))
        self.allowed = catalog.allowed_parts(ep.class_name, ep.task)
        self.threads = threads

    def execute(self, poses) -> sim.Outcomes:
        """`sim.execute` of world poses [G, 4, 4] from the full opening."""
        poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
        return sim.execute(self.scene, self.to_object @ poses,
                           widths=np.full(len(poses), EXECUTION_OPENING), allowed=self.allowed,
                           threads=self.threads)

    def holds(self, poses) -> np.ndarray:
        """[G] bool: the grasps (world poses [G, 4, 4]) that are a task success in simulation."""
        if len(poses) == 0:
            return np.zeros(0, bool)
        return np.asarray(self.execute(poses).task_success, bool)

    def confirmed(self, labels, poses) -> np.ndarray:
        """TaskGrasp labels [G] int32 with each 1 executed: one that is no task success in
        simulation becomes -1 (0 and -1 stay; only the 1s are executed)."""
        labels = np.asarray(labels, np.int32).copy()
        correct = np.flatnonzero(labels == 1)
        labels[correct[~self.holds(np.asarray(poses)[correct])]] = -1
        return labels
