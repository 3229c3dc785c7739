"""`jr.roll`: commanded motion by Montana's equations (docs/math.md section 3).

Checked against things independent of the solve: the commanded slip and spin
recovered by finite differences of the sampled poses (docs/math.md section 2's
check, with non-zero slip and spin), a `jr.lift` of the same pure rolling, the
closed-form pose of a ball rolling about a fixed axis (through a pole of its chart),
finite differences of the gradient, and scipy's natural cubic spline.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.interpolate
import scipy.linalg
from conftest import FLOAT64

import jaxroll as jr


def _axial(W):
    return 0.5 * np.stack(
        [
            W[..., 2, 1] - W[..., 1, 2],
            W[..., 0, 2] - W[..., 2, 0],
            W[..., 1, 0] - W[..., 0, 1],
        ],
        -1,
    )


def recovered_commands(pair, traj):
    """`(omega, v)` at the interior samples `2..N-3`, in obj1's contact frame, from
    five-point central differences of the poses alone (uniform `ts`)."""
    ts, g = np.asarray(traj.ts), np.asarray(traj.poses)
    h = ts[1] - ts[0]
    dg = (-g[4:] + 8 * g[3:-1] - 8 * g[1:-3] + g[:-4]) / (12 * h)
    mid = slice(2, len(ts) - 2)
    R, dR, do = g[mid, :3, :3], dg[:, :3, :3], dg[:, :3, 3]
    F1, c1, _, _ = jax.vmap(lambda s, c: pair.contact_frames(jr.Config(s, c)))(
        traj.states[mid], traj.charts[mid]
    )
    F1, c1 = np.asarray(F1), np.asarray(c1)
    w_world = _axial(np.einsum("nij,nkj->nik", dR, R))
    v_world = np.einsum("nij,nj->ni", dR, c1) + do
    axes = np.einsum("nij,njk->nik", R, F1)  # obj1's contact frame in obj2 coords
    omega = np.einsum("nik,ni->nk", axes, w_world)
    v = np.einsum("nik,ni->nk", axes, v_world)
    return omega, v


@pytest.fixture(scope="module")
def ball_plane():
    return jr.ContactPair(jr.Sphere(1.0), jr.Plane())


@pytest.fixture(scope="module")
def ball_ball():
    return jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))


# --------------------------------------------------------------- commands


def test_piecewise_constant_values():
    pc = jr.PiecewiseConstant([0.0, 0.5, 1.5], [[1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0]])
    for t, row in (
        (-1.0, 0),
        (0.0, 0),
        (0.49, 0),
        (0.5, 1),
        (1.49, 1),
        (1.5, 2),
        (9, 2),
    ):
        np.testing.assert_array_equal(pc(jnp.asarray(t)), pc.values[row])
    np.testing.assert_array_equal(pc.jump_ts, [0.5, 1.5])


@pytest.mark.skipif(not FLOAT64, reason="float64 tolerances")
def test_cubic_spline_matches_scipy():
    rng = np.random.default_rng(0)
    ts = np.cumsum(rng.uniform(0.1, 0.4, 9))
    ys = rng.normal(size=(9, 3))
    ours = jr.CubicSpline(ts, ys)
    ref = scipy.interpolate.CubicSpline(ts, ys, bc_type="natural")
    tt = np.linspace(ts[0], ts[-1], 57)
    got = jax.vmap(ours)(jnp.asarray(tt))
    np.testing.assert_allclose(got, ref(tt), rtol=0, atol=1e-12)


def test_command_structure_errors(ball_plane):
    p0 = jnp.zeros(5)
    with pytest.raises(ValueError, match="omega"):
        jr.roll(ball_plane, p0, jnp.zeros(2))
    with pytest.raises(ValueError, match=r"omega\(t\)"):
        jr.roll(ball_plane, p0, lambda t: jnp.zeros(4))
    # roll_many checks each element's command when its program is traced.
    with pytest.raises(ValueError, match=r"omega\(t\)"):
        jr.roll_many(ball_plane, jnp.zeros((2, 5)), jnp.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"v\(t\)"):
        jr.roll_many(ball_plane, p0, jnp.zeros((2, 3)), jnp.zeros((2, 4)))
    with pytest.raises(ValueError, match="frame"):
        jr.roll(ball_plane, p0, jnp.zeros(3), frame="world")
    with pytest.raises(ValueError, match="t1"):
        jr.roll(ball_plane, p0, jnp.zeros(3), t1=-1.0)
    with pytest.raises(ValueError, match="ts"):
        jr.roll(ball_plane, p0, jnp.zeros(3), t1=1.0, ts=[0.0, 2.0])
    with pytest.raises(ValueError, match="values"):
        jr.PiecewiseConstant([0.0, 1.0], jnp.zeros((3, 3)))
    with pytest.raises(ValueError, match="increasing"):
        jr.CubicSpline([0.0, 0.0, 1.0], jnp.zeros((3, 3)))


# ------------------------------------------------------- slip and spin


@pytest.mark.skipif(not FLOAT64, reason="float64 tolerances")
def test_commanded_slip_and_spin_recovered(ball_ball):
    """docs/math.md section 3's [checked] case, now time-varying: differentiating
    the poses gives back the commanded omega and v in obj1's contact frame."""

    # Smooth commands: the five-point stencils need smooth poses (a spline's knots
    # would cost them accuracy).
    def omega(t):
        return jnp.stack([0.3 + 0.2 * t, -0.2 + 0.3 * t**2, 0.5 - t])

    def v(t):
        return jnp.stack([0.1 * jnp.cos(3 * t), 0.25 + 0 * t])

    p0 = jnp.array([0.2, 0.1, -0.3, 0.4, 0.3])
    traj = jr.roll(ball_ball, p0, omega, v, n_save=201)
    assert traj.result == jr.RESULTS.successful
    w_rec, v_rec = recovered_commands(ball_ball, traj)
    mid = slice(2, -2)
    np.testing.assert_allclose(w_rec, traj.omega[mid], atol=1e-7)
    v_cmd = jax.vmap(v)(traj.ts[mid])
    np.testing.assert_allclose(v_rec[:, :2], v_cmd, atol=1e-7)
    np.testing.assert_allclose(v_rec[:, 2], 0.0, atol=1e-7)
    assert np.max(np.abs(w_rec[:, 2])) > 0.4  # it really spins
    # The length of the contact point's path on the curved obj2 (radius 2): the sum
    # of the chords between its sampled points in R^3 (error O(h^2), ~8e-7 here),
    # and its Richardson extrapolation from steps h and 2h at the end.
    x2 = np.asarray(
        jax.vmap(ball_ball.obj2.embed)(traj.states[:, 2:4], traj.charts[:, 1])
    )
    chords = lambda x: np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1))
    np.testing.assert_allclose(traj.length[1:], chords(x2), rtol=2e-6, atol=1e-12)
    extrapolated = (4 * chords(x2)[-1] - chords(x2[::2])[-1]) / 3
    np.testing.assert_allclose(traj.final_length, extrapolated, rtol=1e-9)
    assert extrapolated > 0.4


# ------------------------------------------------ pure rolling = a lift


@pytest.mark.slow
def test_pure_rolling_reproduces_lift(ball_plane):
    circle = jr.curves.Circle([0.0, 0.4], 0.4, phase=-jnp.pi / 2)
    p0 = jnp.array([0.1, 0.2, 0.0, 0.0, 0.3])
    # Tight tolerances for both solves, and dense samples for the spline (its
    # natural end conditions cost O(h^3) near the ends).
    tight = dict(rtol=1e-12, atol=1e-12)
    lift = jr.lift(ball_plane, p0, circle, n_save=1601, **tight)
    assert np.all(np.asarray(lift.charts) == 0)
    omega3 = jnp.concatenate([lift.omega, jnp.zeros_like(lift.omega[:, :1])], -1)
    spline = jr.CubicSpline(lift.ts, omega3)
    traj = jr.roll(ball_plane, p0, spline, ts=lift.ts, **tight)
    np.testing.assert_allclose(traj.states, lift.states, atol=2e-9)
    np.testing.assert_allclose(traj.poses, lift.poses, atol=2e-9)
    np.testing.assert_allclose(traj.final_length, lift.final_length, atol=1e-9)
    check = jr.pose_check(ball_plane, traj)
    assert check.max_slip < 1e-8 and check.max_spin < 1e-8


# ------------------------------------------------- through a pole


def _hat(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


@pytest.mark.skipif(not FLOAT64, reason="float64 tolerances")
def test_pole_crossing_closed_form(ball_plane):
    """A constant angular velocity in the world (obj2's frame, `frame="body2"`)
    about an axis through the ball's chart poles' great circle: the contact point
    crosses the pole of chart 0, the solve switches chart, and the poses are the
    closed form `R(t) = exp(t [w]) R(0)`, centre moving at `w x (r n2)`."""
    p0 = jnp.array([0.0, 0.0, 0.3, -0.2, 0.4])
    g0 = np.asarray(ball_plane.pose(p0))
    w = g0[:3, :3] @ np.array([0.0, 1.0, 0.0])  # body y: meridian through the poles
    traj = jr.roll(ball_plane, p0, jnp.asarray(w), t1=2.5, n_save=51, frame="body2")
    assert traj.result == jr.RESULTS.successful
    charts1 = np.asarray(traj.charts[:, 0])
    assert charts1[0] == 0 and np.any(charts1 == 1)
    n2 = np.array([0.0, 0.0, 1.0])
    for t, g in zip(np.asarray(traj.ts), np.asarray(traj.poses), strict=True):
        R = scipy.linalg.expm(t * _hat(w)) @ g0[:3, :3]
        o = g0[:3, 3] + t * np.cross(w, 1.0 * n2)
        np.testing.assert_allclose(g[:3, :3], R, atol=1e-8)
        np.testing.assert_allclose(g[:3, 3], o, atol=1e-8)
    np.testing.assert_allclose(traj.final_length, 2.5, atol=1e-8)


# ------------------------------------------------------- gradients


class _Wave(eqx.Module):
    a: jax.Array

    def __call__(self, t):
        return jnp.stack([self.a[0], self.a[1] * jnp.cos(2 * t), self.a[2] * t])


@pytest.mark.slow
def test_gradient_against_finite_differences(ball_plane):
    p0 = jnp.array([0.1, -0.2, 0.0, 0.0, 0.2])
    target = jnp.array([0.5, -0.3])

    def loss(a):
        traj = jr.roll(ball_plane, p0, _Wave(a), t1=1.5, n_save=2, throw=False)
        end = traj.final_state
        return jnp.sum((end[2:4] - target) ** 2) + jnp.sin(end[4])

    a = jnp.array([0.4, -0.7, 0.9])
    g = jax.grad(loss)(a)
    h = 1e-5
    fd = np.array(
        [(loss(a.at[i].add(h)) - loss(a.at[i].add(-h))) / (2 * h) for i in range(3)]
    )
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)


# ---------------------------------------------------------- batches


def test_roll_many_matches_loop_and_isolates_failures(ball_plane):
    values = jnp.array(
        [
            [[0.3, -0.2, 0.1], [0.0, 0.5, -0.2]],
            [[-0.4, 0.1, 0.0], [0.2, 0.2, 0.3]],
            [[0.1, 0.6, -0.5], [0.3, -0.1, 0.0]],
        ]
    )
    knots = jnp.broadcast_to(jnp.array([0.0, 0.5]), (3, 2))
    omegas = eqx.filter_vmap(jr.PiecewiseConstant)(knots, values)
    vs = jnp.array([[0.1, 0.0, 0.0], [0.0, 0.2, 0.3], [0.0, 0.0, 0.0]])  # 1: v_z != 0
    p0 = jnp.array([0.1, 0.2, 0.0, 0.0, 0.3])
    many = jr.roll_many(ball_plane, p0, omegas, vs, n_save=5, throw=False)
    names = list(jr.result_name(many.result))
    assert names == ["successful", "breaks_contact", "successful"]
    for i in (0, 2):
        one = jr.roll(
            ball_plane,
            p0,
            jr.PiecewiseConstant(knots[i], values[i]),
            vs[i],
            n_save=5,
        )
        np.testing.assert_allclose(many.states[i], one.states, atol=1e-12)
    with pytest.raises(jr.JaxrollError, match="batch element 1"):
        jr.roll_many(ball_plane, p0, omegas, vs, n_save=5)


@pytest.mark.slow
def test_example_roll_commanded():
    """examples/roll_commanded.py at --small: the commands come back from the
    poses, and the ball's contact point passed through a chart change."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "examples" / "roll_commanded.py"
    spec = importlib.util.spec_from_file_location("example_roll_commanded", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.main(["--small"])
    assert out["result"] == "successful"
    assert out["omega_error"] < 1e-6 and out["slip_error"] < 1e-6
    assert out["charts"] == [0, 1]


@pytest.mark.slow
def test_float32_matches_float64(ball_plane):
    """In float32 (Tsit5, tolerances 1e-5 by default) the roll agrees with float64
    to float32's accuracy, and stays in float32."""
    p0 = np.array([0.1, 0.2, 0.0, 0.0, 0.3])
    w = np.array([0.3, -0.2, 0.5])
    v = np.array([0.1, 0.25])
    t32 = jr.roll(
        ball_plane,
        jnp.asarray(p0, jnp.float32),
        jnp.asarray(w, jnp.float32),
        jnp.asarray(v, jnp.float32),
        n_save=3,
    )
    t64 = jr.roll(ball_plane, jnp.asarray(p0), jnp.asarray(w), jnp.asarray(v), n_save=3)
    assert t32.final_state.dtype == jnp.float32 and t32.poses.dtype == jnp.float32
    np.testing.assert_allclose(t32.final_state, t64.final_state, atol=1e-4)
    np.testing.assert_allclose(t32.poses, t64.poses, atol=1e-4)


def test_roll_program_has_no_host_callback():
    """Saving only the ends (`n_save=2`, as `roll_many` does by default), the
    compiled program holds no host callback (its checks are result codes raised
    after it returns), so JAX's persistent cache can store it."""
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Ellipsoid(1.0, 0.8, 1.3))
    omega = jr.PiecewiseConstant([0.0, 0.5], [[0.3, -0.2, 0.5], [0.1, 0.2, 0.0]])
    p0 = jnp.array([0.1, 0.2, 0.1, -0.1, 0.3])

    def public(p0, omega):
        return jr.roll(pair, p0, omega, n_save=2, throw=False)

    assert "callback" not in jax.jit(public).lower(p0, omega).as_text().lower()
