"""The parallel-jaw gripper of TaskGrasp (docs/spec.md#3).

Gripper frame: approach axis +x, fingers along +-y, metres. A grasp is a 4x4 pose `T` mapping the
gripper frame into the object frame; a point `P` maps to `(T @ [P, 1])[:3]`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp import validation

#: The paper's six control points: wrist, palm, left base, left tip, right base, right tip.
CONTROL_POINTS = np.array(
    [
        [-0.10, 0.00, 0.0],
        [-0.03, 0.00, 0.0],
        [-0.03, 0.07, 0.0],
        [0.03, 0.07, 0.0],
        [-0.03, -0.07, 0.0],
        [0.03, -0.07, 0.0],
    ],
    dtype=np.float32,
)

#: GCNGrasp-v1's seven rows (the left base appears twice), kept for the v1 baseline's input.
V1_CONTROL_POINTS = np.concatenate([CONTROL_POINTS[:3], CONTROL_POINTS[2:]], axis=0)

#: Finger opening between the fingertips' inner faces is at most this (metres).
MAX_OPENING = 0.08

#: Grasp centre in the gripper frame: midway between the palm [-0.03,0,0] and the fingertip
#: midpoint [0.03,0,0], i.e. the origin.
CENTRE = np.zeros(3, np.float32)

__all__ = [
    "CENTRE",
    "CONTROL_POINTS",
    "MAX_OPENING",
    "control_points",
    "grasp_centres",
    "transform_points",
    "v1_control_points",
]


def _check_poses(poses) -> jax.Array:
    poses = jnp.asarray(poses)
    if poses.ndim < 2 or poses.shape[-2:] != (4, 4):
        raise ValueError(f"poses: expected shape [..., 4, 4], got {list(poses.shape)}")
    return validation.check_array("poses", poses, poses.shape, kind="float")


def transform_points(poses: jax.Array, points: jax.Array) -> jax.Array:
    """Applies poses [..., 4, 4] to gripper-frame points [P, 3] -> [..., P, 3]."""
    rot, trans = poses[..., :3, :3], poses[..., :3, 3]
    return jnp.einsum("...ij,pj->...pi", rot, points) + trans[..., None, :]


def control_points(poses) -> jax.Array:
    """Six control points of each grasp: poses [..., 4, 4] -> [..., 6, 3]."""
    return transform_points(_check_poses(poses), jnp.asarray(CONTROL_POINTS))


def v1_control_points(poses) -> jax.Array:
    """GCNGrasp-v1's seven gripper points: poses [..., 4, 4] -> [..., 7, 3]."""
    return transform_points(_check_poses(poses), jnp.asarray(V1_CONTROL_POINTS))


def grasp_centres(poses) -> jax.Array:
    """Palm-to-fingertip midpoint of each grasp: poses [..., 4, 4] -> [..., 3].

    This is the point used for the representative point of docs/spec.md#5.
    """
    return _check_poses(poses)[..., :3, 3]
