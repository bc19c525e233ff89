"""The benchmark's world (docs/spec.md#9): grasp candidates anchored at observed contacts, the
three episode protocols, sensor noise with the true surface kept, and occluders that block."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from jaxgrasp.world import camera, grasps, proposals, scene, shapes
from jaxgrasp.world import episode as world_episode

INTR = camera.Intrinsics().scaled(0.2)


@pytest.fixture(scope="module")
def mug_pool():
    obj = shapes.make_object("mug", 11)
    return obj, proposals.make_pool(obj, np.random.default_rng(0), contacts=1500)


def test_the_pool_is_collision_free_antipodal_grasps_on_the_mesh(mug_pool):
    obj, pool = mug_pool
    assert len(pool) > 50
    assert not grasps.mesh_collisions(obj, pool.poses.astype(np.float64), pool.widths).any()
    # Both contacts lie on the surface, within the opening, on the parts the mesh names there.
    _, dist, _ = obj.mesh.nearest.on_surface(pool.contacts.reshape(-1, 3).astype(np.float64))
    assert dist.max() < 1e-4
    assert (pool.widths <= grasps.MAX_OPENING + 1e-6).all()
    np.testing.assert_array_equal(pool.contact_parts.ravel(),
                                  obj.nearest_part(pool.contacts.reshape(-1, 3)))


@pytest.mark.parametrize("both", [False, True])
def test_anchored_candidates_are_the_grasps_with_an_observed_contact(mug_pool, both):
    _, pool = mug_pool
    rng = np.random.default_rng(1)
    # An "observed" patch: the surface points near one side of the mug, jittered under 2 mm.
    side = pool.contacts.reshape(-1, 3)
    patch = side[side[:, 0] > np.median(side[:, 0])]
    patch = patch + rng.uniform(-0.001, 0.001, patch.shape)
    got = proposals.anchored(pool, patch, 10_000, rng, both_contacts=both)
    # Brute force: distance of every contact to every observed point.
    d = np.sqrt(((pool.contacts[:, :, None].astype(np.float64) - patch[None, None]) ** 2)
                .sum(-1)).min(-1)
    seen = d <= proposals.ANCHOR_TOLERANCE
    want = np.flatnonzero(seen.all(1) if both else seen.any(1))
    np.testing.assert_array_equal(got, want)
    # With a smaller count: distinct members of those.
    few = proposals.anchored(pool, patch, 8, rng, both_contacts=both)
    assert len(np.unique(few)) == min(8, len(want)) and np.isin(few, want).all()


def test_anchored_candidates_of_nothing_observed_are_empty(mug_pool):
    _, pool = mug_pool
    rng = np.random.default_rng(0)
    assert len(proposals.anchored(pool, np.zeros((0, 3)), 16, rng)) == 0
    far = np.full((5, 3), 10.0)
    assert len(proposals.anchored(pool, far, 16, rng)) == 0
    with pytest.raises(ValueError, match="count"):
        proposals.anchored(pool, far, 0, rng)


def test_table_poses_are_rejected_before_ray_casting_with_the_same_answer(mug_pool):
    obj, pool = mug_pool
    poses = pool.poses[:40].astype(np.float64).copy()
    poses[::2, 2, 3] -= 0.05                         # every other grasp pushed into the table
    widths = pool.widths[:40]
    free = grasps.mesh_collisions(obj, poses, widths, table_z=None)
    segs = np.einsum("gij,gsej->gsei", poses[:, :3, :3], grasps.probe_segments(widths)) \
        + poses[:, None, None, :3, 3]
    below = (segs[..., 2] < 0.0).any((1, 2))
    np.testing.assert_array_equal(grasps.mesh_collisions(obj, poses, widths), free | below)
    assert below[::2].any()


@pytest.mark.parametrize("protocol", world_episode.PROTOCOLS)
def test_protocols_choose_their_initial_view_by_their_rule(protocol):
    ep = world_episode.make_episode("mug", "pour", 3, protocol=protocol, num_views=8, intr=INTR,
                                    min_target_pixels=200)
    assert ep.protocol == protocol and ep.initial in range(8)
    pixels = np.count_nonzero(ep.views[ep.initial].image.object_index == 0)
    assert pixels * 640 * 480 / (INTR.width * INTR.height) >= 200
    if protocol == "hidden":
        assert ep.visible([ep.initial]) < world_episode.MAX_VISIBLE
        # Some view sees under MAX_VISIBLE of the region: the fallback changes nothing.
        again = world_episode.make_episode("mug", "pour", 3, protocol=protocol, num_views=8,
                                           intr=INTR, min_target_pixels=200, hidden_fallback=True)
        assert (again.attempt, again.initial) == (ep.attempt, ep.initial)
    if protocol in ("paper", "hidden"):
        assert len(ep.scene.objects) == 1 and not ep.occluded.any()
        return
    # clutter: recompute the blocked share with the target standing alone, one pose at a time.
    assert 3 <= len(ep.scene.objects) <= 5
    assert len(ep.scene.occluders) == len(ep.scene.objects) - 1
    alone = scene.Scene(ep.scene.objects[:1])
    for i in range(8):
        by_self = scene.visible_mask(alone, ep.poses[i], ep.region, INTR)
        with_others = scene.visible_mask(ep.scene, ep.poses[i], ep.region, INTR)
        np.testing.assert_array_equal(ep.region_seen[i], with_others)
        want = (by_self & ~with_others).sum() / by_self.sum() if by_self.any() else 0.0
        assert ep.occluded[i] == pytest.approx(want, abs=1e-6)
    assert ep.occluded[ep.initial] >= world_episode.MIN_OCCLUDED
    assert (ep.occluded >= world_episode.MIN_BLOCKED).mean() >= world_episode.MIN_BLOCKED_VIEWS


def test_a_hidden_episode_that_no_draw_can_hide_is_refused_not_filled():
    """A pan's handle shows 39-53 % of itself from every view: no draw qualifies without the
    fallback, and the error says so; with it, the least-seeing views are drawn from (those at or
    under the `HIDDEN_FALLBACK` quantile of the share each view sees)."""
    kw = dict(protocol="hidden", num_views=8, intr=INTR, min_target_pixels=200, max_attempts=2)
    with pytest.raises(world_episode.NoQualifyingDraw, match="2 scene draws of pan"):
        world_episode.make_episode("pan", "pour", 0, **kw)
    ep = world_episode.make_episode("pan", "pour", 0, hidden_fallback=True, **kw)
    share = np.array([ep.visible([i]) for i in range(8)])
    assert share.min() >= world_episode.MAX_VISIBLE
    assert share[ep.initial] <= np.quantile(share, world_episode.HIDDEN_FALLBACK)
    assert share[ep.initial] < share.max()          # not any view: one of the least seeing


def test_episodes_are_deterministic_and_noise_keeps_the_true_surface():
    kw = dict(protocol="paper", num_views=4, intr=INTR, min_target_pixels=200)
    ep = world_episode.make_episode("cup", "drink", 2, **kw)
    again = world_episode.make_episode("cup", "drink", 2, **kw)
    assert again.initial == ep.initial
    np.testing.assert_array_equal(again.views[1].image.depth, ep.views[1].image.depth)
    view = ep.views[1]
    target = view.object_index == 0
    # The noisy points are off the surface by millimetres; the kept surface points lie on it.
    _, on, _ = ep.scene.target.mesh.nearest.on_surface(view.surface[target].astype(np.float64))
    _, off, _ = ep.scene.target.mesh.nearest.on_surface(view.points[target].astype(np.float64))
    assert on.max() < 1e-4 < np.median(off)
    np.testing.assert_allclose(ep.surface([1]), view.surface[target])
    clean = world_episode.make_episode("cup", "drink", 2, noise=0.0, **kw)
    np.testing.assert_array_equal(clean.views[1].surface, clean.views[1].points)
    assert clean.views[1].image.true_depth is None


@pytest.mark.parametrize("kw, message", [
    (dict(protocol="messy"), "protocol: expected one of"),
    (dict(noise=-1.0), "noise: expected a number >= 0"),
])
def test_bad_episode_settings_are_named(kw, message):
    with pytest.raises(ValueError, match=message):
        world_episode.make_episode("cup", "drink", 0, **kw)


def test_occluders_placed_toward_a_camera_stand_between_it_and_the_target():
    rng = np.random.default_rng(5)
    alone = scene.make_scene(shapes.make_object("cup", 4), rng)
    camera_at = np.array([0.6, 0.0, 0.15])
    near = alone.target.mesh.bounds.mean(0)
    sc = scene.add_occluders(alone, rng, 3, ("bottle",), (0.02, 0.08), toward=camera_at,
                             near=near, min_height=0.25)
    target_xy = cKDTree(alone.target.mesh.vertices[:, :2])
    for occ in sc.objects[1:]:
        centre = occ.mesh.vertices[:, :2].mean(0)
        azimuth = np.degrees(np.arctan2(centre[1] - near[1], centre[0] - near[0]))
        assert abs(azimuth) <= 30.0 + 1e-6
        assert occ.mesh.bounds[1, 2] >= 0.25 - 1e-6                   # scaled up to min_height
        assert target_xy.query(occ.mesh.vertices[:, :2])[0].min() > 0.0
    # Each occluder's source is the instance that, moved by its transform, is the placed mesh.
    assert len(sc.occluders) == 3 and not alone.occluders
    heights = []
    for occ, placed in zip(sc.objects[1:], sc.occluders):
        again = shapes.make_object(placed.class_name, placed.shape_seed)
        heights.append(again.mesh.bounds[1, 2])
        np.testing.assert_allclose(again.transformed(placed.transform).mesh.vertices,
                                   occ.mesh.vertices, atol=1e-9)
    assert min(heights) < 0.25                                  # one of them was scaled up
    with pytest.raises(ValueError, match="toward and near"):
        scene.add_occluders(alone, rng, 1, toward=camera_at)
