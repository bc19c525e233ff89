"""The depth scale of a view from its table, against the algebra it inverts and the renderer."""

import numpy as np
import pytest

from jaxgrasp.world import calibration, shapes
from jaxgrasp.world import scene as world_scene
from jaxgrasp.world.render import TABLE


def test_depth_scale_inverts_a_known_factor_exactly():
    rng = np.random.default_rng(0)
    c = np.array([0.3, -0.2, 0.5])
    truth = np.concatenate([rng.uniform(-0.3, 0.3, (200, 2)), np.zeros((200, 1))], 1)
    for g in (0.97, 1.0, 1.031):
        seen = c + g * (truth - c)
        assert calibration.depth_scale(seen, c) == pytest.approx(g, rel=1e-12)
    # a table at another height, and outliers (a few points off the table) that the median ignores
    seen = c + 1.02 * (truth + [0, 0, 0.1] - c)
    seen[:20, 2] += 0.05
    assert calibration.depth_scale(seen, c, table_z=0.1) == pytest.approx(1.02, rel=1e-9)


def test_depth_scale_edge_cases():
    c = np.array([0.0, 0.0, 0.5])
    assert calibration.depth_scale(np.zeros((calibration.MIN_TABLE_POINTS - 1, 3)), c) == 1.0
    with pytest.raises(ValueError, match="viewpoint: the camera at height -0.100"):
        calibration.depth_scale(np.zeros((100, 3)), np.array([0.0, 0.0, -0.1]))


def test_rescaled_views_lie_on_the_true_surface():
    rng = np.random.default_rng(3)
    scene = world_scene.make_scene(shapes.make_object("mug", 5), rng)
    pose = world_scene.candidate_poses(scene, 6)[3]
    view = world_scene.observe(scene, pose, noise_rng=rng)
    fixed = calibration.rescale_view(view)
    target = view.object_index == 0
    before = np.median(np.linalg.norm(view.points[target] - view.surface[target], axis=1))
    after = np.median(np.linalg.norm(fixed.points[target] - view.surface[target], axis=1))
    assert after < 0.004 < before        # this draw's factor puts the view 2.8 cm off
    table = fixed.points[fixed.object_index == TABLE]
    assert abs(np.median(table[:, 2])) < 1e-3
    np.testing.assert_array_equal(fixed.object_index, view.object_index)
