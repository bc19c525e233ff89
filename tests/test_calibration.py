"""The depth scale of a view from its table, against the algebra it inverts and the renderer."""

import numpy as np
import pytest

from jaxgrasp.world import calibration, camera, shapes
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


def _noisy_view(seed: int, shape_seed: int, pose_index: int):
    """(a noisy view of a mug alone, its pose)."""
    rng = np.random.default_rng(seed)
    scene = world_scene.make_scene(shapes.make_object("mug", shape_seed), rng)
    pose = world_scene.candidate_poses(scene, 6)[pose_index]
    return world_scene.observe(scene, pose, noise_rng=rng), pose


def test_rescaled_views_lie_on_the_true_surface():
    view, _ = _noisy_view(3, 5, 3)
    fixed = calibration.rescale_view(view)
    target = view.object_index == 0
    before = np.median(np.linalg.norm(view.points[target] - view.surface[target], axis=1))
    after = np.median(np.linalg.norm(fixed.points[target] - view.surface[target], axis=1))
    assert after < 0.004 < before        # this draw's factor puts the view 2.8 cm off
    table = fixed.points[fixed.object_index == TABLE]
    assert abs(np.median(table[:, 2])) < 1e-3
    np.testing.assert_array_equal(fixed.object_index, view.object_index)


def test_rescaled_depth_image_backprojects_to_the_rescaled_points():
    view, pose = _noisy_view(4, 6, 2)
    fixed = calibration.rescale_view(view)
    points, _ = camera.backproject(fixed.image.depth, fixed.image.intrinsics, pose)
    np.testing.assert_allclose(points, fixed.points, atol=2e-5)
    assert not np.allclose(fixed.image.depth, view.image.depth)


def test_redraw_view_is_a_new_noise_draw_of_the_same_pose():
    from jaxgrasp.world import episode as world_episode

    ep = world_episode.make_episode("mug", "pour", 3, num_views=6,
                                    intr=camera.Intrinsics().scaled(0.25))
    i = ep.initial
    again = world_episode.redraw_view(ep, i, 1)
    same = world_episode.redraw_view(ep, i, 1)
    np.testing.assert_array_equal(again.points, same.points)
    np.testing.assert_array_equal(again.image.true_depth, ep.views[i].image.true_depth)
    assert not np.array_equal(again.image.depth, ep.views[i].image.depth)
    assert not np.array_equal(world_episode.redraw_view(ep, i, 2).image.depth, again.image.depth)
    with pytest.raises(ValueError, match="stream"):
        world_episode.redraw_view(ep, i, 0)
