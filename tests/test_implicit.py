"""Implicit surfaces (`jr.ImplicitSurface`) and superquadrics (`jr.Superquadric`).

References, all independent of the implicit route: the parametric `jr.Ellipsoid`
(closed-form jets) at the same points of R^3; a sympy derivation of the curvatures of
an implicit surface from its function (Goldman's formulas); nested autodiff through
the root find (for the implicit-function-theorem jets); the no-slip pose check of a
lift and a plan; finite differences for the shape parameters; a Python loop for vmap.
"""

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp

import jaxroll as jr
from jaxroll._forms import autodiff_jet
from jaxroll._geometry import geometry_status

FLOAT64 = jax.config.jax_enable_x64
TOL = 1e-10 if FLOAT64 else 2e-3
ABC = (1.0, 0.8, 1.3)


def _ellipsoid_fn(x, params):
    return jnp.sum((x / params) ** 2) - 1


@pytest.fixture(scope="module")
def bodies():
    axes = jnp.asarray(ABC)
    return {
        "param": jr.Ellipsoid(*ABC),
        "implicit": jr.ImplicitSurface(_ellipsoid_fn, axes, bound=3.0),
        "superquadric": jr.Superquadric(*ABC, 1.0, 1.0),
    }


def _points(n, seed=0):
    """Chart coordinates spread over both charts of `jr.Ellipsoid`."""
    rng = np.random.default_rng(seed)
    q = np.stack([rng.uniform(-1.4, 1.4, n), rng.uniform(-3.0, 3.0, n)], -1)
    return jnp.asarray(q), jnp.asarray(rng.integers(0, 2, n), jnp.int32)


def _shape_operator(g):
    """The shape operator `E^T K E` (3, 3): independent of the chart."""
    E = jnp.swapaxes(g.frame[..., :2], -1, -2)
    return jnp.swapaxes(E, -1, -2) @ g.curvature @ E


@pytest.fixture(scope="module")
def ellipsoid_comparison(bodies):
    q, c = _points(24)
    ref = jax.jit(jax.vmap(bodies["param"].local_geometry))(q, c)
    out = {}
    for name in ("implicit", "superquadric"):
        surf = bodies[name]
        chart, qi = jax.vmap(lambda x, s=surf: s.locate(x))(ref.point)
        out[name] = (chart, qi, jax.jit(jax.vmap(surf.local_geometry))(qi, chart))
    return ref, out


@pytest.mark.parametrize("name", ["implicit", "superquadric"])
def test_ellipsoid_curvatures_match_parametric(ellipsoid_comparison, name):
    ref, out = ellipsoid_comparison
    chart, _, geom = out[name]
    assert len(set(np.asarray(chart).tolist())) >= 4  # several charts exercised
    np.testing.assert_allclose(geom.point, ref.point, atol=TOL)
    np.testing.assert_allclose(geom.normal, ref.normal, atol=TOL)
    np.testing.assert_allclose(
        geom.gaussian_curvature, ref.gaussian_curvature, rtol=TOL, atol=TOL
    )
    np.testing.assert_allclose(geom.mean_curvature, ref.mean_curvature, atol=TOL)
    # The whole second fundamental form, as a tensor of R^3, not only its invariants.
    np.testing.assert_allclose(_shape_operator(geom), _shape_operator(ref), atol=TOL)


def test_charts_cover_with_margin(bodies):
    """Every point is at least U - pi/4 = 0.61 inside its best chart (more than the
    lift's chart_margin 0.5), and the transition maps go through R^3 exactly."""
    surf = bodies["superquadric"]
    rng = np.random.default_rng(1)
    w = rng.normal(size=(64, 3))
    w = jnp.asarray(w / np.linalg.norm(w, axis=1, keepdims=True))
    x = jax.vmap(surf.project)(w)
    chart, q = jax.vmap(surf.locate)(x)
    edge = jax.vmap(surf.edge_distance)(q, chart)
    assert float(jnp.min(edge)) >= 1.4 - np.pi / 4 - 1e-12
    back = jax.vmap(surf.embed)(q, chart)
    np.testing.assert_allclose(back, x, atol=TOL)
    # best_chart agrees with locate; the transition maps go through R^3: in every
    # chart that contains the point, the inverse gives coordinates of that point
    best, _ = jax.vmap(surf.best_chart)(q, chart)
    np.testing.assert_array_equal(best, chart)
    overlaps = 0
    for k in range(8):
        for j in range(6):
            qj = surf.transition(q[k], int(chart[k]), j)
            if surf.in_domain(qj, j):
                overlaps += 1
                np.testing.assert_allclose(surf.embed(qj, j), x[k], atol=TOL)
            else:
                assert j != int(chart[k])
    assert overlaps >= 16  # each point lies in its own chart and in others


@pytest.mark.parametrize(
    "surf",
    [
        jr.ImplicitSurface(_ellipsoid_fn, jnp.asarray(ABC), bound=3.0),
        jr.Superquadric(1.0, 0.8, 0.6, 0.6, 0.8),
    ],
    ids=["implicit", "superquadric"],
)
def test_jet_and_frame_match_autodiff(surf):
    """The implicit-function-theorem jet equals nested autodiff of the chart (through
    the root find's implicit adjoint), and the first-order frame the geometry's."""
    for chart, q in [(0, (0.3, -0.2)), (3, (-0.7, 0.9)), (4, (1.1, 0.2))]:
        q = jnp.asarray(q)
        jet = surf.jet(q, chart)
        auto = autodiff_jet(lambda q, c=chart: surf.embed(q, c), q)
        for a, b in zip(jet, auto, strict=True):
            np.testing.assert_allclose(a, b, atol=TOL)
        np.testing.assert_allclose(
            surf.frame(q, chart).frame, surf.local_geometry(q, chart).frame, atol=TOL
        )
        # a traced chart dispatches to the same geometry
        traced = jax.jit(lambda q, c: surf.local_geometry(q, c))(q, jnp.asarray(chart))
        np.testing.assert_allclose(
            traced.curvature, surf.local_geometry(q, chart).curvature, atol=TOL
        )


def _sympy_curvatures(a, b, c, e1, e2):
    """A function `(x, y, z) > 0 -> (F, K, H)` for the superquadric's inside-outside
    function: sympy differentiates F symbolically, and the curvatures of the level set
    are K = -det[[Hess F, grad F], [grad F^T, 0]] / |grad F|^4 and H (positive on
    convex bodies, outward normal) = (|g|^2 tr Hess F - g^T Hess F g) / (2 |g|^3)
    (Goldman 2005)."""
    x, y, z = sp.symbols("x y z", positive=True)
    e1, e2 = sp.nsimplify(e1), sp.nsimplify(e2)
    F = (
        ((x / a) ** (2 / e2) + (y / b) ** (2 / e2)) ** (e2 / e1)
        + (z / c) ** (2 / e1)
        - 1
    )
    X = sp.Matrix([x, y, z])
    grad = sp.Matrix([F]).jacobian(X)
    fns = sp.lambdify((x, y, z), (F, grad, sp.hessian(F, X)), "numpy")

    def curvatures(p):
        f, g, Hs = (np.asarray(v, float) for v in fns(*p))
        g = g.reshape(3)
        bordered = np.block([[Hs, g[:, None]], [g[None, :], np.zeros((1, 1))]])
        g2 = g @ g
        K = -np.linalg.det(bordered) / g2**2
        H = (g2 * np.trace(Hs) - g @ Hs @ g) / (2 * g2**1.5)
        return f, K, H

    return curvatures


@pytest.mark.parametrize(
    "exps",
    [(0.5, 0.5), (0.6, 0.8), (0.8, 0.4)],
    ids=["quartic", "e0.6-0.8", "e0.8-0.4"],
)
def test_superquadric_curvatures_against_sympy(exps):
    a, b, c = 1.0, 0.8, 0.6
    surf = jr.Superquadric(a, b, c, *exps)
    curvatures = _sympy_curvatures(
        sp.Rational(1), sp.Rational(4, 5), sp.Rational(3, 5), *exps
    )
    # points off the coordinate planes, in the positive octant, from several charts
    rng = np.random.default_rng(2)
    w = rng.uniform(0.15, 1.0, size=(12, 3))
    w = jnp.asarray(w / np.linalg.norm(w, axis=1, keepdims=True))
    x = jax.vmap(surf.project)(w)
    chart, q = jax.vmap(surf.locate)(x)
    assert len(set(np.asarray(chart).tolist())) >= 2
    geom = jax.vmap(surf.local_geometry)(q, chart)
    F, K, H = np.asarray([curvatures(p) for p in np.asarray(geom.point)]).T
    rtol = 1e-8 if FLOAT64 else 1e-2
    np.testing.assert_allclose(F, 0.0, atol=TOL)  # on the surface
    np.testing.assert_allclose(geom.gaussian_curvature, K, rtol=rtol)
    np.testing.assert_allclose(geom.mean_curvature, H, rtol=rtol)


def test_vmap_matches_loop_and_float32():
    surf = jr.Superquadric(1.0, 0.8, 0.6, 0.5, 0.5)
    q = jnp.asarray([[0.1, 0.2], [-0.6, 0.4], [0.9, -1.0], [0.0, 0.0]])
    chart = jnp.asarray([0, 2, 5, 4], jnp.int32)
    batched = jax.jit(jax.vmap(surf.local_geometry))(q, chart)
    for k in range(4):
        one = surf.local_geometry(q[k], int(chart[k]))
        np.testing.assert_allclose(batched.curvature[k], one.curvature, atol=TOL)
        np.testing.assert_allclose(batched.torsion[k], one.torsion, atol=TOL)
    # float32: same numbers to float32 accuracy, the ray in closed form and by search
    imp = jr.ImplicitSurface(
        lambda x: x[0] ** 4 + (x[1] / 0.8) ** 4 + (x[2] / 0.6) ** 4 - 1, bound=2.0
    )
    for s in (surf, imp):
        g32 = jax.vmap(s.local_geometry)(q.astype(jnp.float32), chart)
        assert g32.curvature.dtype == jnp.float32
        np.testing.assert_allclose(
            g32.curvature, batched.curvature, rtol=2e-3, atol=2e-3
        )
        np.testing.assert_allclose(g32.point, batched.point, atol=1e-5)


def test_gradient_in_axes_matches_finite_differences():
    q = jnp.asarray([0.3, -0.5])

    def gauss(a):
        return (
            jr.Superquadric(a, 0.8, 0.6, 0.6, 0.8)
            .local_geometry(q, 2)
            .gaussian_curvature
        )

    a, h = 1.1, 1e-5
    grad = jax.grad(gauss)(a)
    fd = (gauss(a + h) - gauss(a - h)) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-6 if FLOAT64 else 5e-2)
    # and vmapped over a
    batched = jax.vmap(gauss)(jnp.asarray([1.0, 1.1]))
    np.testing.assert_allclose(batched[1], gauss(1.1), rtol=1e-12 if FLOAT64 else 1e-5)


def test_rolling_fields_agree_up_to_the_chart_change(bodies):
    """A ball on the ellipsoid: at the same pose, the rolling fields of the
    parametric and the implicit pair move obj1's contact point identically (same
    sphere chart) and obj2's contact point with the same velocity in R^3."""
    ball = jr.Sphere(0.4)
    pe = jr.ContactPair(ball, bodies["param"])
    pi = jr.ContactPair(ball, bodies["implicit"])
    p_e = jr.Config(jnp.asarray([0.2, -0.3, 0.4, 0.7, 0.5]), (0, 0))
    g = pe.pose(p_e)
    # The same contact in the implicit surface's chart: obj2's point located, psi
    # turned by the angle between the two charts' frame axes x (either sense; the
    # pose decides), and the pose must then be the same.
    ge = pe.geometries(p_e)[1]
    chart, u2 = bodies["implicit"].locate(ge.point)
    gi = bodies["implicit"].local_geometry(u2, int(chart))
    theta = jnp.arctan2(jnp.dot(gi.y, ge.x), jnp.dot(gi.x, ge.x))
    candidates = [
        jr.Config(
            jnp.concatenate([p_e.u1, u2, (p_e.psi + sign * theta)[None]]),
            (0, int(chart)),
        )
        for sign in (1.0, -1.0)
    ]
    errors = [float(jnp.max(jnp.abs(pi.pose(p) - g))) for p in candidates]
    p_i = candidates[int(np.argmin(errors))]
    assert min(errors) < (1e-12 if FLOAT64 else 1e-5)
    Xe, Xi = pe.rolling_fields(p_e), pi.rolling_fields(p_i)
    np.testing.assert_allclose(Xi[:2], Xe[:2], atol=1e-9 if FLOAT64 else 1e-3)
    Je = pe.geometries(p_e)[1].jacobian
    Ji = pi.geometries(p_i)[1].jacobian
    np.testing.assert_allclose(
        Ji @ Xi[2:4], Je @ Xe[2:4], atol=1e-9 if FLOAT64 else 1e-3
    )


@pytest.fixture(scope="module")
def superquadric_lift():
    sq = jr.Superquadric(1.0, 0.8, 0.6, 0.5, 0.5)
    pair = jr.ContactPair(jr.Sphere(0.3), sq)
    p0 = jnp.asarray([0.1, 0.2, 0.2, -0.1, 0.3])
    curve = jr.curves.Polyline(jnp.asarray([[0.2, -0.1], [1.1, 0.3], [1.1, 1.1]]))
    traj = jr.lift(pair, p0, curve, n_save=201)
    return pair, curve, traj


def test_lift_on_superquadric_rolls_without_slip(superquadric_lift):
    pair, curve, traj = superquadric_lift
    assert traj.result == jr.RESULTS.successful
    charts2 = set(np.asarray(traj.charts)[:, 1].tolist())
    assert len(charts2) >= 2  # the contact point changed chart on the superquadric
    check = jr.pose_check(pair, traj, curve.jump_ts)
    tol = 1e-5 if FLOAT64 else 1e-2
    assert float(check.max_slip) < tol and float(check.max_spin) < tol
    # it ends at the curve's end, as a point of R^3 (the chart may have changed)
    end = pair.obj2.embed(traj.final_state[2:4], int(traj.final_charts[1]))
    np.testing.assert_allclose(
        end, pair.obj2.embed(jnp.asarray([1.1, 1.1]), 0), atol=1e-7 if FLOAT64 else 1e-3
    )


@pytest.mark.slow
def test_plan_superquadric_on_plane():
    """The default planner for a strictly convex body on the plane
    (`jr.ConvexPlanePlanner`) on a superquadric (e1 = e2 = 1, so strictly convex,
    through the implicit route): converged, no slip or spin, at the target."""
    pair = jr.ContactPair(jr.Superquadric(1.0, 0.8, 1.3, 1.0, 1.0), jr.Plane())
    assert isinstance(jr.default_planner(pair), jr.ConvexPlanePlanner)
    p0 = jr.Config(jnp.asarray([0.2, 0.1, 0.0, 0.0, 0.0]), (4, 0))
    pf = jr.Config(jnp.asarray([-0.1, 0.3, 1.0, 0.5, 0.7]), (4, 0))
    plan = jr.plan(pair, p0, pf)
    assert plan.status == "converged"
    check = jr.pose_check(pair, plan.trajectory, plan.corner_ts)
    assert float(check.max_slip) < 1e-5 and float(check.max_spin) < 1e-5
    end = jr.Config(plan.trajectory.final_state, plan.trajectory.final_charts)
    np.testing.assert_allclose(pair.pose(end), pair.pose(pf), atol=1e-8)


def test_bad_inputs():
    with pytest.raises(ValueError, match="must return a scalar"):
        jr.ImplicitSurface(lambda x: x**2 - 1)
    with pytest.raises(TypeError, match="could not be traced"):
        jr.ImplicitSurface(lambda x: float(x[0]) - 1)
    with pytest.raises(TypeError, match="callable"):
        jr.ImplicitSurface(1.0)
    with pytest.raises(ValueError, match="inside the body"):
        jr.ImplicitSurface(lambda x: jnp.sum(x**2) - 1, center=(2.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="Increase `bound`"):
        jr.ImplicitSurface(lambda x: jnp.sum(x**2) - 4, bound=1.5)
    with pytest.raises(ValueError, match="shape \\(3,\\)"):
        jr.ImplicitSurface(lambda x: jnp.sum(x**2) - 1, center=(0.0, 0.0))
    for e1, e2 in [(1.5, 0.5), (0.5, 2.5), (0.0, 0.5), (0.05, 0.5), (1.0, 0.5)]:
        with pytest.raises(ValueError, match="Superquadric"):
            jr.Superquadric(1, 1, 1, e1, e2)
    with pytest.raises(ValueError, match="positive"):
        jr.Superquadric(-1.0, 1, 1, 0.5, 0.5)
    surf = jr.Superquadric(1.0, 0.8, 0.6, 0.5, 0.5)
    with pytest.raises(ValueError, match="shape \\(3,\\)"):
        surf.locate(jnp.zeros(2))
    # a point off the surface: the third tier, per batch element
    with pytest.raises(jr.JaxrollError, match="not on the implicit surface") as err:
        surf.locate(jnp.asarray([0.5, 0.0, 0.0]))
    assert err.value.name == "not_on_surface"
    pts = jnp.asarray([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.6]])
    results = jax.vmap(surf.locate_result)(pts)
    assert list(jr.result_name(results)) == [
        "successful",
        "not_on_surface",
        "successful",
    ]


def test_unfound_surface_is_reported_not_silent():
    """A body outside its `bound` (only known under vmap): the ray has no root, the
    geometry is NaN and the status functions say chart_singular."""

    def status(r):
        surf = jr.ImplicitSurface(lambda x, r: jnp.sum(x**2) - r**2, r, bound=2.0)
        q = jnp.asarray([0.2, 0.1])
        return geometry_status(surf, q, 0, surf.local_geometry(q, 0))

    out = jax.vmap(status)(jnp.asarray([1.0, 3.0]))
    assert list(jr.result_name(jr._results.status_result(out))) == [
        "successful",
        "chart_singular",
    ]


def test_example_runs():
    path = Path(__file__).resolve().parent.parent / "examples" / "superquadric.py"
    spec = importlib.util.spec_from_file_location("example_superquadric", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.main(["--small"])
    assert out["max_slip"] < 1e-5 and out["max_spin"] < 1e-5
    assert out["end_error"] < 1e-7
