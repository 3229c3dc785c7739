"""`jr.rank_sweep`'s zoom: a drop between grid points located to floating-point
resolution, with the rank at the drop itself (the paper's Example 3.2)."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxroll as jr

FLOAT64 = jnp.zeros(()).dtype == jnp.float64


def ball_on_ball(r):
    return jr.ContactPair(jr.Sphere(1.0), jr.Sphere(r))


@pytest.mark.skipif(not FLOAT64, reason="float64 tolerances")
def test_zoom_locates_rho_one_from_five_points():
    grid = jnp.linspace(0.2, 3.0, 5)  # 0.2, 0.9, 1.6, 2.3, 3: 1 is 0.1 from a point
    rep = jr.rank_sweep(ball_on_ball, grid)
    # the grid alone sees rank 5 everywhere
    assert rep.rank == 5 and np.all(rep.generic_ranks == 5)
    assert rep.drop_params.shape == (1,)
    assert abs(rep.drop_params[0] - 1.0) < 1e-6
    # equal balls: the 2-dimensional leaf of Example 3.2, not an intermediate rank
    # read at a parameter close to 1
    assert rep.drop_ranks[0] == 2
    assert rep.drop_measure[0] < 1e-12
