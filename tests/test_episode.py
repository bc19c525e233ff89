"""Episodes of the view-planning benchmark: recorded views, snapping, hidden initial views."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxgrasp.world import camera, scene
from jaxgrasp.world import episode as world_episode


@pytest.mark.parametrize("count", [2, 5, 48])
def test_recorded_poses_top_view_then_rings_facing_the_centre(count):
    centre = np.array([0.1, -0.2, 0.05])
    poses = world_episode.recorded_poses(centre, count, radius=0.6)
    assert poses.shape == (count, 4, 4)
    eyes = poses[:, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(eyes - centre, axis=1), 0.6, atol=1e-9)
    np.testing.assert_allclose(eyes[0], centre + [0, 0, 0.6], atol=1e-12)
    # Every camera's optical axis (column 2) points at the centre.
    axis = (centre - eyes) / 0.6
    # look-at is float32 (jaxgrasp.geometry)
    np.testing.assert_allclose(poses[:, :3, 2], axis, atol=1e-6)
    elevation = np.degrees(np.arcsin((eyes[1:, 2] - centre[2]) / 0.6))
    rings = world_episode.RING_ELEVATIONS_DEG[:count - 1]
    assert set(np.round(elevation, 3)) == set(np.round(rings, 3))  # float32 look-at poses
    assert len(np.unique(np.round(eyes, 9), axis=0)) == count


def test_fewer_than_two_views_is_refused():
    with pytest.raises(ValueError, match="views: expected an integer >= 2, got 1"):
        world_episode.recorded_poses(np.zeros(3), 1)
    with pytest.raises(ValueError, match="views: expected an integer >= 2, got 1"):
        world_episode.make_episode("cup", "drink", 0, num_views=1)


@settings(deadline=None, max_examples=30)
@given(st.integers(0, 2**31), st.integers(2, 30))
def test_snap_is_the_brute_force_nearest_view(seed, count):
    rng = np.random.default_rng(seed)
    views = rng.normal(size=(count, 3))
    views[-1] = views[0]  # a duplicate: the lower index wins the tie
    query = rng.normal(size=3)
    dist = [np.sqrt(np.sum((v - query) ** 2)) for v in views]
    best = min(range(count), key=lambda i: (dist[i], i))
    assert world_episode.snap_to_recorded(views, query) == best
    assert world_episode.snap_to_recorded(views, views[0]) == 0


@pytest.mark.parametrize("cls, task, message", [
    ("teapot", "pour", "unknown class 'teapot'"), ("cup", "juggle", "unknown task 'juggle'"),
    ("hammer", "drink", "does not afford 'drink'")])
def test_bad_pairs_are_named(cls, task, message):
    with pytest.raises(ValueError, match=message):
        world_episode.make_episode(cls, task, 0)


def test_episode_hides_the_task_region_and_records_every_view():
    intr = camera.Intrinsics().scaled(0.2)
    ep = world_episode.make_episode("cup", "drink", 1, protocol="hidden", num_views=6, intr=intr)
    assert ep.shape_seed >= world_episode.UNSEEN_SHAPE_SEEDS
    assert len(ep.views) == len(ep.poses) == 6 and ep.region_seen.shape == (6, len(ep.region))
    assert ep.visible([ep.initial]) < world_episode.MAX_VISIBLE
    # The recorded visibility is the world's visible_mask of each pose.
    for i in (ep.initial, 0):
        np.testing.assert_array_equal(ep.region_seen[i],
                                      scene.visible_mask(ep.scene, ep.poses[i], ep.region, intr))
    union = ep.region_seen[ep.initial] | ep.region_seen[0]
    assert ep.visible([ep.initial, 0]) == pytest.approx(union.mean())
    # Deterministic per seed, and each view is rendered from its pose.
    again = world_episode.make_episode("cup", "drink", 1, protocol="hidden", num_views=6,
                                       intr=intr)
    assert again.initial == ep.initial and again.shape_seed == ep.shape_seed
    np.testing.assert_array_equal(again.views[3].image.depth, ep.views[3].image.depth)
    np.testing.assert_allclose(ep.views[2].viewpoint, ep.poses[2][:3, 3], atol=1e-6)
    fused = ep.fused([ep.initial, 0])
    assert len(fused.points) >= len(ep.fused([ep.initial]).points)
