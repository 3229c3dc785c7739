"""Lifts of contact curves (MATH.md sections 2, 5 and 7), each against something
independent: closed-form rotations of the rolling ball, great circles, the pose check
(no slip, no spin) by finite differences, the lift given on the other body,
convergence orders, one-at-a-time solves, finite differences of gradients."""

import os
import subprocess
import sys
import textwrap

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

import jaxroll as jr
from jaxroll import curves

FLOAT64 = jnp.zeros(()).dtype == jnp.float64
pytestmark = pytest.mark.skipif(not FLOAT64, reason="lift tolerances are float64")

TIGHT = dict(rtol=1e-12, atol=1e-12)
HALF_PI = np.pi / 2
BALL_PLANE = jr.ContactPair(jr.Sphere(1.0), jr.Plane())


# ---------------------------------------------------------------- references


def rodrigues(axis, angle):
    k = np.array(
        [[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]
    )
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def rolled_rotation(R, vertices, radius=1.0):
    """The ball's orientation after rolling straight from vertex to vertex: each
    segment of length s in direction d rotates it by s/r about e_z x d."""
    for a, b in zip(vertices[:-1], vertices[1:], strict=True):
        d = np.r_[b - a, 0.0]
        s = np.linalg.norm(d)
        if s > 0:
            R = rodrigues(np.cross([0, 0, 1.0], d) / s, s / radius) @ R
    return R


@eqx.filter_jit
def frame_and_point(surface, q, chart):
    return jr.geometry(surface, q, chart).frame, surface.embed(q, chart)


def ball_point(traj, i=-1):
    """Unit vector of the contact point on the ball (its body frame) at save i."""
    p = traj.states[i] if i is not None else traj.final_state
    c = traj.charts[i] if i is not None else traj.final_charts
    return np.asarray(frame_and_point(BALL_PLANE.obj1, p[:2], c[0])[1])


def arc_between(p, q):
    return np.arctan2(np.linalg.norm(np.cross(p, q)), np.dot(p, q))


def transported_psi_change(traj):
    """Change of psi measured against the ball frame parallel-transported along the
    great circle from the start to the end contact point (chart independent: the end
    point of Lemma 4.1 is a pole of chart 0)."""
    R0, R1 = np.asarray(traj.poses[0, :3, :3]), np.asarray(traj.poses[-1, :3, :3])
    p, q = ball_point(traj, 0), ball_point(traj, None)
    axis = np.cross(p, q)
    axis /= np.linalg.norm(axis)
    T = rodrigues(axis, arc_between(p, q))
    F0 = np.asarray(
        jr.geometry(BALL_PLANE.obj1, traj.states[0, :2], int(traj.charts[0, 0])).frame
    )
    x_t = T @ F0[:, 0]
    y_t = np.cross(q, x_t)
    e0 = R0.T @ np.array([1.0, 0, 0])
    e1 = R1.T @ np.array([1.0, 0, 0])
    psi0 = np.arctan2(-e0 @ F0[:, 1], e0 @ F0[:, 0])
    psi1 = np.arctan2(-e1 @ y_t, e1 @ x_t)
    return wrap(psi1 - psi0)


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# ------------------------------------------------------------------ fixtures

POSE_T = np.linspace(0.05, 0.95, 7)
POSE_H = 1e-5
FOURIER_TS = jnp.asarray(
    np.sort(np.concatenate([POSE_T - POSE_H, POSE_T, POSE_T + POSE_H]))
)


@pytest.fixture(scope="module")
def polygon_lift():
    """Ball on plane along a 5-vertex plane polygon from p0 (chart-aware)."""

    @eqx.filter_jit
    def run(vertices, p0):
        return jr.lift(BALL_PLANE, p0, curves.Polyline(vertices), n_save=9, **TIGHT)

    return run


@pytest.fixture(scope="module")
def fourier_lift():
    """Ball on plane along a closed Fourier loop; batched and solo; throw=False."""

    def one(a, b, p0, ts=FOURIER_TS):
        loop = curves.FourierLoop(p0.coords[2:4], a, b)
        return jr.lift(BALL_PLANE, p0, loop, ts=ts, throw=False, **TIGHT)

    batched = eqx.filter_vmap(one, in_axes=(0, 0, 0, None))
    solo, batched = eqx.filter_jit(one), eqx.filter_jit(batched)
    return solo, lambda a, b, p0: batched(a, b, p0, FOURIER_TS)


def step2b_x(l):
    return scipy.optimize.brentq(
        lambda x: 2 * x - 2 * np.arctan(2 * x / np.pi) - l, 1e-9, HALF_PI
    )


def step2b_polygon(l):
    x = step2b_x(l)
    A, B, C = np.zeros(2), np.array([x, 0.0]), np.array([x, HALF_PI])
    D = 2 * np.dot(B, C) / np.dot(C, C) * C - B  # mirror image of B in the line AC
    return np.stack([A, B, C, D, A])


# ----------------------------------------------------------- MATH.md section 7


def test_lemma_4_1_square_through_the_pole(polygon_lift):
    h = HALF_PI
    square = np.array([[0, 0], [h, 0], [h, h], [0, h], [0, 0.0]])
    traj = polygon_lift(jnp.asarray(square), jnp.zeros(5))
    assert traj.result == jr.RESULTS.successful
    # the first side ends exactly on the pole of chart 0: the lift used chart 1
    assert np.any(np.asarray(traj.charts)[:, 0] == 1)
    R0 = np.asarray(traj.poses[0, :3, :3])
    R1 = np.asarray(traj.poses[-1, :3, :3])
    np.testing.assert_allclose(R1, rolled_rotation(R0, square), atol=1e-9)
    start, end = ball_point(traj, 0), ball_point(traj, None)
    np.testing.assert_allclose(arc_between(start, end), np.pi / 2, atol=1e-9)
    # the end point is the pole of chart 0; psi changes by pi/2 against the frame
    # carried along the great circle (chart 0's frame along its meridian v = 0)
    np.testing.assert_allclose(transported_psi_change(traj), np.pi / 2, atol=1e-9)
    np.testing.assert_allclose(
        np.asarray(BALL_PLANE.obj1.embed(traj.final_state[:2], traj.final_charts[0])),
        [0, 0, 1.0],
        atol=1e-9,
    )
    np.testing.assert_allclose(np.asarray(traj.final_state[2:4]), 0.0, atol=1e-12)
    np.testing.assert_allclose(float(traj.rolled_length), 2 * np.pi, atol=1e-9)


def test_straight_line_of_length_3_heading_north(polygon_lift):
    line = np.stack([np.linspace(0, 3, 5), np.zeros(5)], 1)
    traj = polygon_lift(jnp.asarray(line), jnp.zeros(5))
    start, end = ball_point(traj, 0), ball_point(traj, None)
    np.testing.assert_allclose(arc_between(start, end), 3.0, atol=1e-9)
    np.testing.assert_allclose(
        np.asarray(traj.poses[-1, :3, :3]),
        rolled_rotation(np.asarray(traj.poses[0, :3, :3]), line),
        atol=1e-9,
    )
    # every saved state lies inside its chart's domain
    for q, c in zip(
        np.asarray(traj.states[:, :2]), np.asarray(traj.charts[:, 0]), strict=True
    ):
        assert float(BALL_PLANE.obj1.edge_distance(jnp.asarray(q), int(c))) > 0


@pytest.mark.parametrize(
    ("l", "x"), [(0.3, 0.398379), (0.7, 0.842114), (1.2, 1.286058)]
)
def test_step_2b_polygon_moves_contact_by_l(polygon_lift, l, x):
    np.testing.assert_allclose(step2b_x(l), x, atol=1e-6)
    poly = step2b_polygon(l)
    traj = polygon_lift(jnp.asarray(poly), jnp.zeros(5))
    # the plane trace closes, and the contact point on the ball moved by l
    np.testing.assert_allclose(np.asarray(traj.final_state[2:4]), 0.0, atol=1e-12)
    start, end = ball_point(traj, 0), ball_point(traj, None)
    np.testing.assert_allclose(arc_between(start, end), l, atol=1e-9)
    np.testing.assert_allclose(
        np.asarray(traj.poses[-1, :3, :3]),
        rolled_rotation(np.asarray(traj.poses[0, :3, :3]), poly),
        atol=1e-9,
    )


def test_curve_must_start_at_p0(polygon_lift):
    square = jnp.asarray([[0.5, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.0]])
    with pytest.raises(Exception, match="does not start at p0"):
        polygon_lift(square, jnp.zeros(5))


# ----------------------------------------------------------------- pose check


def pose_check(pair, traj_of_ts, t_centers, h=POSE_H):
    """Finite-difference slip, normal spin and rolling inputs along a lift.

    `traj_of_ts(ts)` lifts with save times ts. Returns max |slip|, max |normal spin|,
    max |omega - commanded|."""
    ts = np.sort(np.concatenate([t_centers - h, t_centers, t_centers + h]))
    traj = traj_of_ts(jnp.asarray(ts))
    assert traj.result == jr.RESULTS.successful
    g = np.asarray(traj.poses).reshape(len(t_centers), 3, 4, 4)
    states = np.asarray(traj.states).reshape(len(t_centers), 3, 5)[:, 1]
    charts = np.asarray(traj.charts).reshape(len(t_centers), 3, 2)[:, 1]
    omega = np.asarray(traj.omega).reshape(len(t_centers), 3, 2)[:, 1]
    slip = spin = om_err = 0.0
    for k in range(len(t_centers)):
        R = g[k, 1, :3, :3]
        dR = (g[k, 2, :3, :3] - g[k, 0, :3, :3]) / (2 * h)
        do = (g[k, 2, :3, 3] - g[k, 0, :3, 3]) / (2 * h)
        F1, c1 = frame_and_point(
            pair.obj1, jnp.asarray(states[k, :2]), jnp.asarray(charts[k, 0])
        )
        F1, c1 = np.asarray(F1), np.asarray(c1)
        slip = max(slip, np.abs(dR @ c1 + do).max())
        W = dR @ R.T
        w = np.array([W[2, 1], W[0, 2], W[1, 0]])
        w1 = (R @ F1).T @ w  # components along x1, y1, n1
        spin = max(spin, abs(w1[2]))
        om_err = max(om_err, np.abs(w1[:2] - omega[k]).max())
    return slip, spin, om_err


def test_pose_check_ball_on_plane(fourier_lift):
    solo, _ = fourier_lift
    a = jnp.asarray([[0.6, -0.3], [0.1, 0.25]])
    b = jnp.asarray([[0.2, 0.7], [-0.3, 0.1]])
    p0 = jr.Config(jnp.array([0.3, -0.2, 0.1, 0.4, 0.5]))
    slip, spin, om = pose_check(BALL_PLANE, lambda ts: solo(a, b, p0, ts), POSE_T)
    assert slip < 1e-6 and spin < 1e-6 and om < 1e-6


def test_pose_check_ball_on_ball_curve_on_obj1():
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))
    p0 = jr.Config(jnp.array([0.2, 0.1, -0.3, 0.4, 0.7]))
    loop = curves.Circle([0.2 - 0.5, 0.1], 0.5)  # through u1 = (0.2, 0.1)

    def run(ts):
        return eqx.filter_jit(jr.lift)(pair, p0, loop, "obj1", ts=ts, **TIGHT)

    slip, spin, om = pose_check(pair, run, np.linspace(0.05, 0.95, 5))
    assert slip < 1e-6 and spin < 1e-6 and om < 1e-6


@pytest.mark.slow
def test_pose_check_ellipsoid_on_plane():
    pair = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.5), jr.Plane())
    p0 = jr.Config(jnp.array([0.1, 0.2, 0.0, 0.0, 0.3]))
    loop = curves.FourierLoop([0.0, 0.0], [[0.8, 0.2]], [[-0.1, 0.9]])

    def run(ts):
        return eqx.filter_jit(jr.lift)(pair, p0, loop, ts=ts, **TIGHT)

    slip, spin, om = pose_check(pair, run, np.linspace(0.05, 0.95, 5))
    assert slip < 1e-6 and spin < 1e-6 and om < 1e-6


# ---------------------------------------------------- Corollary 4.1 both ways


@pytest.mark.slow
def test_latitude_circle_rolls_a_plane_circle_of_radius_tan_r():
    """A circle of geodesic radius r on the unit ball has geodesic curvature cot r, so
    its plane trace is an arc of radius tan r and length 2 pi sin r; lifting that arc
    on the plane gives back the same motion."""
    r = 0.6
    u = HALF_PI - r
    # counter-clockwise around the north pole of chart 0 seen from outside
    lat = curves.Polyline(jnp.asarray([[u, 0.0], [u, -np.pi], [u, -2 * np.pi]]))
    p0 = jr.Config(jnp.array([u, 0.0, 0.0, 0.0, 0.0]))
    ts = jnp.linspace(0.0, 1.0, 17)
    t1 = jax.jit(lambda: jr.lift(BALL_PLANE, p0, lat, "obj1", ts=ts, **TIGHT))()
    u2 = np.asarray(t1.states[:, 2:4])
    # circle through three trace points
    (x1, y1), (x2, y2), (x3, y3) = u2[0], u2[5], u2[11]
    A = np.array([[x2 - x1, y2 - y1], [x3 - x1, y3 - y1]])
    rhs = 0.5 * np.array([x2**2 - x1**2 + y2**2 - y1**2, x3**2 - x1**2 + y3**2 - y1**2])
    center = np.linalg.solve(A, rhs)
    np.testing.assert_allclose(
        np.linalg.norm(u2 - center, axis=1), np.tan(r), atol=1e-9
    )
    np.testing.assert_allclose(
        float(t1.rolled_length), 2 * np.pi * np.sin(r), atol=1e-9
    )
    rel = u2 - center
    a0 = np.arctan2(rel[0, 1], rel[0, 0])
    turn = np.sign(rel[0, 0] * rel[1, 1] - rel[0, 1] * rel[1, 0])
    arc = curves.Arc(center, np.tan(r), a0, a0 + turn * 2 * np.pi * np.cos(r))
    t2 = jax.jit(lambda: jr.lift(BALL_PLANE, p0, arc, ts=ts, **TIGHT))()
    np.testing.assert_allclose(np.asarray(t2.poses), np.asarray(t1.poses), atol=1e-9)


@pytest.mark.slow
def test_geodesic_on_obj1_rolls_a_geodesic_on_obj2():
    """Ball on ball: a great circle of length L on obj1 (through a pole of its chart)
    develops into a great circle of length L on obj2, and lifting that one on obj2
    gives back the same motion."""
    s1, s2 = jr.Sphere(1.0), jr.Sphere(2.0)
    pair = jr.ContactPair(s1, s2)
    L, h1, psi0 = 4.0, 0.0, 0.4
    u1, u2 = jnp.array([0.0, 0.3]), jnp.array([0.2, -0.5])
    p0 = jr.Config(jnp.concatenate([u1, u2, jnp.array([psi0])]))
    ts = jnp.linspace(0.0, 1.0, 9)
    g1 = curves.Geodesic(s1, u1, h1, L)
    t1 = eqx.filter_jit(jr.lift)(pair, p0, g1, "obj1", ts=ts, **TIGHT)
    assert np.any(np.asarray(t1.charts)[:, 0] == 1)  # the curve body changed chart
    x2 = np.asarray(jax.jit(jax.vmap(s2.embed))(t1.states[:, 2:4], t1.charts[:, 1]))
    start2 = x2[0] / 2.0
    for i, t in enumerate(np.asarray(ts)):
        ang = arc_between(start2, x2[i] / 2.0)
        np.testing.assert_allclose(2.0 * ang, min(L * t, 4 * np.pi - L * t), atol=1e-9)
    # heading on obj2: w2 = R_psi w1 (R_psi is an involution)
    c, s = np.cos(psi0), np.sin(psi0)
    w2 = np.array([[c, -s], [-s, -c]]) @ np.array([np.cos(h1), np.sin(h1)])
    g2 = curves.Geodesic(s2, u2, np.arctan2(w2[1], w2[0]), L)
    t2 = eqx.filter_jit(jr.lift)(pair, p0, g2, "obj2", ts=ts, **TIGHT)
    np.testing.assert_allclose(np.asarray(t2.poses), np.asarray(t1.poses), atol=1e-9)


# ---------------------------------------------------------- charts, batching


def test_results_do_not_depend_on_the_start_chart(fourier_lift):
    solo, _ = fourier_lift
    a = jnp.asarray([[0.9, -0.3], [0.1, 0.25]])
    b = jnp.asarray([[0.2, 1.1], [-0.3, 0.1]])
    p0 = jr.Config(jnp.array([0.3, 0.2, 0.0, 0.0, 0.1]))
    p1 = jr.rechart(BALL_PLANE, p0, (1, 0))
    assert int(p1.charts[0]) == 1
    np.testing.assert_allclose(
        np.asarray(BALL_PLANE.pose(p1)), np.asarray(BALL_PLANE.pose(p0)), atol=1e-13
    )
    ta, tb = solo(a, b, p0), solo(a, b, p1)
    np.testing.assert_allclose(np.asarray(ta.poses), np.asarray(tb.poses), atol=1e-10)


def test_batched_equals_one_at_a_time_and_isolates_bad_elements(fourier_lift):
    solo, batched = fourier_lift
    rng = np.random.default_rng(7)
    n = 5
    a = rng.normal(scale=0.5, size=(n, 2, 2))
    b = rng.normal(scale=0.5, size=(n, 2, 2))
    coords = np.zeros((n, 5))
    coords[:, 4] = rng.uniform(-np.pi, np.pi, n)
    coords[:, :2] = rng.uniform(-0.5, 0.5, (n, 2))
    a[3, 1, 0] = np.nan  # one bad element
    p0s = jr.Config(jnp.asarray(coords), jnp.zeros((n, 2), jnp.int32))
    tb = batched(jnp.asarray(a), jnp.asarray(b), p0s)
    codes = jr.result_name(tb.result)
    assert codes[3] == "nonfinite_input"
    assert np.all(np.isnan(np.asarray(tb.states[3])))
    for i in (0, 1, 2, 4):
        assert codes[i] == "successful"
        ts = solo(jnp.asarray(a[i]), jnp.asarray(b[i]), jr.Config(coords[i]))
        assert jr.result_name(ts.result) == codes[i]
        np.testing.assert_allclose(
            np.asarray(tb.states[i]), np.asarray(ts.states), atol=1e-12
        )
        np.testing.assert_array_equal(np.asarray(tb.charts[i]), np.asarray(ts.charts))
        np.testing.assert_allclose(
            np.asarray(tb.poses[i]), np.asarray(ts.poses), atol=1e-12
        )


def test_max_steps_is_a_result_code():
    sq = curves.Polyline(jnp.asarray([[0, 0], [1, 0], [1, 1], [0, 0.0]]))
    # The general route (a ball-plane polygon's default route is closed form).
    traj = eqx.filter_jit(jr.lift)(
        BALL_PLANE, jnp.zeros(5), sq, max_steps=3, throw=False, route="chart"
    )
    assert traj.result == jr.RESULTS.max_steps
    assert jr.result_name(traj.result) == "max_steps"
    assert "max_steps" in jr.result_message(traj.result)
    # rows after the failure are not silently finite-looking
    assert not np.all(np.isfinite(np.asarray(traj.states)))


def test_solver_codes_are_promoted_not_relabelled():
    """A diffrax failure the lift has no reading of keeps diffrax's name and message
    (it used to be reported as `chart_singular`), and `throw=True` raises with it."""
    sq = curves.Polyline(jnp.asarray([[0, 0], [1, 0], [1, 1], [0, 0.0]]))
    # steps of at least 0.1 cannot meet 1e-13: the controller gives up at dtmin
    controller = diffrax.PIDController(
        rtol=1e-13, atol=1e-13, dtmin=0.1, force_dtmin=False
    )
    lift = eqx.filter_jit(jr.lift)
    traj = lift(
        BALL_PLANE, jnp.zeros(5), sq, stepsize_controller=controller, throw=False
    )
    assert traj.result == jr.RESULTS.dt_min_reached
    assert traj.result != jr.RESULTS.chart_singular
    assert jr.result_name(traj.result) == "dt_min_reached"
    message = diffrax.RESULTS[diffrax.RESULTS.dt_min_reached]
    assert jr.result_message(traj.result) == message
    with pytest.raises(eqx.EquinoxRuntimeError, match="minimum step size was reached"):
        lift(BALL_PLANE, jnp.zeros(5), sq, stepsize_controller=controller)


@pytest.mark.slow
def test_leaving_a_single_chart_surface_is_reported():
    cap = jr.ParametricSurface(
        lambda q: jnp.stack([q[0], q[1], 0.5 * (q[0] ** 2 + q[1] ** 2)]),
        (-1.0, -1.0),
        (1.0, 1.0),
        flip_normal=True,
    )
    pair = jr.ContactPair(cap, jr.Plane())
    line = curves.Polyline(jnp.asarray([[0.0, 0.0], [5.0, 0.0]]))
    traj = eqx.filter_jit(jr.lift)(pair, jnp.zeros(5), line, throw=False)
    assert traj.result == jr.RESULTS.outside_domain


# ------------------------------------------------------------ accuracy, grads


@pytest.mark.slow
def test_fixed_step_convergence_order():
    # an open arc: a closed loop can show extra cancellation (superconvergence)
    loop = curves.Arc([0.0, -0.3], 0.3, HALF_PI, HALF_PI + 4.0)
    p0 = jnp.array([0.2, 0.1, 0.0, 0.0, 0.3])
    ref = eqx.filter_jit(
        lambda: jr.lift(BALL_PLANE, p0, loop, ts=jnp.ones(1), **TIGHT).poses[-1]
    )()
    ref = np.asarray(ref)
    # (Tsit5's small principal error constants give a slope near 6 at these steps, so
    # it is not used to check the order.)
    cases = (
        (diffrax.Bosh3(), 3, (8, 16, 32, 64), 0.3),
        (diffrax.Dopri5(), 5, (12, 16, 24, 32), 0.5),
    )
    for solver, order, ns, tol in cases:
        run = eqx.filter_jit(
            lambda dt, solver=solver: jr.lift(
                BALL_PLANE,
                p0,
                loop,
                solver=solver,
                dt0=dt,
                stepsize_controller=diffrax.ConstantStepSize(),
                ts=jnp.ones(1),
                max_steps=512,
            ).poses[-1]
        )
        errs = [np.abs(np.asarray(run(jnp.asarray(1.0 / n))) - ref).max() for n in ns]
        slope = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
        assert abs(slope - order) < tol, (order, slope, errs)


@pytest.mark.slow
def test_gradients_match_finite_differences():
    a0 = jnp.asarray([[0.5, -0.2]])
    b0 = jnp.asarray([[0.1, 0.6]])
    p0 = jnp.array([0.2, -0.1, 0.0, 0.0, 0.4])
    W = jnp.asarray(np.random.default_rng(5).normal(size=(4, 4)))

    def loss(a, b, radius):
        pair = jr.ContactPair(jr.Sphere(radius), jr.Plane())
        loop = curves.FourierLoop(jnp.zeros(2), a, b)
        traj = jr.lift(pair, p0, loop, ts=jnp.ones(1), **TIGHT)
        return jnp.sum(W * traj.poses[-1])

    f = jax.jit(loss)
    grads = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))(a0, b0, jnp.asarray(1.3))
    eps = 1e-6
    for which, x in ((0, a0), (1, b0)):
        for idx in np.ndindex(x.shape):
            e = jnp.zeros_like(x).at[idx].set(eps)
            args_p = [a0, b0, jnp.asarray(1.3)]
            args_m = [a0, b0, jnp.asarray(1.3)]
            args_p[which], args_m[which] = x + e, x - e
            fd = (f(*args_p) - f(*args_m)) / (2 * eps)
            np.testing.assert_allclose(
                float(grads[which][idx]), float(fd), rtol=1e-5, atol=1e-7
            )
    fd = (f(a0, b0, jnp.asarray(1.3 + eps)) - f(a0, b0, jnp.asarray(1.3 - eps))) / (
        2 * eps
    )
    np.testing.assert_allclose(float(grads[2]), float(fd), rtol=1e-5, atol=1e-7)


def test_forward_mode_jacobian_matches_reverse_and_finite_differences():
    """`adjoint=diffrax.ForwardMode()` makes `jax.jacfwd` work through the chart-
    switching solver; it equals reverse mode (one vector-Jacobian product, along a
    random cotangent: a whole `jax.jacrev` traced and compiled in 18-26 s here,
    the VJP in 12 s) and central differences (ball on a ball, a polyline on
    obj2)."""
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))
    p0 = jnp.array([0.2, -0.1, 0.1, 0.2, 0.4])
    W = jnp.asarray(np.random.default_rng(6).normal(size=(5,)))

    def end(x, adjoint):
        v = jnp.concatenate([p0[2:4][None], x.reshape(2, 2)], axis=0)
        traj = jr.lift(pair, p0, curves.Polyline(v), n_save=2, adjoint=adjoint, **TIGHT)
        return traj.final_state * W

    x0 = jnp.array([0.5, 0.6, 0.9, -0.3])
    fwd = jax.jit(jax.jacfwd(lambda x: end(x, diffrax.ForwardMode())))(x0)
    c = jnp.asarray(np.random.default_rng(7).normal(size=(5,)))
    vjp = jax.jit(lambda x: jax.vjp(lambda y: end(y, None), x)[1](c)[0])(x0)
    f = jax.jit(lambda x: end(x, None))
    eps = 1e-6
    fd = jnp.stack(
        [(f(x0 + eps * e) - f(x0 - eps * e)) / (2 * eps) for e in jnp.eye(4)], axis=1
    )
    np.testing.assert_allclose(
        np.asarray(c @ fwd), np.asarray(vjp), rtol=1e-9, atol=1e-10
    )
    np.testing.assert_allclose(np.asarray(fwd), np.asarray(fd), rtol=1e-5, atol=1e-7)


# ------------------------------------------------------------------ lift_many


def test_lift_many_chunks_balances_and_restores_order(fourier_lift):
    _, batched = fourier_lift
    rng = np.random.default_rng(11)
    n = 7
    a = jnp.asarray(
        rng.normal(scale=0.4, size=(n, 2, 2)) * np.arange(1, n + 1)[:, None, None] / n
    )
    b = jnp.asarray(rng.normal(scale=0.4, size=(n, 2, 2)))
    p0 = jnp.array([0.1, 0.2, 0.0, 0.0, 0.3])
    loops = eqx.filter_vmap(lambda a, b: curves.FourierLoop(jnp.zeros(2), a, b))(a, b)
    many = jr.lift_many(BALL_PLANE, p0, loops, chunk_size=3, ts=FOURIER_TS, **TIGHT)
    ref = batched(
        a, b, jr.Config(jnp.broadcast_to(p0, (n, 5)), jnp.zeros((n, 2), jnp.int32))
    )
    np.testing.assert_allclose(
        np.asarray(many.states), np.asarray(ref.states), atol=1e-12
    )
    np.testing.assert_allclose(
        np.asarray(many.poses), np.asarray(ref.poses), atol=1e-12
    )


@pytest.mark.slow
def test_lift_many_on_four_devices_matches_one_device(tmp_path):
    script = textwrap.dedent(
        """
        import jax, jax.numpy as jnp, numpy as np, equinox as eqx
        jax.config.update("jax_enable_x64", True)
        import jaxroll as jr
        assert len(jax.devices()) == 4
        pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
        rng = np.random.default_rng(0)
        v = rng.uniform(-1, 1, (10, 4, 2)); v[:, 0] = 0; v[:, -1] = 0
        polys = eqx.filter_vmap(jr.curves.Polyline)(jnp.asarray(v))
        kw = dict(chunk_size=2, rtol=1e-10, atol=1e-10)
        four = jr.lift_many(pair, jnp.zeros(5), polys, **kw)
        one = jr.lift_many(pair, jnp.zeros(5), polys, devices=jax.devices()[:1], **kw)
        assert four.states.shape == (10, 2, 5)
        print(float(jnp.max(jnp.abs(four.poses - one.poses))))
        """
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    out = subprocess.run(
        [sys.executable, "-c", script],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert float(out.stdout.strip().splitlines()[-1]) < 1e-12
