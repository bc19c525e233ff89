"""Training on partial views: the cameras that render them (elevations in degrees), the sampler
drawing a pair's complete cloud or one of its views at the configured rate, and the affordance
loss measured in the model's unit frame."""

import jax
import numpy as np
import pytest
from fakes import FakeTaskGrasp

from train import batches
from train.augment import AugmentConfig
from train.data import graph_of
from train.partial_views import random_eyes


def _views(data, count):
    """Fake partial views: the half of each cloud with x > 0 (a view that hides the x < 0 half),
    then the half with y > 0."""
    out = {}
    for obj in data.objects:
        pts = data.cloud(obj)[:, :3]
        out[obj] = [pts[pts[:, 0] > 0], pts[pts[:, 1] > 0]][:count]
    return out


@pytest.mark.parametrize("elevation_deg", [(30.0, 30.0), (10.0, 80.0)])
def test_random_eyes_take_elevations_in_degrees(elevation_deg):
    eyes = random_eyes(np.random.default_rng(0), 200, radius=(0.45, 0.7),
                       elevation_deg=elevation_deg)
    distance = np.linalg.norm(eyes, axis=1)
    elevation = np.degrees(np.arcsin(eyes[:, 2] / distance))
    assert eyes.shape == (200, 3)
    assert np.all((distance >= 0.45 - 1e-12) & (distance <= 0.7 + 1e-12))
    assert np.all((elevation >= elevation_deg[0] - 1e-9) & (elevation <= elevation_deg[1] + 1e-9))
    if elevation_deg[0] == elevation_deg[1]:
        np.testing.assert_allclose(eyes[:, 2] / distance, 0.5)  # sin 30 degrees
    else:
        assert elevation.max() - elevation.min() > 50  # the band is used, not a radian-sized sliver


@pytest.fixture(scope="module")
def arrays():
    data = FakeTaskGrasp()
    graph = graph_of(data)
    recs = data.split("i", 0)[0]
    pairs, _ = batches.build_pairs(data, recs, graph, 256, views=_views(data, 2))
    return pairs, graph


@pytest.mark.parametrize("prob", [0.0, 0.5, 1.0])
def test_sampler_uses_views_at_the_configured_rate(arrays, prob):
    pairs, graph = arrays
    assert pairs.views.shape[1] == 2
    sample = jax.jit(lambda k: batches.sample_batch(
        k, pairs, graph.adjacency(), pairs_per_batch=8, grasps_per_pair=4, num_points=64,
        augment_cfg=AugmentConfig(enabled=False), partial_prob=prob))
    from_view = []
    for seed in range(12):
        b = sample(jax.random.PRNGKey(seed))
        pts, mask = np.asarray(b.inputs.points), np.asarray(b.inputs.point_mask)
        obj = np.asarray(pairs.obj)[np.asarray(b.pair)]
        for i in range(len(obj)):
            valid = pts[i][mask[i]]
            complete = np.asarray(pairs.clouds[obj[i]])[np.asarray(pairs.cloud_mask[obj[i]])]
            views = [np.asarray(pairs.views[obj[i], v])[np.asarray(pairs.view_mask[obj[i], v])]
                     for v in range(2)]
            member = lambda cloud: all((np.abs(cloud - p).sum(1) == 0).any() for p in valid)
            in_view = any(member(v) for v in views)
            assert in_view or member(complete)
            # A view sample is a subset of a view but not of the other half-space.
            from_view.append(in_view and not (valid[:, 0] < 0).any()
                             or in_view and not (valid[:, 1] < 0).any())
    rate = np.mean(from_view)
    if prob == 0.0:
        assert rate < 0.1  # a complete-cloud subset can fall in a half-space only by chance
    elif prob == 1.0:
        assert rate == 1.0
    else:
        assert 0.25 < rate < 0.75


def test_views_must_be_given_for_every_object():
    data = FakeTaskGrasp()
    views = _views(data, 2)
    views[data.objects[0]] = views[data.objects[0]][:1]
    with pytest.raises(ValueError, match="partial views, expected 2"):
        batches.build_pairs(data, data.split("i", 0)[0], graph_of(data), 256, views=views)


@pytest.mark.parametrize("field, value", [("partial_views", -1), ("partial_prob", 1.5),
                                          ("partial_prob", float("nan"))])
def test_partial_view_settings_are_range_checked(field, value):
    from train.config import DataConfig

    with pytest.raises(ValueError, match=f"data.{field}"):
        DataConfig(**{field: value})
