"""Least squares through loops (jaxroll/_lsq.py): `jacobian_jvp` against plain
autodiff of the same function and a closed form, `final_residual` and `final_aux`
against the residual and aux re-evaluated at the solution, and the size of the
planners' refinement and of the leaf search's programs (one copy of the solve's
loops, not one per use of the linearisation or for the final point)."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from conftest import FLOAT64

import jaxroll as jr
from jaxroll._contact import Config
from jaxroll._lsq import final_aux, final_residual, jacobian_jvp
from jaxroll._plan._search import refine_polyline
from jaxroll._reach import _leaf_search

pytestmark = pytest.mark.skipif(not FLOAT64, reason="float64 tolerances")


def _decay(x):
    """y' = -x0 y + x1, y(0) = 1, adaptive Tsit5 to t = 1, saved at t = 0.5 and 1:
    a residual with a while loop in it. Closed form y = c + (1 - c) e^{-x0 t},
    c = x1 / x0."""
    term = diffrax.ODETerm(lambda t, y, args: -args[0] * y + args[1])
    sol = diffrax.diffeqsolve(
        term,
        diffrax.Tsit5(),
        0.0,
        1.0,
        0.1,
        jnp.ones((), x.dtype),
        args=x,
        saveat=diffrax.SaveAt(ts=jnp.array([0.5, 1.0])),
        stepsize_controller=diffrax.PIDController(rtol=1e-12, atol=1e-12),
        adjoint=diffrax.ForwardMode(),
    )
    return sol.ys - jnp.array([0.7, 0.6])


def _closed(x):
    c = x[1] / x[0]
    t = jnp.array([0.5, 1.0])
    return c + (1 - c) * jnp.exp(-x[0] * t) - jnp.array([0.7, 0.6])


def test_jacobian_jvp_values_and_derivatives():
    x = jnp.array([0.8, 0.3])
    fn = jacobian_jvp(_decay, x)
    tangent = jnp.array([0.3, -1.1])

    @jax.jit
    def everything(point):
        value, lin = jax.linearize(fn, point)  # what optimistix does (jac="fwd")
        return dict(
            value=fn(point),
            jvp=jax.jvp(fn, (point,), (tangent,)),
            jac=jax.jacfwd(fn)(point),
            lin=jax.vmap(lin)(jnp.eye(2)).T,
            ref_value=_decay(point),
            ref_jvp=jax.jvp(_decay, (point,), (tangent,)),
            closed=_closed(point),
            closed_jac=jax.jacfwd(_closed)(point),
        )

    for point in (x, jnp.array([1.7, -0.2])):
        out = everything(point)
        np.testing.assert_allclose(out["value"], out["ref_value"], rtol=0, atol=1e-15)
        np.testing.assert_allclose(out["value"], out["closed"], rtol=0, atol=1e-10)
        np.testing.assert_allclose(out["jvp"][0], out["ref_jvp"][0], atol=1e-15)
        np.testing.assert_allclose(
            out["jvp"][1], out["ref_jvp"][1], rtol=1e-12, atol=1e-14
        )
        np.testing.assert_allclose(out["jac"], out["closed_jac"], atol=1e-9)
        np.testing.assert_allclose(out["lin"], out["jac"], rtol=1e-12, atol=1e-14)
    # batched (the planners call it under lax.map and vmap)
    xs = jnp.array([[0.8, 0.3], [1.2, 0.1], [2.0, 0.5]])
    np.testing.assert_allclose(
        jax.jit(jax.vmap(jax.jacfwd(fn)))(xs),
        jax.vmap(jax.jacfwd(_closed))(xs),
        atol=1e-9,
    )


def test_levenberg_marquardt_through_jacobian_jvp():
    # The same solution as with the plain residual, and `final_residual` is the
    # residual at `sol.value` without evaluating it again.
    x0 = jnp.array([1.0, 0.0])
    fn = jacobian_jvp(_decay, x0)
    solver = optx.LevenbergMarquardt(rtol=1e-12, atol=1e-12)
    kw = dict(options=dict(jac="fwd"), max_steps=64, throw=False)
    solve = eqx.filter_jit(
        lambda f, steps: optx.least_squares(
            lambda x, a: f(x), solver, x0, **{**kw, "max_steps": steps}
        )
    )
    sol = solve(fn, 64)
    ref = solve(_decay, 64)
    assert sol.result == optx.RESULTS.successful
    np.testing.assert_allclose(sol.value, ref.value, rtol=1e-10)
    # the closed form's zero: y(0.5) = 0.7 and y(1) = 0.6
    np.testing.assert_allclose(_closed(sol.value), 0.0, atol=1e-10)
    residual = jax.jit(_decay)
    r = final_residual(sol, fn)
    np.testing.assert_allclose(r, residual(sol.value), rtol=0, atol=1e-14)
    # after a few steps too (not at the solution yet): still the residual at the
    # returned point
    early = solve(fn, 2)
    np.testing.assert_allclose(
        final_residual(early, fn), residual(early.value), rtol=0, atol=1e-14
    )
    assert float(jnp.linalg.norm(final_residual(early, fn))) > 1e-6


def _decay_with_end(x):
    """`_decay` and an aux that depends on `x` and on the solve: (x, y(0.5), y(1))."""
    r = _decay(x)
    return r, jnp.concatenate([x, r + jnp.array([0.7, 0.6])])


def test_final_aux_is_the_aux_at_the_solution():
    # With `has_aux`, the value, the aux and both tangents are those of the plain
    # function; LM through it finds the same zero, and `final_aux` is the aux at
    # `sol.value` (not one accepted step behind it), at the solution and early.
    x0 = jnp.array([1.0, 0.0])
    fn = jacobian_jvp(_decay_with_end, x0)
    tangent = jnp.array([0.3, -1.1])
    point = jnp.array([0.8, 0.3])
    got = jax.jit(lambda p: jax.jvp(fn, (p,), (tangent,)))(point)
    ref = jax.jit(lambda p: jax.jvp(_decay_with_end, (p,), (tangent,)))(point)
    leaves = jax.tree_util.tree_leaves
    assert len(leaves(got)) == len(leaves(ref)) == 4
    for a, b in zip(leaves(got), leaves(ref), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)

    solver = optx.LevenbergMarquardt(rtol=1e-12, atol=1e-12)
    solve = eqx.filter_jit(
        lambda steps: optx.least_squares(
            lambda x, a: fn(x),
            solver,
            x0,
            has_aux=True,
            options=dict(jac="fwd"),
            max_steps=steps,
            throw=False,
        )
    )
    plain = jax.jit(_decay_with_end)
    for steps in (64, 3):
        sol = solve(steps)
        residual, aux = plain(sol.value)
        np.testing.assert_allclose(final_aux(sol, fn), aux, rtol=0, atol=1e-14)
        np.testing.assert_allclose(
            final_residual(sol, lambda x: fn(x)[0]), residual, rtol=0, atol=1e-14
        )
    np.testing.assert_allclose(_closed(solve(64).value), 0.0, atol=1e-10)


def test_leaf_search_holds_one_copy_of_the_flow():
    # The leaf search's closest point comes from the solver's state, not from one
    # more flow: its program holds the flow's loop (in the Jacobian pass) and LM's.
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(1.0))
    coords0 = jnp.array([0.1, 0.2, 0.0, 0.0, 0.3])
    target = pair.pose(Config(jnp.array([0.3, 0.2, 1.0, -0.5, 0.2])), check=False)

    def search(t0):
        return _leaf_search(pair, (0, 1), 3, coords0, (0, 0), target, t0, 16)

    t, res, closest = jax.jit(search)(jnp.array([0.2, -0.4]))

    # The returned residual and closest point are those of the returned controls:
    # the flow of t X1 + t X2 again here, the same 16 Tsit5 steps, outside the
    # program, and the pose gap of its end.
    @jax.jit
    def flow_and_gap(t):
        term = diffrax.ODETerm(
            lambda s, y, args: pair.rolling_fields(Config(y), check=False)[:, :2] @ args
        )
        y = diffrax.diffeqsolve(
            term,
            diffrax.Tsit5(),
            0.0,
            1.0,
            1.0 / 16,
            coords0,
            args=t,
            stepsize_controller=diffrax.ConstantStepSize(),
        ).ys[-1]
        return y, jnp.linalg.norm((pair.pose(Config(y), check=False) - target)[:3])

    loops = lambda f: jax.jit(f).lower(jnp.zeros(2)).as_text().count("stablehlo.while")
    flow_loops, search_loops = loops(flow_and_gap), loops(search)
    assert flow_loops >= 1
    assert search_loops <= flow_loops + 1, (flow_loops, search_loops)
    y, gap = flow_and_gap(t)
    np.testing.assert_allclose(closest, y, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res, gap, rtol=1e-12, atol=1e-14)
    assert float(res) > 0.1  # off the leaf: the search ends at a real minimum


def test_refinement_program_holds_one_copy_of_the_lift():
    # `jax.linearize` of a while loop re-runs the loop in its linear function, and
    # Levenberg-Marquardt used it twice per step, plus one more lift for the final
    # residual: 19 while loops for a lift of 5. With `jacobian_jvp` and
    # `final_residual` the refinement is the lift's Jacobian pass and LM's loop.
    pair = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane())
    p0 = Config(jnp.array([0.1, 0.2, 0.0, 0.0, 0.3]))
    pf = Config(jnp.array([0.3, 0.2, 0.4, -0.3, 0.2]))
    v = jnp.array([[0.0, 0.0], [0.2, -0.1], [0.3, 0.1], [0.4, -0.3]])
    free = jnp.array([1, 2])
    opts = dict(rtol=1e-7, atol=1e-7, max_steps=256)

    def lift_end(v):
        return jr.lift(
            pair,
            p0,
            jr.curves.Polyline(v),
            on="obj2",
            n_save=2,
            throw=False,
            adjoint=diffrax.ForwardMode(),
            **opts,
        ).final.coords

    def refine(v):
        return refine_polyline(pair, p0, pf, v, free, n_iter=8, **opts)

    lift_loops = jax.jit(lift_end).lower(v).as_text().count("stablehlo.while")
    refine_loops = jax.jit(refine).lower(v).as_text().count("stablehlo.while")
    assert lift_loops >= 1
    assert refine_loops <= lift_loops + 1, (lift_loops, refine_loops)


# A ball on a ball of radius 2 and a polyline on obj2 that crosses a chart edge;
# its free vertices perturbed.
_BALLS = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))
_BB_P0 = Config(jnp.array([0.1, 0.2, 0.3, -0.2, 0.5]))
_BB_TRUE = jnp.array([[0.3, -0.2], [1.2, 0.4], [0.2, 2.9], [0.8, 0.5], [0.1, 0.9]])
_BB_FREE = jnp.array([1, 2, 3])
_BB_V = _BB_TRUE.at[_BB_FREE].add(
    jnp.array([[0.05, -0.04], [-0.03, 0.06], [0.04, 0.03]])
)
_BB_TOL = 1e-11 if FLOAT64 else 1e-6


def _bb_chart_end(vertices):
    """The end config of the chart lift (the independent route: chart ODE, chart
    switches) of the ball-ball polyline `vertices`."""
    return jr.lift(
        _BALLS,
        _BB_P0,
        jr.curves.Polyline(vertices),
        on="obj2",
        n_save=2,
        rtol=_BB_TOL,
        atol=_BB_TOL,
        route="chart",
    ).final


def test_refinement_of_a_ball_on_a_ball_reads_the_rotation_route():
    """The refinement's residual reads the end pose alone, so for a ball on a ball
    it integrates the rotation route's quaternion ODE to the end and nothing else
    (`rotation_end_pose`: no saved rows, charts or psi). Its premise, checked here:
    that end pose is the pose of `jr.lift`'s end config through the chart route, at
    a polyline crossing a chart edge of obj2 (the refinement itself: the slow test
    below)."""
    from jaxroll._rotation_lift import rotation_end_pose

    pair, tol = _BALLS, _BB_TOL
    R, c1, ok = eqx.filter_jit(
        lambda v: rotation_end_pose(
            pair, _BB_P0, jr.curves.Polyline(v), rtol=tol, atol=tol, max_steps=4096
        )
    )(_BB_V)
    assert bool(ok)
    p = _bb_chart_end(_BB_V)
    _, c1_ref, _, _ = pair.contact_frames(p)
    atol = 1e-9 if FLOAT64 else 1e-3
    np.testing.assert_allclose(c1, c1_ref, rtol=0, atol=atol)
    np.testing.assert_allclose(R, pair.pose(p)[:3, :3], rtol=0, atol=atol)


@pytest.mark.slow
def test_refinement_of_a_ball_on_a_ball_reaches_the_target():
    """Refining perturbed vertices of a polyline whose chart lift ends at pf, through
    `rotation_end_pose`, finds vertices whose independent chart lift ends at pf's
    pose (the refinement calls `rotation_end_pose` and never `jr.lift`)."""
    from jaxroll._plan import _search as search

    if not FLOAT64:
        pytest.skip("float64 tolerances")
    pair = _BALLS
    pf = _bb_chart_end(_BB_TRUE)
    _, pf_point, _, _ = pair.contact_frames(pf)
    pf_rot = pair.pose(pf, check=False)[:3, :3]
    gap = lambda vertices: search.pose_residual(
        pair, _bb_chart_end(vertices), pf_point, pf_rot
    )
    assert float(jnp.max(jnp.abs(gap(_BB_V)))) > 0.01  # a real gap to close
    calls, lift, end_pose = [], search.lift, search.rotation_end_pose

    def spy(name, fn):
        def wrapped(*args, **kwargs):
            calls.append(name)
            return fn(*args, **kwargs)

        return wrapped

    search.lift = spy("lift", lift)
    search.rotation_end_pose = spy("end pose", end_pose)
    try:
        refined, res = search.refine_polyline(
            pair, _BB_P0, pf, _BB_V, _BB_FREE, rtol=1e-10, atol=1e-10,
            max_steps=1024, n_iter=64,
        )  # fmt: skip
    finally:
        search.lift, search.rotation_end_pose = lift, end_pose
    assert calls and set(calls) == {"end pose"}, calls
    assert float(res) < 1e-8
    assert float(jnp.max(jnp.abs(gap(refined)))) < 1e-7


def test_refinement_without_a_rotation_route_reads_the_chart_end_alone():
    """Elsewhere the refinement's residual is the chart ODE's end alone
    (`chart_end_config`: `jr.lift`'s solve without the trajectory's rows, poses and
    start checks). It equals `jr.lift(..., n_save=2).final` along a plane polyline
    that takes an ellipsoid's contact point across a chart edge, and it is what the
    refinement calls."""
    from jaxroll._lift import chart_end_config
    from jaxroll._plan import _search as search

    pair = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane())
    p0 = Config(jnp.array([0.1, 0.2, 0.0, 0.0, 0.3]))
    v = 2.5 * jnp.array([[0.0, 0.0], [0.9, 0.3], [1.1, 1.6], [-0.4, 2.2]])
    tol = 1e-10 if FLOAT64 else 1e-5
    traj = jr.lift(
        pair, p0, jr.curves.Polyline(v), on="obj2", n_save=2, rtol=tol, atol=tol
    )
    assert np.any(np.asarray(traj.final.charts) != np.asarray(p0.charts))

    def chart_end(v, max_steps):
        return chart_end_config(
            pair, p0, jr.curves.Polyline(v), rtol=tol, atol=tol, max_steps=max_steps
        )

    chart_end = eqx.filter_jit(chart_end)
    end, ok = chart_end(v, 4096)
    assert bool(ok)
    np.testing.assert_array_equal(end.charts, traj.final.charts)
    np.testing.assert_allclose(end.coords, traj.final.coords, rtol=0, atol=1e-12)
    # a solve that runs out of steps is not ok
    _, bad = chart_end(v, 3)
    assert not bool(bad)

    calls, end_fn = [], search.chart_end_config

    def spy(*args, **kwargs):
        calls.append(1)
        return end_fn(*args, **kwargs)

    search.chart_end_config = spy
    try:  # traced only: which solve the refinement builds
        jax.make_jaxpr(
            lambda v: search.refine_polyline(
                pair,
                p0,
                p0,
                v,
                jnp.array([1, 2]),
                rtol=1e-8,
                atol=1e-8,
                max_steps=256,
                n_iter=2,
            )
        )(v)
    finally:
        search.chart_end_config = end_fn
    assert calls
