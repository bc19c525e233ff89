"""Gripper control points against an explicit homogeneous transform."""

import numpy as np
from scipy.spatial.transform import Rotation

from jaxgrasp import gripper


def random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    poses[:, :3, 3] = rng.normal(size=(n, 3)) * 0.2
    return poses.astype(np.float32)


def test_control_points_match_homogeneous_transform():
    poses = random_poses(5).reshape(5, 1, 4, 4)  # extra leading axis: [..., 4, 4]
    homog = np.concatenate([gripper.CONTROL_POINTS, np.ones((6, 1), np.float32)], 1)
    ref = np.einsum("bij,pj->bpi", poses[:, 0].astype(np.float64), homog)[..., :3]
    got = np.asarray(gripper.control_points(poses))
    assert got.shape == (5, 1, 6, 3)
    np.testing.assert_allclose(got[:, 0], ref, atol=1e-6)


def test_v1_points_repeat_left_base_and_centre_is_palm_tip_midpoint():
    poses = random_poses(3, seed=1)
    v1 = np.asarray(gripper.v1_control_points(poses))
    six = np.asarray(gripper.control_points(poses))
    np.testing.assert_allclose(v1[:, 2], v1[:, 3])
    np.testing.assert_allclose(v1[:, [0, 1, 2, 4, 5, 6]], six, atol=1e-7)
    tip_mid = (six[:, 3] + six[:, 5]) / 2
    np.testing.assert_allclose(np.asarray(gripper.grasp_centres(poses)), (six[:, 1] + tip_mid) / 2,
                               atol=1e-6)
    # Fingers are 0.14 m apart at the control points; palm lies on the approach axis.
    np.testing.assert_allclose(np.linalg.norm(six[:, 3] - six[:, 5], axis=-1), 0.14, atol=1e-6)


def test_bad_pose_shape():
    import pytest

    with pytest.raises(ValueError, match=r"poses: expected shape \[..., 4, 4\], got \[3, 3\]"):
        gripper.control_points(np.eye(3))
