"""Frames and forms by autodiff, against closed forms and a sympy derivation.

The sympy reference applies MATH.md section 1 symbolically (the Gaussian frame, then
M = E [f_u f_v], K = E [n_u n_v] M^-1, T = y^T [x_u x_v] M^-1) to each chart and is
evaluated in float64 numpy, so it is independent of jaxroll's jet and of JAX.
Tolerances: 1e-12 in float64, 1e-5 in float32 (`JAXROLL_TEST_FLOAT32=1`).
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp
from conftest import raises_structure

import jaxroll as jr

FLOAT64 = jnp.zeros(()).dtype == jnp.float64
TOL = 1e-12 if FLOAT64 else 1e-5
# Under jax.jit equinox's checks surface as a JaxRuntimeError; eagerly and under
# eqx.filter_jit as an EquinoxRuntimeError. Both carry the message.
ERRORS = (eqx.EquinoxRuntimeError, jax.errors.JaxRuntimeError)
PI = math.pi

U, V = sp.symbols("u v", real=True)


def sympy_forms(f_expr, sign=1):
    """numpy function `(u, v) -> (point, frame, M, K, T)` from a sympy chart."""
    f = sp.Matrix(f_expr)
    fu, fv = f.diff(U), f.diff(V)
    N = fu.cross(fv)
    n = sign * N / sp.sqrt(N.dot(N))
    x = fu / sp.sqrt(fu.dot(fu))
    y = n.cross(x)
    E = sp.Matrix.vstack(x.T, y.T)
    M = E * sp.Matrix.hstack(fu, fv)
    Minv = M.inv()
    K = E * sp.Matrix.hstack(n.diff(U), n.diff(V)) * Minv
    T = sp.Matrix([[y.dot(x.diff(U)), y.dot(x.diff(V))]]) * Minv
    frame = sp.Matrix.hstack(x, y, n)
    fn = sp.lambdify((U, V), [f, frame, M, K, T], "numpy")

    def evaluate(q):
        q = np.asarray(q, dtype=np.float64)
        out = fn(q[0], q[1])
        return tuple(np.asarray(a, dtype=np.float64).squeeze() for a in out)

    return evaluate


# One point at a time (the "Python loop" side of the batching tests), compiled once
# per surface structure and chart.
geometry1 = jax.jit(lambda s, q, c: jr.geometry(s, q, c), static_argnums=2)


def close(a, b, tol=TOL):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=tol, atol=tol)


def random_q(n, seed, lo=(-1.3, -3.0), hi=(1.3, 3.0)):
    rng = np.random.default_rng(seed)
    return rng.uniform(lo, hi, size=(n, 2))


@pytest.fixture(scope="module")
def batched_geometry():
    """jit(vmap(geometry)), compiled once per surface structure and chart."""
    fn = jax.jit(
        jax.vmap(lambda s, q, c: jr.geometry(s, q, c), in_axes=(None, 0, None)),
        static_argnums=2,
    )
    return lambda surface, qs, chart=0: fn(surface, jnp.asarray(qs), chart)


# ------------------------------------------------------------------ sphere


RHO = 1.7
SPHERE_CHARTS = {
    0: [RHO * sp.cos(U) * sp.cos(V), -RHO * sp.cos(U) * sp.sin(V), RHO * sp.sin(U)],
    1: [-RHO * sp.cos(U) * sp.cos(V), RHO * sp.sin(U), RHO * sp.cos(U) * sp.sin(V)],
}


@pytest.fixture(scope="module")
def sphere_reference():
    # Chart 1's f_u x f_v points into the ball: its Gaussian normal is flipped.
    return {c: sympy_forms(SPHERE_CHARTS[c], sign=1 if c == 0 else -1) for c in (0, 1)}


@pytest.mark.parametrize("chart", [0, 1])
def test_sphere_closed_forms(chart, sphere_reference, batched_geometry):
    """MATH.md section 1: M = diag(r, r cos u) (chart 1: diag(r, -r cos u), since its
    normal is flipped outward), K = I/r, T = [0, -tan(u)/r], in both charts; and the
    sympy derivation of the same formulas agrees."""
    qs = random_q(12, seed=chart)
    geo = batched_geometry(jr.Sphere(RHO), qs, chart)
    for k, (u, v) in enumerate(qs):
        cu = math.cos(u)
        M = np.diag([RHO, RHO * cu if chart == 0 else -RHO * cu])
        T = np.array([0.0, -math.tan(u) / RHO])
        close(geo.metric[k], M)
        close(geo.curvature[k], np.eye(2) / RHO)
        close(geo.torsion[k], T)
        close(geo.gaussian_curvature[k], 1 / RHO**2)
        close(geo.mean_curvature[k], 1 / RHO)
        point, frame, Ms, Ks, Ts = sphere_reference[chart]((u, v))
        close(Ms, M)
        close(Ks, np.eye(2) / RHO)
        close(Ts, T)
        close(geo.point[k], point)
        close(geo.frame[k], frame)
        # The normal points out of the ball.
        close(geo.frame[k][:, 2], point / RHO)


def test_sphere_float32_accuracy():
    """In float32 the forms are accurate to 1e-5 too (evaluated in float32 here even
    when the suite runs in float64)."""
    s = jr.Sphere(jnp.float32(RHO))
    for chart in (0, 1):
        for u, v in random_q(6, seed=5):
            g = geometry1(s, jnp.asarray([u, v], jnp.float32), chart)
            assert g.metric.dtype == jnp.float32
            sgn = 1 if chart == 0 else -1
            close(g.metric, np.diag([RHO, sgn * RHO * math.cos(u)]), 1e-5)
            close(g.curvature, np.eye(2) / RHO, 1e-5)
            close(g.torsion, [0.0, -math.tan(u) / RHO], 1e-5)


def test_traced_chart_matches_static():
    s = jr.Sphere(RHO)
    qs = jnp.asarray(random_q(4, seed=9))
    charts = jnp.asarray([0, 1, 1, 0], jnp.int32)
    traced = jax.jit(jax.vmap(lambda q, c: jr.geometry(s, q, c)))(qs, charts)
    for k in range(4):
        static = geometry1(s, qs[k], int(charts[k]))
        for a, b in zip(jax.tree.leaves(traced), jax.tree.leaves(static), strict=True):
            close(a[k], b)


# ------------------------------------------------------------------ other surfaces


def test_plane():
    g = jr.geometry(jr.Plane(), jnp.array([0.7, -2.0]))
    close(g.point, [0.7, -2.0, 0.0])
    close(g.frame, np.eye(3))
    close(g.metric, np.eye(2))
    close(g.curvature, np.zeros((2, 2)))
    close(g.torsion, np.zeros(2))
    close(g.gaussian_curvature, 0.0)
    close(g.mean_curvature, 0.0)


def test_cylinder(batched_geometry):
    r = 1.3
    for chart in (0, 1):
        qs = random_q(6, seed=11 + chart, lo=(-3.0, -5.0), hi=(3.0, 5.0))
        geo = batched_geometry(jr.Cylinder(r), qs, chart)
        for k, (u, v) in enumerate(qs):
            a = u + chart * PI
            close(geo.point[k], [r * math.cos(a), r * math.sin(a), v])
            close(geo.frame[k][:, 2], [math.cos(a), math.sin(a), 0.0])
            close(geo.metric[k], np.diag([r, 1.0]))
            close(geo.curvature[k], np.diag([1 / r, 0.0]))
            close(geo.torsion[k], np.zeros(2))
            close(geo.gaussian_curvature[k], 0.0)
            close(geo.mean_curvature[k], 1 / (2 * r))


@pytest.fixture(scope="module")
def torus_reference():
    R, r = 2.0, 0.7
    w = R + r * sp.cos(V)
    return sympy_forms([w * sp.cos(U), w * sp.sin(U), r * sp.sin(V)])


def test_torus(torus_reference, batched_geometry):
    """Textbook: Gaussian curvature cos v / (r (R + r cos v)); principal curvatures
    1/r and cos v/(R + r cos v) for the outward normal; plus the sympy forms."""
    R, r = 2.0, 0.7
    shifts = ((0.0, 0.0), (PI, PI), (PI / 2, PI / 2))
    for chart in range(3):
        qs = random_q(6, seed=20 + chart, lo=(-3.0, -3.0), hi=(3.0, 3.0))
        geo = batched_geometry(jr.Torus(R, r), qs, chart)
        for k, q in enumerate(qs):
            u, v = q[0] + shifts[chart][0], q[1] + shifts[chart][1]
            w = R + r * math.cos(v)
            close(geo.gaussian_curvature[k], math.cos(v) / (r * w))
            close(geo.mean_curvature[k], 0.5 * (1 / r + math.cos(v) / w))
            close(geo.metric[k], np.diag([w, r]))
            close(geo.torsion[k], [math.sin(v) / w, 0.0])
            _, frame, M, K, T = torus_reference((u, v))
            close(geo.frame[k], frame)
            close(geo.metric[k], M)
            close(geo.curvature[k], K)
            close(geo.torsion[k], T)


def paraboloid():
    return jr.ParametricSurface(
        lambda q: jnp.stack([q[0], q[1], q[0] ** 2 + 0.5 * q[1] ** 2]),
        (-2.0, -2.0),
        (2.0, 2.0),
    )


@pytest.fixture(scope="module")
def paraboloid_reference():
    return sympy_forms([U, V, U**2 + V**2 / 2])


def test_paraboloid_non_orthogonal(paraboloid_reference, batched_geometry):
    """(u, v, u^2 + v^2/2): F = f_u . f_v = 2uv != 0. With the normal f_u x f_v
    (upward, on the concave side) the textbook values are K = 2/W^4 and do Carmo's
    H = (3 + 4u^2 + 2v^2)/(2 W^3), W^2 = 1 + 4u^2 + v^2; jaxroll's mean curvature is
    tr(K)/2 = -H."""
    qs = random_q(10, seed=30, lo=(-1.5, -1.5), hi=(1.5, 1.5))
    geo = batched_geometry(paraboloid(), qs)
    for k, (u, v) in enumerate(qs):
        W2 = 1 + 4 * u * u + v * v
        close(geo.gaussian_curvature[k], 2 / W2**2)
        close(geo.mean_curvature[k], -(3 + 4 * u * u + 2 * v * v) / (2 * W2**1.5))
        _, frame, M, K, T = paraboloid_reference((u, v))
        close(geo.frame[k], frame)
        close(geo.metric[k], M)
        close(geo.curvature[k], K)
        close(geo.torsion[k], T)
        # M = E [f_u f_v] is not diagonal; K is symmetric; the frame is a rotation.
        assert abs(float(geo.metric[k][0, 1])) > 1e-3 or abs(u * v) < 1e-3
        close(geo.curvature[k], geo.curvature[k].T)
        F = np.asarray(geo.frame[k])
        close(F.T @ F, np.eye(3))
        close(np.linalg.det(F), 1.0)


def test_ellipsoid_gaussian_curvature(batched_geometry):
    """K = 1 / (a^2 b^2 c^2 (x^2/a^4 + y^2/b^4 + z^2/c^4)^2) and the mean curvature
    (a^2 + b^2 + c^2 - |p|^2) / (2 a^2 b^2 c^2 (x^2/a^4 + y^2/b^4 + z^2/c^4)^(3/2)),
    positive with the outward normal, in both charts."""
    a, b, c = 1.0, 2.0, 0.5
    for chart in (0, 1):
        qs = random_q(10, seed=40 + chart)
        geo = batched_geometry(jr.Ellipsoid(a, b, c), qs, chart)
        for k in range(len(qs)):
            x, y, z = np.asarray(geo.point[k], dtype=np.float64)
            close(x**2 / a**2 + y**2 / b**2 + z**2 / c**2, 1.0)
            h = x**2 / a**4 + y**2 / b**4 + z**2 / c**4
            abc2 = (a * b * c) ** 2
            close(geo.gaussian_curvature[k], 1 / (abc2 * h**2))
            close(
                geo.mean_curvature[k],
                (a * a + b * b + c * c - x * x - y * y - z * z) / (2 * abc2 * h**1.5),
            )
            # Outward: the normal is the gradient of x^2/a^2 + ... (normalised).
            grad = np.array([x / a**2, y / b**2, z / c**2])
            close(geo.frame[k][:, 2], grad / np.linalg.norm(grad))


def test_reparametrization_keeps_curvatures():
    """(u, v) -> (u, v + 0.5u) of the sphere: a non-orthogonal chart with the same
    point, normal and principal curvatures; K (in the Gaussian frame) stays I/r."""
    s = jr.Sphere(RHO)
    sheared = jr.ParametricSurface(
        lambda q: s.embed(jnp.stack([q[0], q[1] + 0.5 * q[0]]), 0),
        (-PI / 2, -2.0),
        (PI / 2, 2.0),
    )
    for u, v in random_q(5, seed=50, lo=(-1.2, -1.0), hi=(1.2, 1.0)):
        g = geometry1(sheared, jnp.asarray([u, v]), 0)
        g0 = geometry1(s, jnp.asarray([u, v + 0.5 * u]), 0)
        close(g.point, g0.point)
        close(g.frame[:, 2], g0.frame[:, 2])
        close(g.curvature, np.eye(2) / RHO)
        assert abs(float(g.metric[0, 1])) > 1e-3


# ------------------------------------------------------------------ derivatives


def test_gradient_with_respect_to_shape():
    """d/dr of the sphere's mean curvature 1/r is -1/r^2; d/dc of the football's
    Gaussian curvature against a central finite difference (float64 only)."""
    q = jnp.array([0.4, 0.2])
    dH = jax.jit(jax.grad(lambda r: geometry1(jr.Sphere(r), q, 0).mean_curvature))(2.0)
    close(dH, -0.25, 1e-10 if FLOAT64 else 1e-5)
    if not FLOAT64:
        return
    k = jax.jit(lambda c: geometry1(jr.Ellipsoid(1.0, 1.0, c), q, 1).gaussian_curvature)
    h = 1e-5
    fd = (k(1.5 + h) - k(1.5 - h)) / (2 * h)
    close(jax.jit(jax.grad(k))(1.5), fd, 1e-7)


def test_jit_vmap_matches_loop(batched_geometry):
    for surface, chart in ((jr.Ellipsoid(1.0, 2.0, 0.5), 1), (paraboloid(), 0)):
        qs = jnp.asarray(random_q(5, seed=60, lo=(-1.2, -1.2), hi=(1.2, 1.2)))
        batched = batched_geometry(surface, qs, chart)
        for k in range(5):
            single = geometry1(surface, qs[k], chart)
            for a, b in zip(
                jax.tree.leaves(batched), jax.tree.leaves(single), strict=True
            ):
                close(a[k], b)
            close(batched.gaussian_curvature[k], single.gaussian_curvature)


# ------------------------------------------------------------------ errors


def test_errors_eager_and_jit():
    """Bad values raise with a message naming the cause, eagerly and under jit (where
    equinox surfaces them as a runtime error carrying the same text)."""
    s = jr.Sphere(1.0)
    jitted = jax.jit(lambda q: jr.geometry(s, q).metric)
    cases = (
        (jnp.array([PI / 2, 0.3]), "chart is singular at the point"),
        (jnp.array([2.0, 0.3]), "outside the domain of its chart"),
        (jnp.array([0.1, -4.0]), "outside the domain of its chart"),
        (jnp.array([jnp.nan, 0.3]), "contains NaN or inf"),
    )
    for q, message in cases:
        with pytest.raises(ERRORS, match=message):
            jr.geometry(s, q)
        with pytest.raises(ERRORS, match=message):
            jax.block_until_ready(jitted(q))
    # The pole of chart 0 is an ordinary point of chart 1.
    pole = s.transition(jnp.array([PI / 2 - 1e-3, 0.0]), 0, 1)
    close(jr.geometry(s, pole, 1).curvature, np.eye(2), 1e-9 if FLOAT64 else 1e-4)
    # check=False skips the checks.
    g = jr.geometry(s, jnp.array([2.0, 0.3]), check=False)
    assert g.metric.shape == (2, 2)


def test_user_chart_singular_point():
    cone = jr.ParametricSurface(
        lambda q: jnp.stack([q[0] * jnp.cos(q[1]), q[0] * jnp.sin(q[1]), q[0]]),
        (-1.0, -PI),
        (1.0, PI),
    )
    with pytest.raises(ERRORS, match="chart is singular at the point"):
        jr.geometry(cone, jnp.array([0.0, 0.2]))


def test_structure_errors():
    with raises_structure(TypeError, "expected a jaxroll surface"):
        jr.geometry(object(), jnp.zeros(2))
    with pytest.raises(ValueError, match=r"has charts 0\.\.0, got chart=1"):
        jr.geometry(jr.Plane(), jnp.zeros(2), 1)
    with raises_structure(ValueError, r"must have shape \(2,\)"):
        jr.geometry(jr.Plane(), jnp.zeros((4, 2)))


# ------------------------------------------- explicit jets and closed forms


BUILTINS = [
    (jr.Sphere(RHO), 2),
    (jr.Ellipsoid(1.0, 1.6, 0.7), 2),
    (jr.Torus(2.0, 0.8), 3),
    (jr.Cylinder(1.3), 2),
    (jr.Plane(), 1),
]


def nested_jacfwd_jet(f, q):
    """`(f, J, H)` by plain nested `jax.jacfwd`: independent of jaxroll's jets."""
    return f(q), jax.jacfwd(f)(q), jax.jacfwd(jax.jacfwd(f))(q)


@pytest.mark.parametrize("index", range(len(BUILTINS)))
def test_explicit_jets_and_closed_forms_match_autodiff(index):
    """Every built-in's `surface.jet` (hand-written where it has one) equals nested
    autodiff of its chart, and `surface.local_geometry` and `surface.forms` (closed
    forms on the sphere and the plane) equal the generic formulas of MATH.md section
    1 (tested against sympy above) applied to the autodiff jet, in every chart."""
    from jaxroll._forms import forms_from_jet

    surface, num_charts = BUILTINS[index]
    assert surface.num_charts == num_charts
    qs = random_q(8, seed=20 + index, lo=(-1.2, -2.5), hi=(1.2, 2.5))
    for chart in range(num_charts):
        for q in jnp.asarray(qs):
            ref = nested_jacfwd_jet(lambda q, c=chart: surface._embed(q, c), q)
            for a, b in zip(surface.jet(q, chart), ref, strict=True):
                close(a, b)
            generic = forms_from_jet(*ref, float(surface.orientation(chart)))
            fast = surface.local_geometry(q, chart)
            for a, b in zip(
                jax.tree.leaves(fast), jax.tree.leaves(generic), strict=True
            ):
                close(a, b)
            forms = surface.forms(q, chart)
            assert isinstance(forms, jr.Forms)
            close(forms.metric, generic.metric)
            close(forms.curvature, generic.curvature)
            close(forms.torsion, generic.torsion)


@pytest.mark.parametrize("index", range(len(BUILTINS)))
def test_first_order_frames_match_geometry(index):
    """`surface.frame` (first derivatives only; closed form on the sphere and the
    plane) gives the point, frame and `normal_scale` of `surface.local_geometry`,
    and of the generic first-order route (`jr.AbstractSurface._frame`, two jvps of
    the chart), in every chart of every built-in."""
    surface, num_charts = BUILTINS[index]
    qs = jnp.asarray(random_q(8, seed=40 + index, lo=(-1.2, -2.5), hi=(1.2, 2.5)))
    for chart in range(num_charts):
        for q in qs:
            first = surface.frame(q, chart)
            geom = surface.local_geometry(q, chart)
            generic = jr.AbstractSurface._frame(surface, q, chart)
            for ref in (geom, generic):
                close(first.point, ref.point)
                close(first.frame, ref.frame)
                close(first.normal_scale, ref.normal_scale)
            # a right-handed orthonormal frame
            close(first.frame.T @ first.frame, np.eye(3))
            close(jnp.linalg.det(first.frame), 1.0)


@pytest.mark.parametrize("index", range(len(BUILTINS)))
def test_traced_and_static_chart_dispatch_agree(index):
    """`embed`, `jet`, `frame`, `local_geometry`, `forms` and `inverse` with a traced
    chart index (`lax.switch` under jit and vmap) equal the static dispatch, per
    point."""
    surface, num_charts = BUILTINS[index]
    qs = jnp.asarray(random_q(6, seed=60 + index, lo=(-1.2, -2.5), hi=(1.2, 2.5)))

    def everything(q, chart):
        point = surface.embed(q, chart)
        return (
            point,
            surface.jet(q, chart),
            surface.frame(q, chart),
            surface.local_geometry(q, chart),
            surface.forms(q, chart),
            surface.inverse(point, chart),
        )

    traced = jax.jit(jax.vmap(everything, in_axes=(0, None)))
    for chart in range(num_charts):
        batch = traced(qs, jnp.asarray(chart, jnp.int32))
        for k, q in enumerate(qs):
            static = everything(q, chart)
            for a, b in zip(
                jax.tree.leaves(static),
                jax.tree.leaves(jax.tree.map(lambda x, k=k: x[k], batch)),
                strict=True,
            ):
                close(a, b)


def test_out_of_range_traced_chart_is_outside():
    """A traced chart index out of range reads as a point outside every chart."""
    sphere = jr.Sphere(RHO)
    q = jnp.array([0.2, 0.3])
    dist = jax.jit(lambda q, c: sphere.edge_distance(q, c))(
        q, jnp.asarray(5, jnp.int32)
    )
    assert not np.isfinite(float(dist)) and float(dist) < 0
    with pytest.raises(ERRORS, match="outside"):
        jax.jit(lambda q, c: jr.geometry(sphere, q, c))(q, jnp.asarray(5, jnp.int32))
