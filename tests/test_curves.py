"""Curves: values, derivatives and break points against closed forms, scipy's cubic
splines, and the sphere's great circles."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.interpolate

import jaxroll as jr
from jaxroll import curves

FLOAT64 = jnp.zeros(()).dtype == jnp.float64

TOL = 1e-12 if FLOAT64 else 1e-5
TOL9 = 1e-9 if FLOAT64 else 2e-4  # derivatives, integrated geodesics


_deriv = eqx.filter_jit(lambda c, t: c.derivative(t))
_at = eqx.filter_jit(lambda c, t: c(t))
_at_many = eqx.filter_jit(lambda c, ts: jax.vmap(c)(ts))


def deriv(curve, t):
    return np.asarray(_deriv(curve, jnp.asarray(t, dtype=jnp.result_type(float))))


def at(curve, t):
    return np.asarray(_at(curve, jnp.asarray(t, dtype=jnp.result_type(float))))


def test_polyline_vertices_segments_and_corners():
    v = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0], [-1.0, 2.0]])
    c = curves.Polyline(v)
    knots = np.linspace(0, 1, 4)
    np.testing.assert_allclose(c.jump_ts, knots[1:-1])
    for k, t in enumerate(knots):
        np.testing.assert_allclose(at(c, t), v[k], atol=TOL)
    # constant chart velocity on each segment; the right derivative at a corner
    for k in range(3):
        expected = (v[k + 1] - v[k]) * 3
        for t in (knots[k], 0.5 * (knots[k] + knots[k + 1])):
            np.testing.assert_allclose(deriv(c, t), expected, atol=TOL9)
    # just before a corner the solver sees the previous segment
    dtype = np.dtype(jnp.result_type(float))
    before = np.nextafter(dtype.type(knots[1]), dtype.type(0))
    np.testing.assert_allclose(deriv(c, before), (v[1] - v[0]) * 3, atol=TOL9)
    np.testing.assert_allclose(float(c.chart_length()), 1 + 2 + 2, atol=TOL)


def test_polyline_custom_knots_and_errors():
    c = curves.Polyline(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), [0, 0.25, 1])
    np.testing.assert_allclose(at(c, 0.125), [0.5, 0.0], atol=TOL)
    np.testing.assert_allclose(deriv(c, 0.5), [0.0, 1 / 0.75], atol=TOL9)
    with pytest.raises(ValueError, match="increasing times from 0 to 1"):
        curves.Polyline(np.zeros((3, 2)), [0, 0.5, 0.4])
    with pytest.raises(ValueError, match=r"shape \(n, 2\)"):
        curves.Polyline(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="jax.vmap"):
        curves.Polyline(np.zeros((4, 6, 2)))


def test_arc_and_circle_closed_forms():
    a = curves.Arc([1.0, -1.0], 2.0, 0.5, -1.0)
    for t in (0.0, 0.3, 1.0):
        ang = 0.5 - 1.5 * t
        np.testing.assert_allclose(
            at(a, t), [1 + 2 * np.cos(ang), -1 + 2 * np.sin(ang)], atol=TOL
        )
    c = curves.Circle([0.0, 0.0], 1.5, phase=0.3)
    np.testing.assert_allclose(at(c, 0.0), at(c, 1.0), atol=TOL)
    ts = np.linspace(0, 1, 401)[:-1]
    q = np.stack([at(c, t) for t in ts[::20]])
    assert np.all(np.abs(np.linalg.norm(q, axis=1) - 1.5) < TOL)
    # counter-clockwise: positive shoelace area pi r^2
    q = np.asarray(_at_many(c, jnp.asarray(ts)))
    area = 0.5 * np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1])
    np.testing.assert_allclose(area, np.pi * 1.5**2, rtol=1e-3)
    cw = curves.Circle([0.0, 0.0], 1.5, clockwise=True)
    np.testing.assert_allclose(deriv(cw, 0.0), [0.0, -2 * np.pi * 1.5], atol=TOL9)


def test_fourier_loop_starts_closes_and_differentiates():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(3, 2)), rng.normal(size=(3, 2))
    c = curves.FourierLoop([0.2, -0.4], a, b)
    np.testing.assert_allclose(at(c, 0.0), [0.2, -0.4], atol=TOL)
    np.testing.assert_allclose(at(c, 1.0), [0.2, -0.4], atol=TOL9)
    t = 0.37
    k = np.arange(1, 4)
    expected = (
        -(2 * np.pi * k * np.sin(2 * np.pi * k * t)) @ a
        + (2 * np.pi * k * np.cos(2 * np.pi * k * t)) @ b
    )
    np.testing.assert_allclose(deriv(c, t), expected, atol=TOL9)
    with pytest.raises(ValueError, match="same shape"):
        curves.FourierLoop([0.0, 0.0], a, b[:2])


@pytest.mark.parametrize("closed", [False, True])
def test_spline_matches_scipy(closed):
    rng = np.random.default_rng(2)
    p = rng.normal(size=(7, 2))
    if closed:
        p[-1] = p[0]
    s = curves.Spline(p, closed=closed)
    ref = scipy.interpolate.CubicSpline(
        np.linspace(0, 1, 7), p, bc_type="periodic" if closed else "natural"
    )
    ts = np.linspace(0, 1, 23)
    got = np.asarray(_at_many(s, jnp.asarray(ts)))
    np.testing.assert_allclose(got, ref(ts), atol=1e-10 if FLOAT64 else 1e-4)
    dgot = np.stack([deriv(s, t) for t in (0.05, 0.5, 0.93)])
    np.testing.assert_allclose(
        dgot, ref((0.05, 0.5, 0.93), 1), atol=1e-9 if FLOAT64 else 1e-3
    )
    np.testing.assert_allclose(s.jump_ts, np.linspace(0, 1, 7)[1:-1])


@pytest.mark.skipif(not FLOAT64, reason="finite differences need float64")
def test_spline_gradient_wrt_points():
    p = jnp.asarray(np.random.default_rng(3).normal(size=(6, 2)))
    f = lambda p: jnp.sum(curves.Spline(p)(jnp.asarray(0.41)) ** 2)
    f = jax.jit(f)
    g = np.asarray(jax.jit(jax.grad(f))(p))
    eps = 1e-6
    fd = np.zeros_like(g)
    for i in range(6):
        for j in range(2):
            e = np.zeros((6, 2))
            e[i, j] = eps
            fd[i, j] = (f(p + e) - f(p - e)) / (2 * eps)
    np.testing.assert_allclose(g, fd, atol=1e-7)


def test_geodesic_plane_is_a_line():
    g = curves.Geodesic(jr.Plane(), [1.0, 2.0], 0.3, 2.0)
    np.testing.assert_allclose(at(g, 0.5), [1 + np.cos(0.3), 2 + np.sin(0.3)], atol=TOL)


def test_geodesic_sphere_is_a_great_circle_through_the_pole():
    s = jr.Sphere(2.0)
    # From the equator heading north (+u) in chart 0: passes the pole at length pi.
    g = curves.Geodesic(s, [0.0, 0.3], 0.0, 5.0)
    point = eqx.filter_jit(lambda g, t: g.point(s, 0, t))
    for t in (0.0, 0.2, 0.7, 1.0):
        p = np.asarray(point(g, jnp.asarray(t)))
        assert abs(np.linalg.norm(p) - 2.0) < TOL
        # distance from the start along the great circle
        start = np.asarray(s.embed(jnp.array([0.0, 0.3])))
        ang = np.arctan2(np.linalg.norm(np.cross(p, start)), p @ start)
        np.testing.assert_allclose(
            2.0 * ang, min(5.0 * t, 4 * np.pi - 5.0 * t), atol=1e-9
        )
    # chart coordinates describe the same point where the chart is regular
    q = at(g, 0.2)
    np.testing.assert_allclose(
        np.asarray(s.embed(jnp.asarray(q))),
        np.asarray(g.point(s, 0, jnp.asarray(0.2))),
        atol=TOL9,
    )


def test_geodesic_by_integration_matches_great_circle():
    # An Ellipsoid(1, 1, 1) is a unit sphere that takes the generic (diffrax) path.
    start, heading, length = jnp.array([0.2, -0.4]), 0.7, 1.3
    closed = curves.Geodesic(jr.Sphere(1.0), start, heading, length)
    generic = curves.Geodesic(jr.Ellipsoid(1.0, 1.0, 1.0), start, heading, length)
    assert generic.solution is not None and closed.solution is None
    for t in (0.3, 1.0):
        np.testing.assert_allclose(at(generic, t), at(closed, t), atol=TOL9)
    np.testing.assert_allclose(
        float(generic.end_heading()), float(closed.end_heading()), atol=TOL9
    )


def test_geodesic_on_ellipsoid_has_constant_speed_and_normal_acceleration():
    e = jr.Ellipsoid(1.0, 1.5, 0.7)
    g = curves.Geodesic(e, [0.3, 0.2], 1.1, 1.7)
    f = lambda t: e.embed(g(t))
    for t in (0.1, 0.5, 0.9):
        t = jnp.asarray(t)
        vel = jax.jvp(f, (t,), (jnp.ones(()),))[1]
        acc = jax.jvp(
            lambda t: jax.jvp(f, (t,), (jnp.ones(()),))[1], (t,), (jnp.ones(()),)
        )[1]
        np.testing.assert_allclose(
            float(jnp.linalg.norm(vel)), 1.7, rtol=1e-7 if FLOAT64 else 1e-4
        )
        jac = jax.jacfwd(e.embed)(g(t))
        np.testing.assert_allclose(
            np.asarray(jac.T @ acc), 0.0, atol=1e-5 if FLOAT64 else 1e-2
        )


def test_user_curve_params_and_errors():
    c = curves.UserCurve(lambda t, p: p[0] + t * p[1], (jnp.ones(2), jnp.arange(2.0)))
    np.testing.assert_allclose(at(c, 0.5), [1.0, 1.5], atol=TOL)
    assert curves.as_curve(c) is c
    bare = curves.as_curve(lambda t: jnp.stack([t, t**2]))
    np.testing.assert_allclose(deriv(bare, 0.5), [1.0, 1.0], atol=TOL)

    def branchy(t):
        if t > 0.5:
            return jnp.stack([t, t])
        return jnp.stack([t, -t])

    with pytest.raises(TypeError, match="could not be traced"):
        curves.UserCurve(branchy)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        curves.UserCurve(lambda t: jnp.stack([t, t, t]))
    with pytest.raises(TypeError, match="Expected a curve"):
        curves.as_curve(3.0)
    with pytest.raises(ValueError, match="strictly inside"):
        curves.UserCurve(lambda t: jnp.stack([t, t]), jump_ts=[0.0])


def test_curves_vmap_over_parameters():
    v = jnp.asarray(np.random.default_rng(4).normal(size=(5, 4, 2)))
    batch = eqx.filter_vmap(curves.Polyline)(v)
    out = eqx.filter_vmap(lambda c: c(jnp.asarray(0.5)))(batch)
    np.testing.assert_allclose(np.asarray(out), 0.5 * (v[:, 1] + v[:, 2]), atol=TOL)


# ----------------------------------------------------------------- geodesic circles


@pytest.mark.skipif(not FLOAT64, reason="holonomy tolerances are float64")
def test_geodesic_circle_holonomy_closed_form():
    # -2 pi (1 - cos r) on the unit ball (Proposition 4.2) counter-clockwise seen
    # from outside, +that clockwise, in either chart (chart 1 has orientation -1)
    ball = jr.Sphere(1.0)
    pair = jr.ContactPair(ball, jr.Plane())
    expected = -2 * np.pi * (1 - np.cos(0.5))
    np.testing.assert_allclose(expected, -0.769171448, atol=1e-9)

    @eqx.filter_jit
    def run(loop):
        p0 = jr.Config(
            jnp.concatenate([loop(jnp.zeros(())), jnp.zeros(3)]), (loop.chart, 0)
        )
        dpsi = jr.holonomy(pair, p0, loop, rtol=1e-12, atol=1e-12)
        return dpsi, jr.curvature_integral(ball, loop, loop.chart)

    center = jnp.asarray([0.3, -0.2])
    for chart, clockwise, sign in ((0, False, 1.0), (1, True, -1.0)):
        loop = curves.GeodesicCircle(ball, center, 0.5, chart, clockwise)
        assert loop.closed_form
        dpsi, k = run(loop)
        np.testing.assert_allclose(float(dpsi), sign * expected, atol=1e-9)
        np.testing.assert_allclose(float(k), -sign * expected, atol=1e-9)
        np.testing.assert_allclose(
            float(loop.enclosed_curvature()), -sign * expected, atol=1e-15
        )
    # every point at geodesic distance 0.5 from the centre, on a ball of radius 2
    big = jr.Sphere(2.0)
    loop = curves.GeodesicCircle(big, center, 0.5, 1)
    pts = np.asarray(_at_many(loop, jnp.linspace(0, 1, 9)))
    c = np.asarray(big.embed(center, 1))
    x = np.asarray(jax.vmap(lambda q: big.embed(q, 1))(jnp.asarray(pts)))
    np.testing.assert_allclose(2 * np.arccos(x @ c / 4), 0.5, atol=1e-12)
    np.testing.assert_allclose(pts[0], pts[-1], atol=1e-12)


def test_geodesic_circle_is_the_chart_ellipse_elsewhere():
    # on the plane (M = I) the chart circle; on an ellipsoid q0 + r M^-1 (cos, sin)
    plane = curves.GeodesicCircle(jr.Plane(), [0.5, 1.0], 0.3)
    assert not plane.closed_form and plane.enclosed_curvature() is None
    ts = jnp.linspace(0, 1, 7)
    np.testing.assert_allclose(
        _at_many(plane, ts), _at_many(curves.Circle([0.5, 1.0], 0.3), ts), atol=TOL
    )
    e = jr.Ellipsoid(1.0, 2.0, 3.0)
    q0 = jnp.asarray([0.2, 0.1])
    loop = curves.GeodesicCircle(e, q0, 1e-4, clockwise=True)

    @eqx.filter_jit
    def motion(loop, t):
        x = lambda t: e.embed(loop(t), 0)
        return jax.jacfwd(x)(t), jax.jacfwd(jax.jacfwd(x))(t)

    v, a = (np.asarray(x) for x in motion(loop, jnp.asarray(0.3)))
    # to first order the chart velocity maps to a speed of 2 pi r in R^3
    np.testing.assert_allclose(np.linalg.norm(v), 2 * np.pi * 1e-4, rtol=1e-3)
    # clockwise seen from outside: the velocity turns negatively about the outward
    # normal
    n = np.asarray(jr.geometry(e, q0).normal)
    assert np.dot(np.cross(v, a), n) < 0
