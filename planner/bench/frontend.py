"""The benchmark's learned frontend: the shipped proposal network on each fused cloud, its grasps
judged on the mesh.

    frontend = NetworkFrontend(None)                          # jaxgrasp/assets/models/proposals
    proposed = frontend.propose(clouds, seed=7)               # [ProposedGrasps] per cloud
    judged = judge_proposed(proposed[0], target, allowed)     # labels, validity

As in the paper's pipeline, a task-agnostic network proposes grasps on the observed target cloud
after each view and GCNGrasp-v2 ranks them for the task; here the judge
(`jaxgrasp.world.judge`) says which of them would hold (valid) and whether they hold the task
part (TaskGrasp label 1). The clouds go through the network in fixed batches of `batch` (one
compile per frontend; 1 by default: on the 2-core CPU a cloud took 17 ms alone and 21 ms in a
batch of 8, so batching only pads), each cut to the model's `num_points` from its own key.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.models import load_proposal_model
from jaxgrasp.models.proposing import (
    EXECUTION_OPENING,
    MIN_SCORE,
    check_cloud,
    cut_cloud,
    propose_unchecked,
)
from jaxgrasp.world import judge
from jaxgrasp.world.shapes import PartMesh

__all__ = ["JudgedProposals", "NetworkFrontend", "ProposedGrasps", "judge_proposed"]


class ProposedGrasps(NamedTuple):
    """One cloud's proposals (its valid slots only), best first.

    Attributes:
      poses: [K, 4, 4] float32 gripper-to-world; scores: [K] the network's success scores;
      contacts: [K, 2, 3] the predicted contact and the other finger's point at the predicted
      width (for scorers that read contacts).
    """

    poses: np.ndarray
    scores: np.ndarray
    contacts: np.ndarray


class JudgedProposals(NamedTuple):
    """The judge's verdict on one cloud's proposals: labels [K] int32 (TaskGrasp's 1 / 0 / -1,
    -1 for an invalid grasp), valid [K] bool."""

    labels: np.ndarray
    valid: np.ndarray


class NetworkFrontend:
    """The proposal network of `directory` (None: the shipped one), `count` proposals per cloud,
    the table at `table_z` (grasps reaching below it are ruled out)."""

    def __init__(self, directory=None, count: int = 128, batch: int = 1,
                 table_z: float = 0.0):
        self.model, self.variables, self.config = load_proposal_model(directory)
        self.count = min(count, self.config.num_predictions)
        self.batch, self.table_z = batch, table_z

    def propose(self, clouds, seed: int) -> list[ProposedGrasps]:
        """The `ProposedGrasps` of each cloud [P_i, 3] (world frame, metres); cloud i is cut with
        the key fold_in(PRNGKey(seed), i). A cloud too sparse to propose on gets none."""
        key = jax.random.PRNGKey(seed)
        n = self.config.num_points
        cuts, masks, usable = [], [], []
        for i, cloud in enumerate(clouds):
            try:
                points = check_cloud("cloud", cloud)
            except ValueError:
                points = None
            usable.append(points is not None)
            cut, mask = cut_cloud(points, n, jax.random.fold_in(key, i)) if points is not None \
                else (np.zeros((n, 3), np.float32), np.zeros(n, bool))
            cuts.append(cut), masks.append(mask)
        out: list[ProposedGrasps] = []
        for start in range(0, len(cuts), self.batch):
            block = slice(start, start + self.batch)
            points, mask = _padded(cuts[block], self.batch), _padded(masks[block], self.batch)
            got = jax.device_get(_propose_batch(self.model, self.count, self.variables, points,
                                                mask, jnp.float32(self.table_z)))
            for b in range(len(cuts[block])):
                keep = got.mask[b] & usable[start + b]
                poses = got.poses[b][keep].astype(np.float32)
                other = got.contacts[b][keep] - got.widths[b][keep, None] * poses[:, :3, 1]
                out.append(ProposedGrasps(poses, got.scores[b][keep].astype(np.float32),
                                          np.stack([got.contacts[b][keep], other], 1)
                                          .astype(np.float32)))
        return out


def _padded(arrays, size: int) -> np.ndarray:
    """The arrays stacked, padded to `size` with copies of the first."""
    stack = np.stack(arrays)
    return np.concatenate([stack, np.repeat(stack[:1], size - len(stack), 0)])


@functools.partial(jax.jit, static_argnums=(0, 1))
def _propose_batch(model, count, variables, points, mask, table_z):
    return jax.vmap(lambda p, m: propose_unchecked(model, variables, p, m, count, MIN_SCORE,
                                                   table_z))(points, mask)


def judge_proposed(proposed: ProposedGrasps, target: PartMesh, allowed,
                   table_z: float = 0.0) -> JudgedProposals:
    """Judges one cloud's proposals on the target's mesh, each executed from the full opening
    (`EXECUTION_OPENING`), and labels them for the task whose parts are `allowed`."""
    widths = np.full(len(proposed.poses), EXECUTION_OPENING, np.float32)
    labels, valid = judge.judge_task_labels(target, proposed.poses, widths, allowed,
                                            table_z=table_z)
    return JudgedProposals(labels, valid)
