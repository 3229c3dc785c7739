"""Surfaces and atlases: domains, edge distances, inverses, transition maps, best
charts, and input errors. Each check is against an independent fact: the embedding
itself (a transition must land on the same point of R^3), a hand-computed distance,
or a Python loop over the unbatched function."""

import math

import equinox as eqx
import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import raises_structure

import jaxroll as jr
from jaxroll._surface import AbstractSurface

FLOAT64 = jnp.zeros(()).dtype == jnp.float64
TOL = 1e-10 if FLOAT64 else 2e-5
PI = math.pi


def sphere_fn(chart, r=1.3):
    s = jr.Sphere(r)
    return lambda q: s.embed(q, chart)


@pytest.fixture(scope="module")
def newton_atlas():
    """The sphere's two charts as user functions with no inverse: transitions come
    from the library's Gauss-Newton projection."""
    box = ((-PI / 2, -PI), (PI / 2, PI))
    return jr.Atlas(
        [
            jr.ParametricSurface(sphere_fn(0), *box),
            jr.ParametricSurface(sphere_fn(1), *box, flip_normal=True),
        ]
    )


SURFACES = {
    "sphere": jr.Sphere(1.3),
    "ellipsoid": jr.Ellipsoid(1.0, 2.0, 0.5),
    "torus": jr.Torus(2.0, 0.7),
    "cylinder": jr.Cylinder(1.3),
}


def _random_points(surface, chart, n, seed, margin=0.3):
    (ulo, vlo), (uhi, vhi) = surface.domain(chart)
    ulo, vlo, uhi, vhi = (max(min(x, 5.0), -5.0) for x in (ulo, vlo, uhi, vhi))
    rng = np.random.default_rng(seed)
    u = rng.uniform(ulo + margin, uhi - margin, n)
    v = rng.uniform(vlo + margin, vhi - margin, n)
    return jnp.asarray(np.stack([u, v], -1))


# ------------------------------------------------------------------ domains


def test_edge_distance_values():
    s = jr.Sphere(1.0)
    q = jnp.array([0.3, 0.7])
    assert float(s.edge_distance(q, 0)) == pytest.approx(PI / 2 - 0.3, abs=1e-6)
    assert float(s.edge_distance(jnp.array([-1.2, 2.5]), 1)) == pytest.approx(
        PI / 2 - 1.2, abs=1e-6
    )
    assert float(s.edge_distance(jnp.array([0.1, 3.0]), 0)) == pytest.approx(
        PI - 3.0, abs=1e-6
    )
    # Negative outside, zero on the edge.
    assert float(s.edge_distance(jnp.array([2.0, 0.0]), 0)) == pytest.approx(
        PI / 2 - 2.0, abs=1e-6
    )
    assert not bool(s.in_domain(jnp.array([2.0, 0.0])))
    assert bool(s.in_domain(q))
    # Unbounded charts.
    assert float(jr.Plane().edge_distance(jnp.array([1e6, -3.0]))) == math.inf
    c = jr.Cylinder(2.0)
    assert float(c.edge_distance(jnp.array([3.0, 1e9]), 0)) == pytest.approx(
        PI - 3.0, abs=1e-6
    )
    q1 = c.transition(jnp.array([3.0, 1e9]), 0, 1)
    assert float(c.edge_distance(q1, 1)) == pytest.approx(3.0, abs=1e-6)
    p = jr.ParametricSurface(
        lambda q: jnp.stack([q[0], q[1], q[0] * q[1]]), (-1.0, 0.0), (2.0, 1.0)
    )
    assert float(p.edge_distance(jnp.array([1.5, 0.2]))) == pytest.approx(0.2)


def test_edge_distance_traced_chart_matches_static():
    t = jr.Torus(2.0, 0.7)
    qs = _random_points(t, 0, 6, seed=0, margin=0.0)
    charts = jnp.arange(3, dtype=jnp.int32)
    traced = jax.jit(
        jax.vmap(jax.vmap(t.edge_distance, in_axes=(None, 0)), in_axes=(0, None))
    )(qs, charts)
    for a, q in enumerate(qs):
        for i in range(3):
            assert float(traced[a, i]) == pytest.approx(float(t.edge_distance(q, i)))


# ------------------------------------------------------------------ transitions


@pytest.mark.parametrize("name", sorted(SURFACES))
def test_transition_round_trip(name):
    """f_dst(transition(q)) = f_src(q), and back again gives q, for every pair of
    charts, at points well inside both."""
    s = SURFACES[name]
    trans = jax.jit(
        jax.vmap(s.transition, in_axes=(0, None, None)), static_argnums=(1, 2)
    )
    embed = jax.jit(jax.vmap(s.embed, in_axes=(0, None)), static_argnums=1)
    edge = jax.jit(jax.vmap(s.edge_distance, in_axes=(0, None)), static_argnums=1)
    checked = 0
    for src in range(s.num_charts):
        for dst in range(s.num_charts):
            q = _random_points(s, src, 40, seed=10 * src + dst)
            q2 = trans(q, src, dst)
            keep = np.asarray(edge(q2, dst)) > 0.05
            assert keep.sum() >= 10
            q, q2 = q[keep], q2[keep]
            np.testing.assert_allclose(embed(q2, dst), embed(q, src), atol=TOL)
            np.testing.assert_allclose(trans(q2, dst, src), q, atol=TOL)
            checked += 1
    assert checked == s.num_charts**2


def test_sphere_transition_closed_form():
    # Chart 0's (u, v) = (0, 0) is (r, 0, 0): f-bar with cos u cos v = -1, i.e.
    # (u, v) = (0, +-pi): on the edge of chart 1. A generic point instead:
    # f(0.3, 0.7) = f-bar(q) with sin u = -cos 0.3 sin 0.7.
    s = jr.Sphere(2.0)
    q1 = s.transition(jnp.array([0.3, 0.7]), 0, 1)
    u = math.asin(-math.cos(0.3) * math.sin(0.7))
    v = math.atan2(math.sin(0.3), -math.cos(0.3) * math.cos(0.7))
    np.testing.assert_allclose(q1, [u, v], atol=TOL)


def test_atlas_newton_transitions(newton_atlas):
    """An Atlas of two user charts with no inverse: Gauss-Newton transitions agree with
    the sphere's closed-form ones and round-trip."""
    sphere = jr.Sphere(1.3)
    trans = jax.jit(
        jax.vmap(newton_atlas.transition, in_axes=(0, None, None)),
        static_argnums=(1, 2),
    )
    for src, dst in ((0, 1), (1, 0)):
        q = _random_points(sphere, src, 12, seed=src, margin=0.2)
        q_exact = jax.vmap(sphere.transition, in_axes=(0, None, None))(q, src, dst)
        keep = np.asarray(jax.vmap(sphere.edge_distance, (0, None))(q_exact, dst)) > 0.2
        q, q_exact = q[keep], q_exact[keep]
        q2 = trans(q, src, dst)
        np.testing.assert_allclose(q2, q_exact, atol=1e-8 if FLOAT64 else 1e-4)
        np.testing.assert_allclose(
            trans(q2, dst, src), q, atol=1e-8 if FLOAT64 else 1e-4
        )


def test_atlas_geometry_matches_sphere(newton_atlas):
    """The atlas chart 1 carries flip_normal, so its frame and forms equal Sphere's."""
    sphere = jr.Sphere(1.3)
    q = jnp.array([0.4, -1.1])
    for chart in (0, 1):
        a = jr.geometry(newton_atlas, q, chart)
        b = jr.geometry(sphere, q, chart)
        for fa, fb in (
            (a.frame, b.frame),
            (a.metric, b.metric),
            (a.torsion, b.torsion),
        ):
            np.testing.assert_allclose(fa, fb, atol=TOL)


def test_generic_inverse_matches_closed_form():
    """The default Gauss-Newton projection against Ellipsoid's closed-form inverse."""
    e = jr.Ellipsoid(1.0, 2.0, 0.5)
    q = _random_points(e, 0, 8, seed=3, margin=0.4)
    for chart in (0, 1):
        pts = jax.vmap(e.embed, (0, None))(q, chart)
        closed = jax.vmap(e.inverse, (0, None))(pts, chart)
        generic = jax.jit(
            jax.vmap(lambda x, c=chart: AbstractSurface.inverse(e, x, c))
        )(pts)
        np.testing.assert_allclose(closed, q, atol=TOL)
        np.testing.assert_allclose(generic, q, atol=1e-8 if FLOAT64 else 1e-3)


def test_inverse_projects_off_surface_points():
    s = jr.Sphere(2.0)
    q = jnp.array([0.3, -0.5])
    np.testing.assert_allclose(s.inverse(3.0 * s.embed(q, 0), 0), q, atol=TOL)
    np.testing.assert_allclose(jr.Plane().inverse(jnp.array([1.0, 2.0, 5.0])), [1, 2])


# ------------------------------------------------------------------ best chart


def test_best_chart_sphere():
    s = jr.Sphere(1.0)
    for q, chart, expected in (
        (jnp.array([1.5, 0.2]), 0, 1),  # near chart 0's pole
        (jnp.array([0.1, 3.1]), 0, 1),  # near chart 0's seam v = pi
        (jnp.array([0.1, 0.2]), 0, 0),
        (jnp.array([1.5, 0.1]), 1, 0),  # near chart 1's pole
    ):
        best, qb = s.best_chart(q, chart)
        assert int(best) == expected
        np.testing.assert_allclose(s.embed(qb, expected), s.embed(q, chart), atol=TOL)
        assert float(s.edge_distance(qb, expected)) >= float(s.edge_distance(q, chart))
        # Traced chart index gives the same answer.
        best_t, qb_t = jax.jit(lambda q, c: s.best_chart(q, c))(q, jnp.int32(chart))
        assert int(best_t) == expected
        np.testing.assert_allclose(qb_t, qb, atol=TOL)
    best, qb = jr.Plane().best_chart(jnp.array([4.0, 5.0]), 0)
    assert int(best) == 0
    np.testing.assert_allclose(qb, [4.0, 5.0])


def test_every_chart_sphere_closed_form():
    # A point x on the unit sphere has chart-1 coordinates u' = arcsin(x_1),
    # v' = atan2(x_2, -x_0), from chart 1's (-cos u' cos v', sin u', cos u' sin v');
    # edge distances are min(pi/2 - |u|, pi - |v|).
    s = jr.Sphere(2.0)
    u, v = 0.4, -2.5
    x = np.array([np.cos(u) * np.cos(v), -np.cos(u) * np.sin(v), np.sin(u)])
    u1 = np.arcsin(x[1])
    v1 = np.arctan2(x[2], -x[0])
    qs, dists = jax.jit(lambda p: s.every_chart(p))(jnp.asarray(2.0 * x))
    np.testing.assert_allclose(qs, [[u, v], [u1, v1]], atol=TOL)
    want = [min(PI / 2 - abs(a), PI - abs(b)) for a, b in ((u, v), (u1, v1))]
    np.testing.assert_allclose(dists, want, atol=TOL)
    best, qb = s.best_chart(jnp.array([u, v]), 0)
    assert int(best) == int(np.argmax(want))
    np.testing.assert_allclose(qb, qs[int(best)], atol=TOL)


def test_torus_atlas_covers_the_torus():
    """Every point of the torus is at least pi/4 inside some chart (charts 0 and 1
    alone left (pi, 0) and (0, pi) of chart 0 uncovered)."""
    t = jr.Torus(2.0, 0.7)
    g = np.linspace(-PI, PI, 41)
    qs = jnp.asarray(np.stack(np.meshgrid(g, g), -1).reshape(-1, 2))
    best, qb = jax.jit(jax.vmap(lambda q: t.best_chart(q, 0)))(qs)
    margins = jax.vmap(t.edge_distance)(qb, best)
    assert float(jnp.min(margins)) >= PI / 4 - 1e-5
    pts = jax.vmap(t.embed)(qs)
    np.testing.assert_allclose(jax.vmap(t.embed)(qb, best), pts, atol=1e-5)


# ------------------------------------------------------------------ batching


def test_jit_vmap_matches_loop():
    s = jr.Ellipsoid(1.0, 2.0, 0.5)
    qs = _random_points(s, 0, 5, seed=7)
    charts = jnp.asarray([0, 1, 1, 0, 1], jnp.int32)
    funcs = {
        "embed": lambda q, c: s.embed(q, c),
        "edge_distance": lambda q, c: s.edge_distance(q, c),
        "inverse": lambda q, c: s.inverse(s.embed(q, 0), c),
        "transition": lambda q, c: s.transition(q, 0, c),
        "best_chart": lambda q, c: s.best_chart(q, c),
    }
    for name, f in funcs.items():
        batched = jax.jit(jax.vmap(f))(qs, charts)
        for k in range(len(qs)):
            looped = f(qs[k], int(charts[k]))
            for b, lp in zip(
                jax.tree.leaves(batched), jax.tree.leaves(looped), strict=True
            ):
                np.testing.assert_allclose(b[k], lp, atol=TOL, err_msg=name)


def test_shape_parameters_are_vmappable():
    radii = jnp.array([0.5, 1.0, 2.0])
    q = jnp.array([0.2, 0.3])
    pts = jax.vmap(lambda r: jr.Sphere(r).embed(q))(radii)
    np.testing.assert_allclose(pts, radii[:, None] * jr.Sphere(1.0).embed(q)[None])


# ------------------------------------------------------------------ errors


@pytest.mark.parametrize(
    "make",
    [
        lambda: jr.Sphere(0.0),
        lambda: jr.Sphere(-1.0),
        lambda: jr.Ellipsoid(1.0, -2.0, 1.0),
        lambda: jr.Cylinder(0.0),
        lambda: jr.Torus(2.0, -0.5),
        lambda: jr.Disk(-1.0),
    ],
)
def test_nonpositive_parameters(make):
    with pytest.raises(ValueError, match="must be positive"):
        make()


def test_bad_parameters():
    with pytest.raises(ValueError, match="must be finite"):
        jr.Sphere(float("nan"))
    with pytest.raises(ValueError, match="need R > r"):
        jr.Torus(1.0, 2.0)
    with raises_structure(TypeError, "must be a number"):
        jr.Sphere("one")


def test_user_function_errors():
    with pytest.raises(
        ValueError, match=r"must return a point of shape \(3,\), got \(2,\)"
    ):
        jr.ParametricSurface(lambda q: q, (-1, -1), (1, 1))

    def untraceable(q):
        return jnp.asarray([float(q[0]), float(q[1]), 0.0])

    with pytest.raises(TypeError, match="could not be traced by JAX"):
        jr.ParametricSurface(untraceable, (-1, -1), (1, 1))
    with raises_structure(TypeError, "must be callable"):
        jr.ParametricSurface(3.0)
    with pytest.raises(ValueError, match="need lower < upper"):
        jr.ParametricSurface(lambda q: jnp.stack([q[0], q[1], q[0]]), (1, 0), (0, 1))
    with pytest.raises(TypeError, match="one-chart surface"):
        jr.Atlas([jr.Sphere(1.0)])
    with pytest.raises(ValueError, match="at least one chart"):
        jr.Atlas([])


def test_chart_and_q_errors():
    s = jr.Sphere(1.0)
    with pytest.raises(ValueError, match=r"charts 0\.\.1, got chart=2"):
        s.embed(jnp.zeros(2), 2)
    with pytest.raises(ValueError, match=r"charts 0\.\.2, got chart=3"):
        jr.Torus().transition(jnp.zeros(2), 0, 3)
    with raises_structure(TypeError, "scalar integer"):
        s.edge_distance(jnp.zeros(2), jnp.float32(1.0))
    with raises_structure(ValueError, r"shape \(2,\), got shape \(3,\)"):
        jr.geometry(s, jnp.zeros(3))


def test_parametric_surface_params_differentiable():
    """`params` are pytree leaves: the derivative of a point with respect to them."""
    surf = jr.ParametricSurface(
        lambda q, a: jnp.stack([q[0], q[1], a * q[0] ** 2]), params=jnp.asarray(2.0)
    )
    grads = eqx.filter_grad(lambda s: s.embed(jnp.array([0.5, 0.1]))[2])(surf)
    assert float(grads.params) == pytest.approx(0.25)


# ------------------------------------------------ geometry hooks of a user surface

HOOK_CALLS: list[str] = []


class _HookedBall(AbstractSurface):
    """A user surface: the paper's two sphere charts with its own closed-form frame
    and geometry hooks (MATH.md section 1, written out here), which record that the
    library called them (at trace time)."""

    r: jax.Array

    @property
    def num_charts(self):
        return 2

    @property
    def sphere_radius(self):
        return self.r

    def domain(self, i):
        return (-PI / 2, -PI), (PI / 2, PI)

    def orientation(self, i):
        return 1 if i == 0 else -1

    def _embed(self, q, i):
        return self.r * self._unit(q, i)[0]

    def _unit(self, q, i):
        cu, su, cv, sv = jnp.cos(q[0]), jnp.sin(q[0]), jnp.cos(q[1]), jnp.sin(q[1])
        if i == 0:
            return jnp.stack([cu * cv, -cu * sv, su]), jnp.stack(
                [-su * cv, su * sv, cu]
            )
        return jnp.stack([-cu * cv, su, cu * sv]), jnp.stack([su * cv, cu, -su * sv])

    def _frame(self, q, i):
        HOOK_CALLS.append("frame")
        n, x = self._unit(q, i)
        F = jnp.stack([x, jnp.cross(n, x), n], axis=1)
        return jr.PointFrame(self.r * n, F, jnp.abs(jnp.cos(q[0])))

    def _geometry(self, q, i):
        HOOK_CALLS.append("geometry")
        first = self._frame(q, i)
        cu, su = jnp.cos(q[0]), jnp.sin(q[0])
        sign = 1.0 if i == 0 else -1.0
        z = jnp.zeros_like(cu)
        metric = jnp.stack(
            [jnp.stack([self.r + z, z]), jnp.stack([z, sign * self.r * cu])]
        )
        return jr.Geometry(
            point=first.point,
            frame=first.frame,
            metric=metric,
            curvature=jnp.eye(2) / self.r,
            torsion=jnp.stack([z, -su / (self.r * cu)]),
            jacobian=jax.jacfwd(lambda q: self._embed(q, i))(q),
            normal_scale=first.normal_scale,
        )


def _hooks_fresh():
    """Forget the recorded hook calls and JAX's traces. Inside a program the
    surfaces' methods are nested programs traced once per structure
    (`jaxroll._stored.eager_program`), so a hook that an earlier program traced would
    not be traced, and recorded, again."""
    HOOK_CALLS.clear()
    jax.clear_caches()


@pytest.mark.skipif(not FLOAT64, reason="float64 tolerances")
def test_user_geometry_hooks_are_used_by_lifts_and_brackets():
    """A user surface's hooks are what lifts and brackets read: the hooks run, and
    the numbers equal those of `jr.Sphere` on the same pair (and the lift has no
    slip, MATH.md section 2's pose check)."""
    ball = _HookedBall(jnp.asarray(1.0))
    mine = jr.ContactPair(ball, jr.Plane())
    ref = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    p0 = jnp.array([0.2, 0.1, 0.0, 0.0, 0.3])
    curve = jr.curves.Polyline(jnp.array([[0.0, 0.0], [0.6, 0.1], [0.5, 0.7]]))

    _hooks_fresh()
    traj = jr.lift(mine, p0, curve, n_save=201, route="chart")
    assert "geometry" in HOOK_CALLS and "frame" in HOOK_CALLS
    traj_ref = jr.lift(ref, p0, curve, n_save=201, route="chart")
    np.testing.assert_allclose(traj.poses, traj_ref.poses, atol=1e-9)
    check = jr.pose_check(mine, traj, curve.jump_ts)
    assert float(check.max_slip) < 1e-5 and float(check.max_spin) < 1e-5
    # The ball declares `sphere_radius`, so the default route is the rotation one,
    # which reads the user's frames (charts and psi) and gives the same poses.
    _hooks_fresh()
    traj_rot = jr.lift(mine, p0, curve, n_save=201)
    assert "frame" in HOOK_CALLS
    np.testing.assert_allclose(traj_rot.poses, traj_ref.poses, atol=1e-9)

    _hooks_fresh()
    gv = jr.growth_vector(mine, p0)
    assert "geometry" in HOOK_CALLS
    gv_ref = jr.growth_vector(ref, p0)
    assert gv.growth == gv_ref.growth == (2, 3, 5)
    np.testing.assert_allclose(gv.frame, gv_ref.frame, rtol=1e-10, atol=1e-10)


class _FormsBall(_HookedBall):
    """The hooked ball with a `_forms` hook of its own as well."""

    def _forms(self, q, i):
        HOOK_CALLS.append("forms")
        g = self._geometry(q, i)
        return jr.Forms(metric=g.metric, curvature=g.curvature, torsion=g.torsion)


def test_user_forms_hook_is_what_the_rolling_equations_read():
    """A user's `_forms` hook is what `pair.rolling_fields`, `pair.velocity`,
    `pair.relative_curvature` and the chart lift read (their numbers equal
    `jr.Sphere`'s), while a surface without one gets the forms of its `_geometry`
    (`surface.forms` equals `local_geometry`)."""
    ball = _FormsBall(jnp.asarray(1.0))
    mine = jr.ContactPair(ball, jr.Plane())
    ref = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    p0 = jnp.array([0.2, 0.1, 0.0, 0.0, 0.3])
    _hooks_fresh()
    fields = mine.rolling_fields(p0)
    assert "forms" in HOOK_CALLS
    np.testing.assert_allclose(fields, ref.rolling_fields(p0), rtol=1e-13, atol=1e-13)
    omega = jnp.array([0.3, -0.2, 0.1])
    for method, args in (("velocity", (omega,)), ("relative_curvature", ())):
        _hooks_fresh()
        value = getattr(mine, method)(p0, *args)
        assert "forms" in HOOK_CALLS, method
        np.testing.assert_allclose(
            value, getattr(ref, method)(p0, *args), rtol=1e-13, atol=1e-13
        )
    # the chart lift's right-hand side: traced only (its numbers are those of the
    # forms above; lifts of a hooked ball are checked by the test above)
    curve = jr.curves.Polyline(jnp.array([[0.0, 0.0], [0.6, 0.1], [0.5, 0.7]]))
    _hooks_fresh()
    jax.make_jaxpr(
        lambda p: jr.lift(mine, p, curve, n_save=2, route="chart").final_state
    )(p0)
    assert "forms" in HOOK_CALLS
    # without the hook: the forms of the user's `_geometry`
    plain = _HookedBall(jnp.asarray(1.0))
    _hooks_fresh()
    f = plain.forms(p0[:2], 1)
    assert "geometry" in HOOK_CALLS and "forms" not in HOOK_CALLS
    g = plain.local_geometry(p0[:2], 1)
    for a, b in (
        (f.metric, g.metric),
        (f.curvature, g.curvature),
        (f.torsion, g.torsion),
    ):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_user_geometry_hooks_are_used_by_planning():
    """Planning with the user ball (it declares `sphere_radius`, so the ball
    planner applies) calls its hooks and reaches the target's pose."""
    ball = _HookedBall(jnp.asarray(1.0))
    pair = jr.ContactPair(ball, jr.Plane())
    p0 = jnp.zeros(5)
    pf = jnp.array([0.5, 1.0, 2.0, -1.0, 0.3])
    _hooks_fresh()
    plan = jr.plan(pair, p0, pf)
    assert "frame" in HOOK_CALLS
    assert plan.status == "converged"
    end = jr.Config(plan.trajectory.final_state, plan.trajectory.final_charts)
    np.testing.assert_allclose(pair.pose(end), pair.pose(pf), atol=1e-7)


def test_declared_capabilities():
    """`ParametricSurface(flat=True)` and `Atlas(sphere_radius=r)` declare the
    capabilities; a geodesic on the declared sphere is then the closed-form great
    circle, equal to the one on `jr.Sphere`."""
    plane = jr.ParametricSurface(
        lambda q: jnp.stack([q[0], q[1], jnp.zeros_like(q[0])]), flat=True
    )
    assert plane.flat and not jr.ParametricSurface(lambda q: plane._embed(q, 0)).flat
    r = 1.3
    atlas = jr.Atlas(
        [
            jr.ParametricSurface(sphere_fn(0, r), (-PI / 2, -PI), (PI / 2, PI)),
            jr.ParametricSurface(
                sphere_fn(1, r), (-PI / 2, -PI), (PI / 2, PI), flip_normal=True
            ),
        ],
        sphere_radius=r,
    )
    assert atlas.strictly_convex and float(atlas.sphere_radius) == float(
        jnp.asarray(r, atlas.sphere_radius.dtype)
    )
    assert jr.Atlas(atlas.charts).sphere_radius is None
    start = jnp.array([0.2, 0.4])
    g = jr.curves.Geodesic(atlas, start, 0.7, 1.5)
    g_ref = jr.curves.Geodesic(jr.Sphere(r), start, 0.7, 1.5)
    assert g.solution is None
    for t in (0.0, 0.5, 1.0):
        np.testing.assert_allclose(g(t), g_ref(t), atol=1e-8)


# ------------------------------------------------------- branch-free charts

BRANCH_FREE = dict(SURFACES, superquadric=jr.Superquadric(1.0, 0.8, 0.6, 0.5, 0.5))
HOOKS = ("embed", "jet", "frame", "local_geometry")


def _cond_branch_counts(jaxpr) -> list[int]:
    """Branch counts of every `cond` (`lax.switch`) in a jaxpr, nested ones too."""
    counts = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "cond":
            counts.append(len(eqn.params["branches"]))
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            counts += _cond_branch_counts(sub)
    return counts


@pytest.fixture(scope="module")
def traced_chart_hooks():
    """One jitted program per hook: a hook at a traced chart, and the same hook
    dispatched by hand with `lax.switch` over its static-chart calls (the generic
    route); `inverse` of the embedded point both ways too."""

    def both(surface, name, q, chart):
        fn = lambda q, c: getattr(surface, name)(q, c)
        branches = [lambda q, i=i: fn(q, i) for i in range(surface.num_charts)]
        return fn(q, chart), jax.lax.switch(chart, branches, q)

    def inverse(surface, q, chart):
        point = surface.embed(q, chart)
        branches = [
            lambda x, i=i: surface.inverse(x, i) for i in range(surface.num_charts)
        ]
        return surface.inverse(point, chart), jax.lax.switch(chart, branches, point)

    return (
        eqx.filter_jit(both),
        eqx.filter_jit(inverse),
    )


@pytest.mark.parametrize("name", sorted(BRANCH_FREE))
def test_branch_free_charts_match_the_switch(name, traced_chart_hooks):
    """The built-ins take a traced chart in their hooks (`branch_free_charts`): at
    every chart their values equal the generic `lax.switch` over the static-chart
    calls, and the traced-chart program of `local_geometry` has no switch over the
    atlas (a user `jr.Atlas`, whose charts are opaque functions, keeps one)."""
    surface = BRANCH_FREE[name]
    assert surface.branch_free_charts
    both, inverse = traced_chart_hooks
    margin = 0.3 if name != "superquadric" else 0.2
    for i in range(surface.num_charts):
        chart = jnp.asarray(i, jnp.int32)
        for q in _random_points(surface, i, 3, seed=i, margin=margin):
            for hook in HOOKS:
                got, ref = both(surface, hook, q, chart)
                for a, b in zip(
                    jax.tree.leaves(got), jax.tree.leaves(ref), strict=True
                ):
                    np.testing.assert_allclose(a, b, rtol=TOL, atol=TOL)
            got, ref = inverse(surface, q, chart)
            np.testing.assert_allclose(got, ref, atol=TOL)
            np.testing.assert_allclose(got, q, atol=1e-8 if FLOAT64 else 1e-4)
    q = jnp.array([0.1, 0.2])
    geometry = lambda q, c: surface.local_geometry(q, c)
    counts = _cond_branch_counts(jax.make_jaxpr(geometry)(q, jnp.int32(0)).jaxpr)
    assert surface.num_charts not in counts, counts


def test_user_atlas_keeps_the_switch(newton_atlas):
    assert not newton_atlas.branch_free_charts
    geometry = lambda q, c: newton_atlas.local_geometry(q, c)
    jaxpr = jax.make_jaxpr(geometry)(jnp.array([0.1, 0.2]), jnp.int32(0)).jaxpr
    assert 2 in _cond_branch_counts(jaxpr)
