"""Range checks of the planner's public entries: a clear ValueError naming the argument on eager
calls, no check (and no recompile per value) on traced ones."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fakes import count_traces

import planner
from planner import target

RNG = np.random.default_rng(0)
POINTS = RNG.normal(scale=0.01, size=(8, 3)).astype(np.float32)
MASK = np.ones(8, bool)


@pytest.mark.parametrize("eps,min_samples,name", [
    (np.nan, 2, "eps"), (-0.01, 2, "eps"), (0.0, 2, "eps"), (np.inf, 2, "eps"),
    (jnp.float32(jnp.nan), 2, "eps"), (0.03, 0, "min_samples"), (0.03, -3, "min_samples"),
    (0.03, np.nan, "min_samples")])
def test_dbscan_rejects_bad_eps_and_min_samples(eps, min_samples, name):
    with pytest.raises(ValueError, match=f"^{name}: expected a number"):
        planner.dbscan(POINTS, MASK, eps, min_samples)


def test_dbscan_traced_settings_compile_once():
    run = jax.jit(planner.dbscan)
    first = run(POINTS, MASK, 0.03, 2)
    with count_traces() as traces:
        run(POINTS, MASK, 0.05, 3)
    assert not traces
    with count_traces() as traces:          # the control: a new shape is traced
        run(POINTS[:6], MASK[:6], 0.03, 2)
    assert traces
    np.testing.assert_array_equal(first, planner.dbscan(POINTS, MASK, 0.03, 2))


@pytest.mark.parametrize("q", [150.0, -1.0, np.nan, np.inf])
def test_masked_percentile_rejects_q_outside_0_100(q):
    with pytest.raises(ValueError, match="^q: expected a number in \\[0, 100\\]"):
        target.masked_percentile(jnp.arange(4.0), jnp.ones(4, bool), q)


def test_masked_percentile_traced_q_compiles_once():
    # Other jit wrappers of masked_percentile share its cache: count from the first call.
    run = jax.jit(target.masked_percentile)
    values, mask = jnp.arange(5.0), jnp.ones(5, bool)
    got = [float(run(values, mask, 0.0))]
    with count_traces() as traces:
        got += [float(run(values, mask, q)) for q in (50.0, 100.0)]
    assert got == [0.0, 2.0, 4.0] and not traces
    with count_traces() as traces:          # the control: a new shape is traced
        run(values[:4], mask[:4], 50.0)
    assert traces


@pytest.mark.parametrize("field", ["w1", "w2"])
def test_config_rejects_infinite_weights(field):
    with pytest.raises(ValueError, match=f"PlannerConfig.{field}: expected a number >= 0, got inf"):
        planner.PlannerConfig(**{field: np.inf})
    with pytest.raises(ValueError, match=f"PlannerConfig.{field}"):
        planner.PlannerConfig().replace(**{field: jnp.array([0.5, jnp.inf])})


def _losses_args(weights, mask=MASK):
    """`view_losses`' (targets, centroid, views) of the 8 points, no obstacles."""
    views = np.array([[0.5, 0.0, 0.2], [0.0, 0.5, 0.2]], np.float32)
    return planner.Scene(POINTS, np.asarray(weights, np.float32), mask), np.zeros(3), views


def test_view_losses_rejects_negative_valid_target_weights():
    weights = np.ones(8)
    weights[3] = -0.5
    with pytest.raises(ValueError, match="^targets.affordance: expected a number >= 0, got -0.5"):
        planner.view_losses(*_losses_args(weights), planner.PlannerConfig())
    # Padding is not checked: a masked-out entry may hold anything.
    mask = MASK.copy()
    mask[3] = False
    got = planner.view_losses(*_losses_args(weights, mask), planner.PlannerConfig())
    assert np.isfinite(got.total).all()


def test_view_losses_new_weights_do_not_recompile():
    # view_losses jits its kernel with config and weights as traced arguments.
    calls = [(_losses_args(np.full(8, scale)), planner.PlannerConfig(w1=w1))
             for w1, scale in ((0.6, 1.0), (0.1, 2.0), (0.3, 0.5))]
    planner.view_losses(*calls[0][0], calls[0][1])
    with count_traces() as traces:
        for args, config in calls[1:]:
            assert np.isfinite(planner.view_losses(*args, config).total).all()
    assert not traces
    fewer = planner.Scene(POINTS[:6], np.ones(6, np.float32), MASK[:6])
    with count_traces() as traces:          # the control: fewer target points are traced
        planner.view_losses(fewer, np.zeros(3), calls[0][0][2], planner.PlannerConfig())
    assert traces


def test_upsample_affordance_names_its_own_arguments():
    aff_points = RNG.normal(size=(5, 3)).astype(np.float32)
    z = np.ones(5, np.float32)
    bad = aff_points.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="^aff_points: contains NaN or inf"):
        planner.upsample_affordance(POINTS, bad, z)
    bad_points = POINTS.copy()
    bad_points[1, 0] = np.inf
    with pytest.raises(ValueError, match="^points: contains NaN or inf"):
        planner.upsample_affordance(bad_points, aff_points, z)
    with pytest.raises(ValueError, match="^affordance: contains NaN"):
        planner.upsample_affordance(POINTS, aff_points, np.r_[1, np.nan, 1, 1, 1].astype("f4"))
    with pytest.raises(ValueError, match="^affordance: expected shape \\[5\\]"):
        planner.upsample_affordance(POINTS, aff_points, z[:4])
    with pytest.raises(ValueError, match="^aff_points: expected shape"):
        planner.upsample_affordance(POINTS, aff_points[:, :2], z)
    with pytest.raises(ValueError, match="^aff_mask: all entries are masked"):
        planner.upsample_affordance(POINTS, aff_points, z, np.zeros(5, bool))
    # A NaN under the mask is padding, not an error.
    masked = planner.upsample_affordance(POINTS, bad, z, np.arange(5) != 2)
    np.testing.assert_allclose(masked, 1.0, atol=1e-6)
