"""The blind baselines `opposite` and `farthest` against brute-force geometry on the recorded
views of the benchmark (`world.episode.recorded_poses`), ties broken by the key."""

import jax
import numpy as np
import pytest

from jaxgrasp.world import episode as world_episode
from planner import voxels
from planner.bench import policies

CONFIG = policies.PolicyConfig()


def _observation(initial, visited=(), views=48):
    positions = world_episode.recorded_poses(np.zeros(3), views)[:, :3, 3].astype(np.float32)
    seen = np.zeros(views, bool)
    seen[[initial, *visited]] = True
    return policies.Observation(
        np.zeros((4, 3), np.float32), np.zeros(4, np.float32), np.ones(4, bool),
        np.zeros((1, 3), np.float32), np.zeros(1, bool), positions, np.zeros(3, np.float32),
        seen, initial, voxels.empty_grid(np.zeros(3), 4, 0.3), np.full(3, -0.1, np.float32),
        np.full(3, 0.1, np.float32), None)


def _angles(obs):
    d = obs.view_positions / np.linalg.norm(obs.view_positions, axis=1, keepdims=True)
    return np.degrees(np.arcsin(d[:, 2])), np.degrees(np.arctan2(d[:, 1], d[:, 0])), d


@pytest.mark.parametrize("initial", [1, 9, 20, 33, 47])
def test_opposite_takes_the_initial_ring_view_nearest_the_opposite_azimuth(initial):
    obs = _observation(initial)
    elevation, azimuth, _ = _angles(obs)
    choice = policies.opposite_view(jax.random.PRNGKey(0), obs, CONFIG)
    ring = [i for i in range(48) if abs(elevation[i] - elevation[initial]) < 0.1 and i != initial]
    gap = [abs((azimuth[i] - azimuth[initial] - 180 + 180) % 360 - 180) for i in ring]
    assert choice.index in [ring[j] for j in np.flatnonzero(np.isclose(gap, min(gap)))]
    assert abs(elevation[choice.index] - elevation[initial]) < 0.1
    off_ring = [i for i in range(48) if i not in ring]
    assert np.all(np.isinf(choice.scores[off_ring]))


def test_opposite_from_the_top_view_draws_a_lowest_ring_view_by_the_key():
    obs = _observation(0)
    elevation, _, _ = _angles(obs)
    lowest = set(np.flatnonzero(np.isclose(elevation, elevation.min(), atol=0.1)))
    picks = {policies.opposite_view(jax.random.PRNGKey(k), obs, CONFIG).index for k in range(30)}
    assert picks <= lowest and len(picks) > 3


def test_opposite_after_its_first_view_takes_the_next_nearest_on_the_ring():
    first = policies.opposite_view(jax.random.PRNGKey(0), _observation(5), CONFIG).index
    second = policies.opposite_view(jax.random.PRNGKey(0), _observation(5, [first]), CONFIG)
    assert second.index not in (5, first)
    elevation, _, _ = _angles(_observation(5))
    assert abs(elevation[second.index] - elevation[5]) < 0.1


@pytest.mark.parametrize("initial,visited", [(3, ()), (30, (12,)), (0, (7, 41))])
def test_farthest_maximises_the_angle_to_the_nearest_view_taken(initial, visited):
    obs = _observation(initial, visited)
    _, _, d = _angles(obs)
    taken = [initial, *visited]
    want = np.array([min(np.degrees(np.arccos(np.clip(d[i] @ d[j], -1, 1))) for j in taken)
                     for i in range(48)])
    want[taken] = -np.inf
    choice = policies.farthest_view(jax.random.PRNGKey(1), obs, CONFIG)
    assert want[choice.index] == pytest.approx(want.max(), abs=1e-3)
    if initial == 0:     # the top view: every lowest-ring view but the two taken ties
        picks = {policies.farthest_view(jax.random.PRNGKey(k), obs, CONFIG).index
                 for k in range(20)}
        assert len(picks) > 3 and all(want[i] == pytest.approx(want.max(), abs=1e-3) for i in picks)
    np.testing.assert_allclose(np.degrees(choice.scores[np.isfinite(choice.scores)]),
                               want[np.isfinite(want)], atol=1e-3)


def test_the_baselines_and_references_are_named_by_role():
    assert policies.names_with_role("baseline") == ("random", "top", "opposite", "farthest")
    assert policies.names_with_role("reference") == ("initial", "oracle")
    assert set(policies.names_with_role("planner")) == {
        "entropy_ig", "rear_side_ig", "affordance_vp", "affordance_ig", "task_nbv"}


def test_farthest_with_no_view_taken_draws_any_view_by_the_key():
    obs = _observation(3)
    obs = policies.Observation(**{**obs.__dict__, "visited": np.zeros(48, bool)})
    picks = {policies.farthest_view(jax.random.PRNGKey(k), obs, CONFIG).index for k in range(12)}
    assert len(picks) > 6
