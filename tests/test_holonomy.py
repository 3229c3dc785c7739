"""Holonomy (Proposition 4.2, MATH.md section 6) against the closed form for small
circles and against Gauss-Bonnet quadrature; the quadrature against a grid count."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import raises_structure
from matplotlib.path import Path

import jaxroll as jr
from jaxroll import curves

FLOAT64 = jnp.zeros(()).dtype == jnp.float64
pytestmark = pytest.mark.skipif(not FLOAT64, reason="holonomy tolerances are float64")

TIGHT = dict(rtol=1e-12, atol=1e-12)
BALL = jr.Sphere(1.0)
BALL_PLANE = jr.ContactPair(BALL, jr.Plane())


def small_circle(t, params):
    """Geodesic circle of radius r, counter-clockwise seen from outside, in chart
    coordinates of `chart` (0 or 1, a float param): around (1, 0, 0), the centre of
    chart 0, or around (-1, 0, 0), the centre of chart 1 (orientation -1)."""
    r, chart = params
    first = chart == 0
    P = jnp.where(first, jnp.array([1.0, 0.0, 0.0]), jnp.array([-1.0, 0.0, 0.0]))
    x = jnp.where(first, jnp.array([0.0, 0.0, 1.0]), jnp.array([0.0, 1.0, 0.0]))
    y = jnp.cross(P, x)  # the Gaussian frame (x, y, n = P) of that chart at P
    a = 2 * jnp.pi * t
    pt = jnp.cos(r) * P + jnp.sin(r) * (jnp.cos(a) * x + jnp.sin(a) * y)
    return jnp.where(first, BALL.inverse(pt, 0), BALL.inverse(pt, 1))


@pytest.fixture(scope="module")
def circle_holonomy():
    @jax.jit
    def run(r):
        out = []
        for chart in (0, 1):
            loop = curves.UserCurve(small_circle, (r, jnp.asarray(float(chart))))
            q0 = loop(jnp.zeros(()))
            p0 = jr.Config(jnp.concatenate([q0, jnp.zeros(3)]), (chart, 0))
            dpsi = jr.holonomy(BALL_PLANE, p0, loop, **TIGHT)
            k = jr.curvature_integral(BALL, loop, chart)
            out.append((dpsi, k))
        traj = jr.lift(BALL_PLANE, p0, loop, "obj1", n_save=1, **TIGHT)
        return out, traj.final_state[2:4]

    return run


@pytest.mark.parametrize(
    ("r", "expected"), [(0.2, -0.125245385), (0.5, -0.769171448), (1.0, -2.888365798)]
)
def test_small_circle_holonomy(circle_holonomy, r, expected):
    closed_form = -2 * np.pi * (1 - np.cos(r))
    np.testing.assert_allclose(closed_form, expected, atol=1e-9)
    out, u2_end = circle_holonomy(r)
    for dpsi, k in out:
        np.testing.assert_allclose(float(dpsi), closed_form, atol=1e-9)
        # Gauss-Bonnet, in either chart (chart 1 has orientation -1)
        np.testing.assert_allclose(float(k), -closed_form, atol=1e-9)
    # the plane trace of the loop is not closed
    assert np.linalg.norm(np.asarray(u2_end)) > 1e-2


def test_open_loop_is_refused():
    """A loop that does not close on its body has no holonomy: `psi(1) - psi(0)`
    would be returned silently. It raises (eagerly and under jit) with
    `RESULTS.not_closed`'s message, or gives NaN with `throw=False`; the same loop
    closed still gives the closed form -2 pi (1 - cos r)."""
    r = 0.5

    def part_of_circle(t, params):  # the first `fraction` of the circle
        radius, chart, fraction = params
        return small_circle(fraction * t, (radius, chart))

    # one function for both curves, so the closed and the open loop share each
    # program (the closing check is a value in it, not a trace-time decision)
    closed, arc = (
        curves.UserCurve(part_of_circle, tuple(map(jnp.asarray, (r, 0.0, fraction))))
        for fraction in (1.0, 0.9)
    )
    p0 = jr.Config(jnp.concatenate([closed(jnp.zeros(())), jnp.zeros(3)]))
    holonomy = eqx.filter_jit(
        lambda loop, throw: jr.holonomy(BALL_PLANE, p0, loop, throw=throw, **TIGHT)
    )
    message = jr.RESULTS[jr.RESULTS.not_closed]
    assert message.startswith("The loop does not close on its body")
    with pytest.raises(eqx.EquinoxRuntimeError, match="holonomy: The loop does not"):
        jax.block_until_ready(holonomy(arc, True))
    assert np.isnan(float(holonomy(arc, False)))
    closed_form = -2 * np.pi * (1 - np.cos(r))
    np.testing.assert_allclose(float(holonomy(closed, True)), closed_form, atol=1e-9)
    np.testing.assert_allclose(float(holonomy(closed, False)), closed_form, atol=1e-9)
    # an open polyline on the plane (the loop given on obj2), eagerly
    line = curves.Polyline(jnp.array([[0.0, 0.0], [0.4, 0.1]]))
    with pytest.raises(eqx.EquinoxRuntimeError, match="does not close on its body"):
        jr.holonomy(BALL_PLANE, jnp.zeros(5), line, "obj2")


def test_curvature_integral_matches_a_grid_count():
    e = jr.Ellipsoid(1.0, 1.4, 0.8)
    loop = curves.FourierLoop(
        [0.1, 0.3], [[0.4, 0.1], [0.05, 0.0]], [[0.0, 0.6], [0.1, -0.1]]
    )
    k = float(eqx.filter_jit(jr.curvature_integral)(e, loop, 0))
    ts = np.linspace(0, 1, 2001)
    boundary = np.asarray(eqx.filter_jit(lambda c: jax.vmap(c)(jnp.asarray(ts)))(loop))
    lo, hi = boundary.min(0), boundary.max(0)
    n = 500
    us = lo[0] + (np.arange(n) + 0.5) * (hi[0] - lo[0]) / n
    vs = lo[1] + (np.arange(n) + 0.5) * (hi[1] - lo[1]) / n
    grid = np.stack(np.meshgrid(us, vs, indexing="ij"), -1).reshape(-1, 2)
    inside = Path(boundary).contains_points(grid)

    @jax.jit
    def density(q):
        g = jax.vmap(lambda q: jr.geometry(e, q))(q)
        return jax.vmap(lambda K, M: jnp.linalg.det(K) * jnp.linalg.det(M))(
            g.curvature, g.metric
        )

    cell = (hi[0] - lo[0]) * (hi[1] - lo[1]) / n**2
    grid_value = float(np.sum(np.asarray(density(jnp.asarray(grid[inside])))) * cell)
    np.testing.assert_allclose(k, grid_value, rtol=3e-3)
    # traversed the other way, the integral changes sign
    rev = curves.UserCurve(lambda t: loop(1.0 - t))
    np.testing.assert_allclose(
        float(eqx.filter_jit(jr.curvature_integral)(e, rev, 0)), -k, rtol=1e-10
    )


def test_plane_has_no_curvature():
    loop = curves.Circle([0.0, 0.0], 2.0)
    assert (
        abs(float(eqx.filter_jit(jr.curvature_integral)(jr.Plane(), loop, 0))) < 1e-14
    )
    with raises_structure(TypeError, match="expected a surface"):
        jr.curvature_integral(loop, loop)


@pytest.mark.slow
def test_ellipsoid_holonomy_is_minus_the_curvature_integral():
    e = jr.Ellipsoid(1.0, 0.7, 1.3)
    pair = jr.ContactPair(e, jr.Plane())
    loop = curves.FourierLoop([0.2, -0.1], [[0.3, -0.2]], [[0.1, 0.5]])
    p0 = jnp.array([0.2, -0.1, 0.0, 0.0, 0.4])

    @jax.jit
    def run():
        return jr.holonomy(pair, p0, loop, **TIGHT), jr.curvature_integral(e, loop)

    dpsi, k = run()
    np.testing.assert_allclose(float(dpsi), -float(k), atol=1e-9)


@pytest.mark.slow
def test_equal_balls_have_no_holonomy():
    """Two equal balls roll as mirror images: the trace on obj2 closes too and
    delta psi = -int k1 dA1 + int k2 dA2 = 0 (the distribution is integrable)."""
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(1.0))
    loop = curves.FourierLoop([0.3, 0.2], [[0.4, -0.1]], [[0.2, 0.5]])
    p0 = jnp.array([0.3, 0.2, -0.1, 0.4, 0.7])

    @jax.jit
    def run():
        traj = jr.lift(pair, p0, loop, "obj1", n_save=1, **TIGHT)
        return traj.final_state, traj.final_charts, jr.holonomy(pair, p0, loop, **TIGHT)

    final, charts, dpsi = run()
    end = jr.rechart(pair, jr.Config(final, charts), (0, 0))
    np.testing.assert_allclose(np.asarray(end.u2), np.asarray(p0[2:4]), atol=1e-9)
    np.testing.assert_allclose(float(dpsi), 0.0, atol=1e-9)


def test_holonomy_report_geodesic_circle():
    # The plane trace of a geodesic circle of radius r on the unit ball is an arc of
    # the same geodesic curvature cot r (radius tan r) and length 2 pi sin r, so its
    # ends are 2 tan r |sin(pi cos r)| apart.
    r = 0.5
    loop = curves.GeodesicCircle(BALL, jnp.zeros(2), r)
    p0 = jr.Config(jnp.concatenate([loop(jnp.zeros(())), jnp.zeros(3)]))
    rep = eqx.filter_jit(jr.holonomy_report)(BALL_PLANE, p0, loop, **TIGHT)
    assert rep.result == jr.RESULTS.successful
    expected = -2 * np.pi * (1 - np.cos(r))
    np.testing.assert_allclose(float(rep.delta_psi), expected, atol=1e-9)
    np.testing.assert_allclose(float(rep.gauss_bonnet), expected, atol=1e-9)
    np.testing.assert_allclose(float(rep.curvature_integral), -expected, atol=1e-9)
    gap = 2 * np.tan(r) * abs(np.sin(np.pi * np.cos(r)))
    np.testing.assert_allclose(float(rep.trace_gap), gap, atol=1e-9)
    np.testing.assert_allclose(
        float(rep.rolled_length), 2 * np.pi * np.sin(r), atol=1e-9
    )
