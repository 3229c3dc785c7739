"""Property-based tests (hypothesis; the seeded "ci" profile of conftest.py:
derandomized, no deadline) over random surfaces from three families (ellipsoids,
tori, smooth graphs z = h(x, y) as `jr.ParametricSurface`), random configurations
and random curves:

- the forms are invariant under rigid motions and transform as they must under
  reparametrization (MATH.md section 1);
- Lie brackets are antisymmetric, bilinear, Leibniz and satisfy Jacobi's identity,
  on random smooth fields and (slow: fourth derivatives of a chart) on the rolling
  fields of random ellipsoids (MATH.md section 4);
- a loop lifted on obj1 passes the pose check (no slip, no spin; MATH.md section 2)
  and, obj2 flat, its holonomy is minus the curvature integral over the region it
  bounds (Proposition 4.2); (slow) the lift equals the lift of its trace on obj2;
- batch isolation: k bad elements of a batch of 4096 lifts get non-success codes,
  and every other element equals its solo solve.

Every compiled function is built once at module level and takes the surfaces as
arguments, so new examples reuse it (array parameters; static structure fixed).
Example counts are set per test with `settings(max_examples=...)`.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import jaxroll as jr
from jaxroll import curves

FLOAT64 = jnp.zeros(()).dtype == jnp.float64
pytestmark = pytest.mark.skipif(not FLOAT64, reason="property tolerances are float64")
PI = math.pi
TIGHT = dict(rtol=1e-12, atol=1e-12)


def floats(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def vec(n, lo, hi):
    return st.lists(floats(lo, hi), min_size=n, max_size=n).map(np.asarray)


# ------------------------------------------------------------ surface families


def height_chart(q, c):
    """A smooth graph z = h(x, y) with six coefficients."""
    x, y = q[0], q[1]
    h = (
        c[0] * x**2
        + c[1] * x * y
        + c[2] * y**2
        + c[3] * jnp.sin(2 * x + c[5]) * jnp.cos(y)
        + c[4] * x * y**2
    )
    return jnp.stack([x, y, h])


def graph_surface(c):
    return jr.ParametricSurface(height_chart, (-2.0, -2.0), (2.0, 2.0), params=c)


FAMILIES = {
    # surface strategy, and chart-0 points well inside the chart
    "ellipsoid": (
        st.tuples(floats(0.5, 2.0), floats(0.5, 2.0), floats(0.5, 2.0)).map(
            lambda abc: jr.Ellipsoid(*abc)
        ),
        st.tuples(floats(-1.1, 1.1), floats(-2.6, 2.6)),
    ),
    "torus": (
        st.tuples(floats(0.3, 1.0), floats(0.3, 2.0)).map(
            lambda rd: jr.Torus(rd[0] + rd[1], rd[0])
        ),
        st.tuples(floats(-2.6, 2.6), floats(-2.6, 2.6)),
    ),
    "graph": (
        vec(6, -0.6, 0.6).map(lambda c: graph_surface(jnp.asarray(c))),
        st.tuples(floats(-1.5, 1.5), floats(-1.5, 1.5)),
    ),
}


def rotation(quat):
    w, x, y, z = quat / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


quaternions = vec(4, -1.0, 1.0).filter(lambda v: np.linalg.norm(v) > 0.2)


# ------------------------------------------- forms: rigid motions, reparametrization


def reparam(r, A, b, c):
    """An orientation-preserving diffeomorphism of the plane near r."""
    return A @ r + b + c * jnp.sin(r[::-1])


def moved_chart(r, params):
    """The base surface's chart 0 composed with `reparam` and a rigid motion."""
    base, R, t, A, b, c = params
    return R @ base.embed(reparam(r, A, b, c), 0) + t


@eqx.filter_jit
def form_residuals(base, R, t, A, b, c, r):
    """Residuals of the transformation laws of MATH.md section 1, for the moved,
    reparametrized surface f'(r) = R f(phi(r)) + t at r against the base at phi(r).

    With Theta (2, 2) the rotation from R's image of the base frame to the new frame
    (they share the normal) and theta its angle: K' = Theta K Theta^T,
    M' = Theta M Dphi, and the connection form y.dx gains d(theta):
    T' M' = T M Dphi + grad theta."""
    moved = jr.ParametricSurface(moved_chart, params=(base, R, t, A, b, c))
    phi = lambda r: reparam(r, A, b, c)

    def frames(r):
        g0 = jr.geometry(base, phi(r), 0, check=False)
        g1 = jr.geometry(moved, r, check=False)
        return g0, g1

    def angle(r):
        g0, g1 = frames(r)
        x1 = g1.x
        return jnp.arctan2(jnp.dot(x1, R @ g0.y), jnp.dot(x1, R @ g0.x))

    g0, g1 = frames(r)
    D = jax.jacfwd(phi)(r)
    Theta = g1.frame[:, :2].T @ (R @ g0.frame[:, :2])
    dtheta = jax.grad(angle)(r)
    return dict(
        point=g1.point - (R @ g0.point + t),
        normal=g1.normal - R @ g0.normal,
        orthogonal=Theta @ Theta.T - jnp.eye(2),
        curvature=g1.curvature - Theta @ g0.curvature @ Theta.T,
        metric=g1.metric - Theta @ g0.metric @ D,
        torsion=g1.torsion @ g1.metric - (g0.torsion @ g0.metric @ D + dtheta),
        gaussian=g1.gaussian_curvature - g0.gaussian_curvature,
        mean=g1.mean_curvature - g0.mean_curvature,
        scale=jnp.stack(
            [
                jnp.max(jnp.abs(g0.curvature)),
                jnp.max(jnp.abs(g0.metric)),
                jnp.max(jnp.abs(g0.torsion @ g0.metric)),
            ]
        ),
    )


def check_residuals(res, tol):
    scale = 1.0 + float(np.max(np.asarray(res.pop("scale"))))
    for name, value in res.items():
        err = float(np.max(np.abs(np.asarray(value))))
        assert err <= tol * scale, (name, err)


@pytest.mark.parametrize("family", sorted(FAMILIES))
@settings(max_examples=10)
@given(data=st.data())
def test_forms_invariant_under_rigid_motions(family, data):
    surfaces, points = FAMILIES[family]
    base = data.draw(surfaces)
    q = jnp.asarray(data.draw(points))
    R = jnp.asarray(rotation(data.draw(quaternions)))
    t = jnp.asarray(data.draw(vec(3, -5.0, 5.0)))
    eye, zero = jnp.eye(2), jnp.zeros(2)
    res = form_residuals(base, R, t, eye, zero, zero, q)
    check_residuals(res, 1e-10)


@pytest.mark.parametrize("family", sorted(FAMILIES))
@settings(max_examples=10)
@given(data=st.data())
def test_forms_transform_under_reparametrization(family, data):
    surfaces, points = FAMILIES[family]
    base = data.draw(surfaces)
    q = np.asarray(data.draw(points))
    R = jnp.asarray(rotation(data.draw(quaternions)))
    t = jnp.asarray(data.draw(vec(3, -5.0, 5.0)))
    alpha = data.draw(floats(-PI, PI))
    s1, s2, shear = (
        data.draw(floats(0.6, 1.5)),
        data.draw(floats(0.6, 1.5)),
        data.draw(floats(-0.4, 0.4)),
    )
    rot = np.array([[np.cos(alpha), -np.sin(alpha)], [np.sin(alpha), np.cos(alpha)]])
    A = np.array([[s1, shear], [0.0, s2]]) @ rot  # det > 0: orientation kept
    c = data.draw(vec(2, -0.25, 0.25))
    r = data.draw(vec(2, -3.0, 3.0))
    b = q - A @ r - c * np.sin(r[::-1])  # so that phi(r) = q
    res = form_residuals(base, R, t, *(jnp.asarray(x) for x in (A, b, c, r)))
    check_residuals(res, 1e-9)


# ---------------------------------------------------------------- Lie brackets


def smooth_field(p, w):
    """A random smooth vector field on R^5: linear plus a layer of sines."""
    A, B, C = w
    return A @ p + B @ jnp.sin(C @ p)


def field_x(p, wx, wy, wz):
    return smooth_field(p, wx)


def field_y(p, wx, wy, wz):
    return smooth_field(p, wy)


def field_z(p, wx, wy, wz):
    return smooth_field(p, wz)


def weight(p, wx, wy, wz):
    return jnp.cos(p[0]) + p[1] * p[2]


def weighted_y(p, *w):
    return weight(p, *w) * field_y(p, *w)


def combo(p, *w):
    return 0.7 * field_y(p, *w) - 1.3 * field_z(p, *w)


@eqx.filter_jit
def field_identities(p, w):
    br = jr.lie_bracket
    X, Y, Z = field_x, field_y, field_z
    xy = br(X, Y)(p, *w)
    out = dict(
        antisymmetry=xy + br(Y, X)(p, *w),
        self=br(X, X)(p, *w),
        jacobi=br(X, br(Y, Z))(p, *w) + br(Y, br(Z, X))(p, *w) + br(Z, br(X, Y))(p, *w),
        bilinear=br(X, combo)(p, *w) - (0.7 * xy - 1.3 * br(X, Z)(p, *w)),
        # [X, gY] = g [X, Y] + (Dg X) Y
        leibniz=br(X, weighted_y)(p, *w)
        - weight(p, *w) * xy
        - jnp.dot(jax.grad(weight)(p, *w), X(p, *w)) * Y(p, *w),
    )
    # for linear fields, [Ap, Bp] = (BA - AB) p
    (A, _, _), (B, _, _) = w[0], w[1]
    lin_x = lambda p, *w: w[0][0] @ p
    lin_y = lambda p, *w: w[1][0] @ p
    out["linear"] = br(lin_x, lin_y)(p, *w) - (B @ A - A @ B) @ p
    return out, jnp.max(jnp.abs(xy))


field_weights = st.tuples(
    *[
        st.tuples(vec(25, -1.0, 1.0), vec(15, -1.0, 1.0), vec(15, -1.0, 1.0)).map(
            lambda abc: (
                jnp.asarray(abc[0].reshape(5, 5)),
                jnp.asarray(abc[1].reshape(5, 3)),
                jnp.asarray(abc[2].reshape(3, 5)),
            )
        )
        for _ in range(3)
    ]
)


@settings(max_examples=15)
@given(p=vec(5, -2.0, 2.0), w=field_weights)
def test_bracket_identities_of_random_fields(p, w):
    """Antisymmetry, [X, X] = 0, bilinearity, Leibniz, Jacobi and the closed form
    for linear fields, of `jr.lie_bracket` on random smooth fields of R^5."""
    res, size = field_identities(jnp.asarray(p), w)
    for name, value in res.items():
        err = float(np.max(np.abs(np.asarray(value))))
        assert err <= 1e-11 * (1.0 + float(size)), (name, err)


@eqx.filter_jit
def rolling_identities(pair, p):
    X = lambda p: pair.rolling_fields(p, check=False)[:, 0]
    Y = lambda p: pair.rolling_fields(p, check=False)[:, 1]
    Z = lambda p: smooth_field(p, SMOOTH_W)
    br = jr.lie_bracket
    xy, yx = br(X, Y)(p), br(Y, X)(p)
    terms = jnp.stack([br(X, br(Y, Z))(p), br(Y, br(Z, X))(p), br(Z, br(X, Y))(p)])
    return xy, yx, terms


SMOOTH_W = (
    0.3 * jnp.eye(5)[::-1],
    0.2 * jnp.ones((5, 3)),
    jnp.asarray(np.linspace(-1, 1, 15).reshape(3, 5)),
)


@pytest.mark.slow  # nested brackets of the rolling fields: 4th derivatives of a chart
@settings(max_examples=5)
@given(
    axes=st.tuples(floats(0.6, 1.8), floats(0.6, 1.8), floats(0.6, 1.8)),
    p=st.tuples(
        floats(-1.1, 1.1),
        floats(-2.6, 2.6),
        floats(-2.0, 2.0),
        floats(-2.0, 2.0),
        floats(-PI, PI),
    ),
)
def test_rolling_field_brackets_antisymmetric_and_jacobi(axes, p):
    pair = jr.ContactPair(jr.Ellipsoid(*axes), jr.Plane())
    xy, yx, terms = (np.asarray(a) for a in rolling_identities(pair, jnp.asarray(p)))
    np.testing.assert_allclose(xy, -yx, rtol=0, atol=1e-13 * (1 + np.max(np.abs(xy))))
    assert np.max(np.abs(xy)) > 1e-3  # not vacuous: [X1, X2] is a new direction
    assert np.max(np.abs(terms.sum(0))) <= 1e-10 * (1.0 + np.max(np.abs(terms)))


# ----------------------------------------------------------------------- lifts

# Save times: a uniform grid (the knots of the trace's interpolant) and, for the pose
# check, central-difference triplets T - H, T, T + H.
N_UNIFORM = 129
UNIFORM = np.linspace(0.0, 1.0, N_UNIFORM)
CHECK_T = np.array([0.13, 0.37, 0.61, 0.87])
H = 1e-4
TS = np.unique(np.concatenate([UNIFORM, CHECK_T - H, CHECK_T, CHECK_T + H]))
I_UNIFORM = np.searchsorted(TS, UNIFORM)
I_CHECK = np.searchsorted(TS, CHECK_T) - 1  # PoseCheck rows are interior samples
assert np.allclose(TS[I_UNIFORM], UNIFORM) and np.allclose(TS[I_CHECK + 1], CHECK_T)


@eqx.filter_jit
def roll_loop_on_obj1(pair, p0, loop):
    """The lift of a loop given on obj1, its holonomy and obj1's curvature integral
    over the loop's region, in one compiled program."""
    traj = jr.lift(pair, p0, loop, on="obj1", ts=jnp.asarray(TS), **TIGHT)
    dpsi = jr.holonomy(pair, p0, loop, on="obj1", **TIGHT)
    return traj, dpsi, jr.curvature_integral(pair.obj1, loop)


def hermite(t, params):
    """Cubic Hermite interpolation of values and derivatives at the uniform knots:
    O(h^4) everywhere (a natural spline would be O(h^2) at its ends)."""
    values, derivs = params
    n = values.shape[0] - 1
    k = jnp.clip(jnp.floor(t * n).astype(jnp.int32), 0, n - 1)
    s = t * n - k
    h = 1.0 / n
    s2, s3 = s * s, s * s * s
    return (
        (2 * s3 - 3 * s2 + 1) * values[k]
        + (s3 - 2 * s2 + s) * h * derivs[k]
        + (-2 * s3 + 3 * s2) * values[k + 1]
        + (s3 - s2) * h * derivs[k + 1]
    )


@eqx.filter_jit
def trace_velocity(pair, loop, states):
    """u2' = R_psi M1 u1' on the plane (M2 = I; MATH.md section 5) at the knots."""

    def one(t, state):
        M1 = jr.geometry(pair.obj1, state[:2], 0, check=False).metric
        c, s = jnp.cos(state[4]), jnp.sin(state[4])
        R = jnp.stack([jnp.stack([c, -s]), jnp.stack([-s, -c])])
        return R @ M1 @ loop.derivative(t)

    return jax.vmap(one)(jnp.asarray(UNIFORM), states)


@eqx.filter_jit
def lift_on_obj2(pair, p0, trace):
    return jr.lift(pair, p0, trace, on="obj2", ts=jnp.asarray(TS), **TIGHT)


POSE_CHECK = eqx.filter_jit(jr.pose_check)


def pose_check_errors(pair, traj):
    chk = POSE_CHECK(pair, traj)
    speed = np.asarray(chk.speed)[I_CHECK]
    assert np.all(speed > 1e-3)
    slip = np.asarray(chk.slip)[I_CHECK] / speed
    spin = np.asarray(chk.spin)[I_CHECK] / speed
    return float(slip.max()), float(spin.max())


loops = st.fixed_dictionaries(
    dict(
        axes=st.tuples(floats(0.6, 1.6), floats(0.6, 1.6), floats(0.6, 1.6)),
        start=vec(2, -0.2, 0.2),
        a1=vec(2, -0.2, 0.2),
        b1=vec(2, -0.2, 0.2),
        a2=vec(2, -0.02, 0.02),
        b2=vec(2, -0.02, 0.02),
        u2=vec(2, -1.0, 1.0),
        psi=floats(-PI, PI),
    )
).filter(
    # a genuine loop: its first harmonic spans an ellipse, which the second cannot
    # stop (the contact point never stands still)
    lambda d: abs(d["a1"][0] * d["b1"][1] - d["a1"][1] * d["b1"][0]) > 0.03
)


def ellipsoid_loop(d):
    """A random ellipsoid on the plane and a closed loop on it, well inside chart 0
    (|u| < 0.9: more than the lift's chart margin from the edge, so it never
    changes obj1's chart), with p0 at its start."""
    pair = jr.ContactPair(jr.Ellipsoid(*d["axes"]), jr.Plane())
    a = jnp.asarray(np.stack([d["a1"], d["a2"]]))
    b = jnp.asarray(np.stack([d["b1"], d["b2"]]))
    loop = curves.FourierLoop(jnp.asarray(d["start"]), a, b)
    p0 = jnp.concatenate(
        [jnp.asarray(d["start"]), jnp.asarray(d["u2"]), jnp.asarray([d["psi"]])]
    )
    return pair, p0, loop


@settings(max_examples=5)
@given(d=loops)
def test_loop_on_obj1_holonomy_and_pose_check(d):
    """Proposition 4.2 with obj2 flat: delta psi = -int_R k dA, for loops of either
    orientation (even self-intersecting ones: the integral counts winding numbers;
    psi is compared modulo 2 pi). And the lift has no slip and no spin."""
    pair, p0, loop = ellipsoid_loop(d)
    traj, dpsi, k = roll_loop_on_obj1(pair, p0, loop)
    assert traj.result == jr.RESULTS.successful
    diff = (float(dpsi) + float(k) + PI) % (2 * PI) - PI
    assert abs(diff) < 1e-8, (float(dpsi), float(k))
    assert abs(float(k)) > 1e-4  # not vacuous
    # central differences with H = 1e-4: O(H^2)
    slip, spin = pose_check_errors(pair, traj)
    assert slip < 1e-6 and spin < 1e-6, (slip, spin)


@pytest.mark.slow  # a second compiled lift (curve on obj2, 127 corners)
@settings(max_examples=4)
@given(d=loops)
def test_lift_on_obj1_equals_lift_of_its_trace_on_obj2(d):
    pair, p0, loop = ellipsoid_loop(d)
    t1, _, _ = roll_loop_on_obj1(pair, p0, loop)
    assert t1.result == jr.RESULTS.successful
    assert np.all(np.asarray(t1.charts)[:, 0] == 0)
    knots = t1.states[I_UNIFORM]
    trace = curves.UserCurve(
        hermite,
        (knots[:, 2:4], trace_velocity(pair, loop, knots)),
        jump_ts=UNIFORM[1:-1],
    )
    t2 = lift_on_obj2(pair, p0, trace)
    assert t2.result == jr.RESULTS.successful
    # The same motion: poses (chart independent) and contact points agree, to the
    # accuracy of the trace's interpolation (h^4 with h = 1/128).
    np.testing.assert_allclose(np.asarray(t2.poses), np.asarray(t1.poses), atol=1e-7)
    np.testing.assert_allclose(
        np.asarray(t2.states[:, :2]), np.asarray(t1.states[:, :2]), atol=1e-7
    )
    np.testing.assert_allclose(
        np.asarray(t2.rolled_length), np.asarray(t1.rolled_length), rtol=1e-6
    )
    slip, spin = pose_check_errors(pair, t2)
    assert slip < 1e-6 and spin < 1e-6, (slip, spin)


# ------------------------------------------------------------- batch isolation

BATCH = 4096
BALL_PLANE = jr.ContactPair(jr.Sphere(1.0), jr.Plane())


def one_lift(p0, vertices):
    return jr.lift(BALL_PLANE, p0, curves.Polyline(vertices), n_save=2, throw=False)


BATCHED = eqx.filter_jit(jax.vmap(one_lift))
LIFT = eqx.filter_jit(jr.lift)  # as in test_errors.py: one compiled solo lift


def solo(p0, vertices):
    return LIFT(BALL_PLANE, p0, curves.Polyline(vertices), n_save=2)


BAD_KINDS = {
    # kind: (how to spoil element i, the code it must get)
    "nan_p0": (lambda c, ch, v: (c.at[0].set(jnp.nan), ch, v), "nonfinite_input"),
    "inf_psi": (lambda c, ch, v: (c.at[4].set(-jnp.inf), ch, v), "nonfinite_input"),
    "nan_curve": (lambda c, ch, v: (c, ch, v.at[1, 1].set(jnp.nan)), "nonfinite_input"),
    "mismatch": (lambda c, ch, v: (c, ch, v.at[0].add(0.25)), "curve_mismatch"),
    "outside": (lambda c, ch, v: (c.at[0].set(2.0), ch, v), "outside_domain"),
    "bad_chart": (lambda c, ch, v: (c, ch.at[0].set(7), v), "outside_domain"),
}


def random_batch(seed):
    rng = np.random.default_rng(seed)
    coords = np.zeros((BATCH, 5))
    coords[:, 0] = rng.uniform(-1.2, 1.2, BATCH)
    coords[:, 1] = rng.uniform(-3.0, 3.0, BATCH)
    coords[:, 4] = rng.uniform(-PI, PI, BATCH)
    charts = np.zeros((BATCH, 2), np.int32)
    charts[:, 0] = rng.integers(0, 2, BATCH)
    vertices = np.zeros((BATCH, 2, 2))
    vertices[:, 1] = rng.normal(scale=1.0, size=(BATCH, 2))
    coords[:, 2:4] = vertices[:, 0]
    return jnp.asarray(coords), jnp.asarray(charts), jnp.asarray(vertices)


@settings(max_examples=2)
@given(
    bad=st.lists(
        st.tuples(st.integers(0, BATCH - 1), st.sampled_from(sorted(BAD_KINDS))),
        min_size=1,
        max_size=12,
        unique_by=lambda x: x[0],
    ),
    seed=st.integers(0, 2**16),
)
def test_batch_isolation(bad, seed):
    coords, charts, vertices = random_batch(seed)
    expected = {}
    for i, kind in bad:
        spoil, name = BAD_KINDS[kind]
        c, ch, v = spoil(coords[i], charts[i], vertices[i])
        coords, charts, vertices = (
            coords.at[i].set(c),
            charts.at[i].set(ch),
            vertices.at[i].set(v),
        )
        expected[i] = name
    out = BATCHED(jr.Config(coords, charts), vertices)
    codes = jr.result_name(out.result)
    for i, code in expected.items():
        assert codes[i] == code, (i, codes[i], code)
    good = np.setdiff1d(np.arange(BATCH), list(expected))
    assert np.all(codes[good] == "successful")
    final = np.asarray(out.final_state)
    assert np.all(np.isfinite(final[good]))
    nonfinite = [i for i, c in expected.items() if c == "nonfinite_input"]
    assert np.all(np.isnan(final[nonfinite]))
    # Good elements equal their solo solves: the neighbours of each bad element and
    # a few others.
    rng = np.random.default_rng(seed)
    near = [j for i in expected for j in (i - 1, i + 1) if 0 <= j < BATCH]
    picks = np.intersect1d(
        np.concatenate([near, rng.choice(good, 4, replace=False)]), good
    )
    for j in picks:
        one = solo(jr.Config(coords[j], charts[j]), vertices[j])
        assert one.result == jr.RESULTS.successful
        np.testing.assert_allclose(final[j], np.asarray(one.final_state), atol=1e-12)
        np.testing.assert_array_equal(
            np.asarray(out.final_charts[j]), np.asarray(one.final_charts)
        )
        np.testing.assert_allclose(
            np.asarray(out.poses[j]), np.asarray(one.poses), atol=1e-12
        )
