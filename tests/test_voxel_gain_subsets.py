"""`voxels.view_gains(..., which=)`: each gain computed alone is bitwise the gain computed with the
others, the others are None, and a bad `which` is named."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.world.camera import Intrinsics
from planner import voxels


def test_each_gain_alone_is_bitwise_the_gain_of_all_three():
    rng = np.random.default_rng(7)
    grid = voxels.empty_grid(np.zeros(3), size=6, extent=0.3)
    # Unknown (exactly 0), occupied and free voxels, so that every gain is non-trivial.
    grid = grid._replace(log_odds=jnp.asarray(rng.choice([0.0, 0.0, 1.5, -0.4], (6, 6, 6)),
                                              jnp.float32))
    cam = voxels.depth_camera(Intrinsics().scaled(0.05))
    lo, hi = jnp.full(3, -0.08), jnp.full(3, 0.1)
    positions = jnp.asarray(rng.normal(size=(5, 3)) * 0.3 + [0, 0, 0.6], jnp.float32)
    weights = jnp.asarray(rng.random(216), jnp.float32)
    every = voxels.view_gains(grid, positions, jnp.zeros(3), lo, hi, cam, weights)
    assert all((np.asarray(g) > 0).any() for g in every)
    for name in voxels.ViewGains._fields:
        alone = voxels.view_gains(grid, positions, jnp.zeros(3), lo, hi, cam, weights,
                                  which=(name,))
        np.testing.assert_array_equal(np.asarray(getattr(alone, name)),
                                      np.asarray(getattr(every, name)))
        assert all(getattr(alone, other) is None
                   for other in voxels.ViewGains._fields if other != name)


@pytest.mark.parametrize("which", [(), ("entropy", "entropy"), ("occupancy",)])
def test_a_bad_which_is_named(which):
    grid = voxels.empty_grid(np.zeros(3), size=4, extent=0.3)
    cam = voxels.depth_camera(Intrinsics().scaled(0.05))
    with pytest.raises(ValueError, match="view_gains.which"):
        voxels.view_gains(grid, jnp.ones((2, 3)), jnp.zeros(3), jnp.full(3, -0.1),
                          jnp.full(3, 0.1), cam, jnp.zeros(64), which=which)
