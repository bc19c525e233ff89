"""The policies' shared interface: one signature, taken views skipped, ties broken by the key,
Affordance-VP the planner's argmin, and the registry."""

import dataclasses

import jax
import numpy as np
import pytest

import planner
from jaxgrasp.world import camera
from planner import voxels
from planner.bench import policies, rows

TINY = camera.Intrinsics(8, 6, 5.0, 5.0, 3.5, 2.5)


def _observation(rng, views=6):
    points = rng.normal(0, 0.03, (64, 3)).astype(np.float32)
    affordance = np.where(points[:, 0] > 0.02, 1.0, 0.05).astype(np.float32)
    angles = np.linspace(0, 2 * np.pi, views, endpoint=False)
    positions = np.stack([0.5 * np.cos(angles), 0.5 * np.sin(angles), np.full(views, 0.3)], 1)
    positions[-1] = [0.0, 0.0, 0.58]  # the top view
    visited = np.zeros(views, bool)
    visited[1] = True
    return policies.Observation(
        points, affordance, np.ones(64, bool), np.zeros((8, 3), np.float32), np.zeros(8, bool),
        positions.astype(np.float32), np.zeros(3, np.float32), visited, 1,
        voxels.empty_grid(np.zeros(3), 8, 0.3), np.full(3, -0.1, np.float32),
        np.full(3, 0.1, np.float32), voxels.depth_camera(TINY),
        view_outcomes=np.array([0.2, 0.99, 0.5, 0.5, 0.1, 0.3], np.float32))


@pytest.mark.parametrize("name", list(policies.POLICIES))
def test_every_policy_shares_one_signature_and_skips_taken_views(name):
    obs = _observation(np.random.default_rng(0))
    policy = policies.POLICIES[name]
    decision = rows.decide(policy, jax.random.PRNGKey(0), obs, policies.PolicyConfig())
    choice = decision.choice
    assert isinstance(choice, policies.ViewChoice) and decision.seconds >= 0
    assert choice.scores.shape == (6,)
    np.testing.assert_array_equal(choice.position, obs.view_positions[choice.index])
    # Pure: the same inputs give the same choice.
    again = policy.choose(jax.random.PRNGKey(0), obs, policies.PolicyConfig())
    assert again.index == choice.index and np.array_equal(again.scores, choice.scores)
    if not policy.takes_a_view:
        assert choice.index == obs.initial
        return
    assert not obs.visited[choice.index] and choice.scores[1] == -np.inf
    best = np.flatnonzero(choice.scores == choice.scores.max())
    assert choice.index in best
    if policy.needs_view_outcomes:
        # 0.99 is taken; 0.5 twice: a tie, broken by the key, each side for some key.
        picks = {policy.choose(jax.random.PRNGKey(k), obs, policies.PolicyConfig()).index
                 for k in range(24)}
        assert picks == {2, 3}
        with pytest.raises(ValueError, match="no view_outcomes"):
            policy.choose(None, dataclasses.replace(obs, view_outcomes=None),
                          policies.PolicyConfig())
    if name == "top":
        assert choice.index == 5


def test_affordance_vp_is_the_planners_argmin():
    obs = _observation(np.random.default_rng(1))
    config = policies.PolicyConfig()
    choice = policies.affordance_vp(None, obs, config)
    total = np.array(planner.plan(obs.scene, obs.view_positions, config.planner).losses.total)
    total[obs.visited] = np.inf
    assert choice.index == int(np.argmin(total))
    np.testing.assert_allclose(choice.scores[~obs.visited], -total[~obs.visited], rtol=1e-6)


def test_the_registry_says_which_policies_the_harness_treats_apart():
    assert [n for n, p in policies.POLICIES.items() if not p.takes_a_view] == ["initial"]
    assert [n for n, p in policies.POLICIES.items() if p.needs_view_outcomes] == ["oracle"]
    assert policies.entry("top") is policies.POLICIES["top"]
    gone = policies.entry("a_policy_of_another_version")
    assert gone.title == "a_policy_of_another_version" and gone.takes_a_view
    with pytest.raises(ValueError, match="not in this version's registry"):
        gone.choose(None, None, None)
