"""The rotation (SO(3)) route of `jr.lift` for a sphere on a plane or a sphere
(`jaxroll._rotation_lift`), held to independent references: the general chart ODE
lift at tight tolerances (chart-independent quantities, and the states re-expressed
in the reference's charts), the exact product of rotations of a plane polygon
(Rodrigues, in NumPy), closed-form SO(3) identities, finite differences."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FLOAT64

import jaxroll as jr
from jaxroll import _so3 as so3
from jaxroll._misc import wrap_angle

pytestmark = pytest.mark.skipif(not FLOAT64, reason="float64 reference tolerances")

TS = np.linspace(0.0, 1.0, 6)
TIGHT = dict(rtol=1e-14, atol=1e-14, max_steps=100_000)
BALL_PLANE = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
BALL_BALL = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))
P0 = jnp.array([0.2, -0.4, 0.3, 0.1, 0.7])


def fourier(seed, start, scale=0.4):
    rng = np.random.default_rng(seed)
    a, b = (jnp.asarray(rng.normal(size=(3, 2)) * scale) for _ in range(2))
    return jr.curves.FourierLoop(jnp.asarray(start), a, b)


def body_omega(pair, traj):
    """obj1's angular velocity in obj1's body frame (3,) per row: chart independent."""

    def one(s, c, om):
        return pair.obj1.frame(s[:2], c[0]).frame[:, :2] @ om

    return jax.vmap(one)(traj.states, traj.charts, traj.omega)


def assert_same_lift(pair, ref, traj, tol):
    """Poses, body angular velocities, lengths, and the states re-expressed in the
    reference's charts (psi modulo 2 pi) agree to `tol`; both succeeded."""
    assert bool(ref.result == jr.RESULTS.successful)
    assert bool(traj.result == jr.RESULTS.successful)
    np.testing.assert_allclose(traj.poses, ref.poses, rtol=0, atol=tol)
    np.testing.assert_allclose(
        body_omega(pair, traj), body_omega(pair, ref), rtol=0, atol=10 * tol
    )
    np.testing.assert_allclose(traj.length, ref.length, rtol=0, atol=tol)
    np.testing.assert_allclose(traj.final_length, ref.final_length, rtol=0, atol=tol)
    re = jax.vmap(lambda s, c, ca: jr.rechart(pair, jr.Config(s, c), ca).coords)
    for states, charts, ref_states, ref_charts in (
        (traj.states, traj.charts, ref.states, ref.charts),
        (
            traj.final_state[None],
            traj.final_charts[None],
            ref.final_state[None],
            ref.final_charts[None],
        ),
    ):
        d = re(states, charts, ref_charts) - ref_states
        d = d.at[:, 4].set(wrap_angle(d[:, 4]))
        np.testing.assert_allclose(d, 0.0, rtol=0, atol=tol)


def both(pair, p0, curve, on="obj2", **kw):
    ref = jr.lift(pair, p0, curve, on, ts=TS, route="chart", **TIGHT, **kw)
    rot = jr.lift(pair, p0, curve, on, ts=TS, route="rotation", **TIGHT, **kw)
    return ref, rot


# ------------------------------------------------------------------------- SO(3)


def rodrigues(w):
    w = np.asarray(w, float)
    th = np.linalg.norm(w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / th
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def test_so3_closed_forms():
    rng = np.random.default_rng(0)
    for w in [rng.normal(size=3) for _ in range(3)] + [np.array([0.0, 0.0, 3.1])]:
        q = so3.exp(jnp.asarray(w))
        np.testing.assert_allclose(so3.to_matrix(q), rodrigues(w), atol=1e-14)
        np.testing.assert_allclose(so3.log(q), w, atol=1e-12)
        back = so3.from_matrix(so3.to_matrix(q))
        np.testing.assert_allclose(back * jnp.sign(back[0] * q[0]), q, atol=1e-14)
        v = jnp.asarray(rng.normal(size=3))
        np.testing.assert_allclose(so3.rotate(q, v), rodrigues(w) @ v, atol=1e-14)
        np.testing.assert_allclose(so3.hat(jnp.asarray(w)) @ v, np.cross(w, v))
    a, b = (so3.exp(jnp.asarray(rng.normal(size=3))) for _ in range(2))
    np.testing.assert_allclose(
        so3.to_matrix(so3.mul(a, b)), so3.to_matrix(a) @ so3.to_matrix(b), atol=1e-14
    )
    np.testing.assert_allclose(so3.mul(a, so3.conj(a)), so3.identity(), atol=1e-15)
    # A rotation by pi (trace -1) through Shepperd's pivot.
    R = np.diag([1.0, -1.0, -1.0])
    np.testing.assert_allclose(so3.to_matrix(so3.from_matrix(jnp.asarray(R))), R)
    # Smooth at the identity: d exp(w)/dw at 0 is [0; I/2].
    J = jax.jacfwd(so3.exp)(jnp.zeros(3))
    np.testing.assert_allclose(J, np.vstack([np.zeros(3), np.eye(3) / 2]), atol=1e-15)
    assert np.all(np.isfinite(jax.grad(lambda w: so3.log(so3.exp(w))[0])(jnp.zeros(3))))


# ---------------------------------------------------------------- ball on plane


def test_polygon_is_exact_and_matches_the_chart_lift():
    verts = np.array([[0, 0], [1.2, -0.3], [0.4, 1.5], [-1.1, 0.6], [0.3, 0.9], [0, 0]])
    curve = jr.curves.Polyline(jnp.asarray(verts))
    ref, rot = both(BALL_PLANE, jnp.zeros(5), curve)
    assert int(rot.num_steps) == 0  # closed form, no solver
    assert_same_lift(BALL_PLANE, ref, rot, 1e-12)
    # The exact product of rotations about e_z x d (angle |d|, unit ball).
    R = np.asarray(BALL_PLANE.pose(jnp.zeros(5))[:3, :3])
    for k in range(len(verts) - 1):
        d = np.append(verts[k + 1] - verts[k], 0.0)
        R = rodrigues(np.cross([0, 0, 1.0], d)) @ R
    np.testing.assert_allclose(rot.poses[-1, :3, :3], R, atol=1e-14)
    np.testing.assert_allclose(rot.poses[-1, :3, 3], [0, 0, 1.0], atol=1e-15)


def test_auto_route_and_its_errors():
    curve = jr.curves.Polyline(jnp.array([[0.0, 0.0], [1.0, 0.5]]))
    assert int(jr.lift(BALL_PLANE, jnp.zeros(5), curve, n_save=2).num_steps) == 0
    chart = jr.lift(BALL_PLANE, jnp.zeros(5), curve, n_save=2, route="chart")
    assert int(chart.num_steps) > 0
    ellipsoid = jr.ContactPair(jr.Ellipsoid(1.0, 1.0, 1.5), jr.Plane())
    with pytest.raises(ValueError, match="obj1 \\(Ellipsoid\\) is not a round sphere"):
        jr.lift(ellipsoid, jnp.zeros(5), curve, route="rotation")
    torus = jr.ContactPair(jr.Sphere(1.0), jr.Torus(3.0, 1.0))
    with pytest.raises(ValueError, match="neither flat nor a round sphere"):
        jr.lift(torus, jnp.zeros(5), curve, route="rotation")
    with pytest.raises(ValueError, match="`route` must be"):
        jr.lift(BALL_PLANE, jnp.zeros(5), curve, route="fast")


def test_fourier_loop_on_plane():
    ref, rot = both(BALL_PLANE, jnp.zeros(5), fourier(0, [0.0, 0.0], 0.5))
    assert_same_lift(BALL_PLANE, ref, rot, 1e-12)


def test_user_function_on_plane_and_on_obj1():
    f = lambda t: jnp.array([0.3 + jnp.sin(3 * t), 0.1 + t**2])
    ref, rot = both(BALL_PLANE, P0, f)
    assert_same_lift(BALL_PLANE, ref, rot, 1e-12)
    g = lambda t: jnp.array([0.2 + 0.5 * jnp.sin(3 * t), -0.4 + t**2])
    ref, rot = both(BALL_PLANE, P0, g, on="obj1")
    assert_same_lift(BALL_PLANE, ref, rot, 1e-12)


def test_chart_changes_at_the_poles():
    """A straight plane path of length 3 rolls the ball's contact point over the pole
    of chart 0 (at u = pi/2) and on: both routes change chart, agree in every row."""
    line = jr.curves.Polyline(jnp.array([[0.0, 0.0], [3.0, 0.0]]))
    ts = np.linspace(0.0, 1.0, 13)
    ref = jr.lift(BALL_PLANE, jnp.zeros(5), line, ts=ts, route="chart", **TIGHT)
    rot = jr.lift(BALL_PLANE, jnp.zeros(5), line, ts=ts)
    # Both change chart (not necessarily at the same row: the general lift decides at
    # its steps, and rows inside a step keep the step's starting chart).
    assert set(np.asarray(rot.charts[:, 0]).tolist()) == {0, 1}
    assert set(np.asarray(ref.charts[:, 0]).tolist()) == {0, 1}
    assert_same_lift(BALL_PLANE, ref, rot, 1e-12)
    # Rolled 3 along x: a rotation by 3 rad about +y, centre over (3, 0).
    np.testing.assert_allclose(
        rot.poses[-1, :3, :3],
        rodrigues([0, 3.0, 0]) @ np.asarray(BALL_PLANE.pose(jnp.zeros(5))[:3, :3]),
        atol=1e-14,
    )


# --------------------------------------------------------------- ball on ball


@pytest.mark.slow
def test_sphere_on_sphere_radii_1_and_2():
    f = lambda t: jnp.array([0.3 + jnp.sin(3 * t), 0.1 + t**2])
    ref, rot = both(BALL_BALL, P0, f)
    assert_same_lift(BALL_BALL, ref, rot, 1e-11)
    g = lambda t: jnp.array([0.2 + 0.5 * jnp.sin(3 * t), -0.4 + t**2])
    ref, rot = both(BALL_BALL, P0, g, on="obj1")
    assert_same_lift(BALL_BALL, ref, rot, 1e-11)


# ------------------------------------------------------------ batches, gradients


def test_batch_isolates_a_bad_start():
    """vmap(lift) and lift_many with throw=False: a curve that does not start at p0
    is `curve_mismatch`, the others equal their single lifts."""
    starts = jnp.array([[0.0, 0.0], [0.5, 0.0], [0.1, -0.2]])
    base = fourier(1, [0.0, 0.0])
    curves = eqx.filter_vmap(
        lambda s, k: jr.curves.FourierLoop(s, base.a * (1 + k), base.b)
    )(starts, jnp.arange(3.0))
    p0s = jnp.zeros((3, 5)).at[2, 2:4].set(starts[2])
    one = lambda p, c: jr.lift(BALL_PLANE, p, c, n_save=2, throw=False)
    batch = jax.jit(jax.vmap(one))(p0s, curves)
    np.testing.assert_array_equal(
        batch.result == jr.RESULTS.curve_mismatch, [False, True, False]
    )
    np.testing.assert_array_equal(
        batch.result == jr.RESULTS.successful, [True, False, True]
    )
    many = jr.lift_many(BALL_PLANE, p0s, curves, throw=False)
    for i in (0, 2):
        c = jax.tree_util.tree_map(
            lambda x, i=i: x[i] if eqx.is_array(x) else x, curves
        )
        single = jr.lift(BALL_PLANE, p0s[i], c, n_save=2)
        np.testing.assert_allclose(batch.poses[i], single.poses, atol=1e-13)
        np.testing.assert_allclose(many.poses[i], single.poses, atol=1e-13)
        np.testing.assert_allclose(many.final_state[i], single.final_state, atol=1e-12)
    np.testing.assert_array_equal(
        many.result == jr.RESULTS.curve_mismatch, [False, True, False]
    )
    with pytest.raises(jr.JaxrollError, match="index 1|element 1"):
        jr.lift_many(BALL_PLANE, p0s, curves)


@pytest.mark.slow
def test_gradient_matches_finite_differences():
    base = fourier(2, [0.0, 0.0])
    W = jnp.asarray(np.random.default_rng(3).normal(size=(3, 4)))

    def loss(a):
        curve = jr.curves.FourierLoop(base.start, a, base.b)
        traj = jr.lift(
            BALL_PLANE, jnp.zeros(5), curve, n_save=2, rtol=1e-12, atol=1e-12
        )
        return jnp.sum(W * traj.poses[-1, :3, :]) + traj.final_length

    g = jax.grad(loss)(base.a)
    h = 1e-5
    for idx in [(0, 0), (1, 1), (2, 0)]:
        e = jnp.zeros_like(base.a).at[idx].set(h)
        fd = (loss(base.a + e) - loss(base.a - e)) / (2 * h)
        np.testing.assert_allclose(g[idx], fd, rtol=1e-6, atol=1e-8)


def test_float32_sanity():
    curve = fourier(4, [0.0, 0.0])
    ref = jr.lift(BALL_PLANE, jnp.zeros(5), curve, n_save=3)
    c32 = jax.tree_util.tree_map(
        lambda x: x.astype(jnp.float32) if eqx.is_inexact_array(x) else x, curve
    )
    t32 = jr.lift(BALL_PLANE, jnp.zeros(5, jnp.float32), c32, n_save=3)
    assert t32.poses.dtype == jnp.float32
    assert bool(t32.result == jr.RESULTS.successful)
    np.testing.assert_allclose(t32.poses, ref.poses, atol=2e-4)
