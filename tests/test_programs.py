"""Programs compiled once and shared (issue 13): a second call with other surface
parameters, another point or another `throw=` traces nothing new, and checks are
result codes raised after the program returns.

Tracing is counted with `jax.monitoring`'s `jaxpr_trace_duration` events (one per
trace of a jitted function that missed JAX's tracing cache), which also counts the
small eager programs of un-jitted glue code; the persistent compilation cache does
not hide a retrace.
"""

import contextlib
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FLOAT64

import jaxroll as jr
from jaxroll._brackets import _nested_frame, _second_order_frame
from jaxroll._plan import _search
from jaxroll._plan._search import equivalent_ball_candidates, middle_radius

_TRACES: list[str] = []
_THREADS: dict[str, list[str]] = {}  # function name -> the threads that traced it
_ACTIVE = [False]


def _listener(event, duration, **kwargs):
    if _ACTIVE[0] and event.endswith("jaxpr_trace_duration"):
        name = str(kwargs.get("fun_name", "?"))
        _TRACES.append(name)
        _THREADS.setdefault(name, []).append(threading.current_thread().name)


jax.monitoring.register_event_duration_secs_listener(_listener)


@contextlib.contextmanager
def traces():
    """Collects the names of the functions traced inside the block (and in
    `_THREADS`, the threads that traced them)."""
    _TRACES.clear()
    _THREADS.clear()
    _ACTIVE[0] = True
    try:
        yield _TRACES
    finally:
        _ACTIVE[0] = False


def test_trace_counter_counts():
    # The counter itself: a new jitted function is traced once, then not again.
    f = jax.jit(lambda x: jnp.sin(x) * 3.0)
    with traces() as t:
        f(jnp.ones(3))
    assert len(t) >= 1
    with traces() as t:
        f(jnp.zeros(3))
    assert t == []


@pytest.mark.parametrize("m", [2, 3])
def test_second_order_frame_matches_nested(m):
    # The degree <= 3 frame from one second-order jvp against the nested jvps of
    # each degree (an independent route), values and cancellation scales.
    rng = np.random.default_rng(m)
    W = jnp.asarray(rng.normal(size=(m, 4, 4)))

    def fields(p):
        cols = [jnp.tanh(W[i] @ p) * p[i] + jnp.sin(p[(i + 1) % 4]) for i in range(m)]
        return jnp.stack(cols, axis=1)

    P = jnp.asarray(rng.normal(size=(6, 4)))
    for depth in (1, 2, 3):
        fast = jax.vmap(_second_order_frame(fields, m, depth))(P)
        ref = jax.vmap(_nested_frame(fields, m, depth))(P)
        for a, b in zip(fast, ref, strict=True):
            assert a.shape == b.shape
            np.testing.assert_allclose(a, b, rtol=1e-9 if FLOAT64 else 1e-4, atol=1e-9)


@pytest.fixture(scope="module")
def ball_plane_gv():
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    return pair, jr.growth_vector(pair, jnp.array([0.1, 0.2, 0.3, 0.4, 0.5]))


def test_growth_vector_one_program(ball_plane_gv):
    pair, gv = ball_plane_gv
    assert gv.growth == (2, 3, 5)
    # Another radius, point, tolerance and throw=: the same program.
    other = jr.ContactPair(jr.Sphere(2.5), jr.Plane())
    with traces() as t:
        gv2 = jr.growth_vector(
            other, jnp.array([-0.3, 1.0, 0.2, -0.1, 2.0]), rtol=1e-6, throw=False
        )
    assert t == []
    assert gv2.growth == (2, 3, 5)
    assert gv2.result == jr.RESULTS.successful


def test_growth_vector_checks_after_the_program(ball_plane_gv):
    pair, _ = ball_plane_gv
    bad = jnp.array([0.1, jnp.nan, 0.3, 0.4, 0.5])
    with traces() as t:
        gv = jr.growth_vector(pair, bad, throw=False)
        with pytest.raises(jr.JaxrollError) as err:
            jr.growth_vector(pair, bad)
    # The check is a result code of the one program, not a second program.
    assert t == []
    assert jr.result_name(gv.result) == "nonfinite_input"
    assert err.value.name == "nonfinite_input"


def test_lift_many_one_program_per_save_structure():
    # Other tolerances (given or defaulted), other save times of the same count and
    # other curves: nothing traced again. The results equal `vmap(jr.lift)`'s.
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    base = jnp.array([[0.0, 0.0], [0.5, 0.2], [0.8, -0.3]])
    batch = jax.vmap(jr.curves.Polyline)(
        base[None] * jnp.array([0.9, 1.0, 1.1])[:, None, None]
    )
    jr.lift_many(pair, jnp.zeros(5), batch, rtol=1e-7, atol=1e-7)
    jr.lift_many(pair, jnp.zeros(5), batch, ts=np.linspace(0.0, 1.0, 4))
    ts = np.array([0.0, 0.1, 0.7, 1.0])
    half = jax.vmap(jr.curves.Polyline)(batch.vertices * 0.5)
    with traces() as t:
        ends = jr.lift_many(pair, jnp.zeros(5), half, curve_tol=1e-7)
        rows = jr.lift_many(pair, jnp.zeros(5), batch, ts=ts, rtol=1e-8, atol=1e-10)
    assert t == [], t
    assert ends.states.shape == (3, 2, 5) and rows.states.shape == (3, 4, 5)
    one = jax.vmap(
        lambda c: jr.lift(pair, jnp.zeros(5), c, ts=ts, rtol=1e-8, atol=1e-10).states
    )(batch)
    np.testing.assert_allclose(
        np.asarray(rows.states), np.asarray(one), rtol=0, atol=1e-14
    )
    np.testing.assert_allclose(
        np.asarray(rows.ts), np.broadcast_to(ts, (3, 4)), atol=1e-15
    )


def test_controllability_one_program():
    rep = jr.controllability(jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0)))
    assert rep.verdict == "controllable" and rep.generic_growth == (2, 3, 5)
    with traces() as t:
        rep2 = jr.controllability(
            jr.ContactPair(jr.Sphere(1.0), jr.Sphere(3.0)), seed=1
        )
    assert t == []
    assert rep2.verdict == "controllable"


def test_planner_stages_reuse_programs_across_axes():
    pf = jr.Config(jnp.array([0.3, -1.0, 1.0, -0.5, -1.2]))
    p0 = jr.Config(jnp.array([0.2, 0.5, 0.1, 0.4, 0.4]))
    # A round ellipsoid of radius r: the middle radius is r (mean curvature 1/r).
    pair = jr.ContactPair(jr.Ellipsoid(1.5, 1.5, 1.5), jr.Plane())
    np.testing.assert_allclose(
        float(middle_radius(pair, p0, pf)), 1.5, rtol=1e-9 if FLOAT64 else 1e-6
    )
    radii = jnp.array([0.9, 1.1])
    v = equivalent_ball_candidates(pair, p0, pf, radii)
    other = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane())
    radii2 = jnp.array([1.2, 1.4])
    with traces() as t:
        middle_radius(other, p0, pf)
        v2 = equivalent_ball_candidates(other, p0, pf, radii2)
    assert t == []
    assert v.shape == v2.shape == (2, 22, 2)
    assert np.all(np.isfinite(np.asarray(v2)))


@pytest.mark.slow
def test_ellipsoid_plan_second_axes_no_retrace(monkeypatch):
    rng = np.random.default_rng(5)
    p0 = jnp.asarray(
        np.concatenate(
            [rng.uniform(-1, 1, 2) * [1.3, 3.0], rng.normal(0, 0.5, 2), [0.4]]
        )
    )
    pf = jnp.asarray([0.3, -1.0, 1.0, -0.5, -1.2])
    monkeypatch.setenv("JAXROLL_COMPILE_AHEAD", "1")
    # From empty caches: an ellipsoid plan that ran earlier in this process (another
    # test file in the same xdist worker) would leave nothing to trace.
    jax.clear_caches()
    with traces() as t:
        res = jr.plan(jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane()), p0, pf)
    assert res.status == "converged"
    # the refinement and the final lift, compiled ahead while the candidates were
    # built, traced once each, by the compile thread (not again by their calls)
    for name in ("refine_batch", "_polyline_plan"):
        assert t.count(name) == 1, t
        assert _THREADS[name][0].startswith("jaxroll-compile"), _THREADS
    with traces() as t:
        res2 = jr.plan(jr.ContactPair(jr.Ellipsoid(1.1, 0.9, 1.2), jr.Plane()), p0, pf)
    assert t == []
    assert res2.status == "converged" and float(res2.error) <= 1e-9


def test_search_rounds_of_any_size_share_one_program(monkeypatch):
    # A round of one candidate, then rounds of three (as the planners do), none
    # reaching tol = 0: every candidate of every round is refined, and the
    # refinement compiles once.
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    p0 = jr.Config(jnp.array([0.1, 0.2, 0.0, 0.0, 0.3]))
    pf = jr.Config(jnp.array([0.3, -0.2, 0.6, -0.4, 0.2]))
    line = jnp.linspace(p0.u2, pf.u2, 5)

    def make(k):
        n = 1 if k == 0 else 3
        bumps = jnp.sin(jnp.arange(1.0, n + 1.0))[:, None, None] * 0.1
        return line[None] + bumps * jnp.array([0.0, 1.0, 1.0, 1.0, 0.0])[None, :, None]

    calls = []
    real = _search.refine_batch

    def counted(*args):
        calls.append(args[3].shape)
        return real(*args)

    monkeypatch.setattr(_search, "refine_batch", counted)

    def search(tol, ready=None):
        calls.clear()
        return _search.search_rounds(
            pair, p0, pf, make, (1, 2, 3), rounds=3, n_iter=2, rtol=1e-9,
            atol=1e-9, max_steps=256, tol=tol, ready=ready,
        )  # fmt: skip

    # The refinement compiled ahead, as the planners do (`prepare` from a polyline
    # of the candidates' shape, zeros): its one trace is the compile thread's.
    monkeypatch.setenv("JAXROLL_COMPILE_AHEAD", "1")
    jax.clear_caches()  # from empty caches, whatever ran before in this process
    with traces() as t:
        ready = real.prepare(
            pair, p0, pf, jnp.zeros((1, 5, 2)), (1, 2, 3), 2, 1e-9, 1e-9, 256
        )
        v, r = search(tol=0.0, ready=ready)
    assert calls == [(1, 5, 2)] * 7
    assert t.count("refine_batch") == 1, t
    assert _THREADS["refine_batch"][0].startswith("jaxroll-compile"), _THREADS
    assert v.shape == (5, 2) and np.isfinite(r)
    # a round stops at the first candidate that reaches the target (any residual
    # passes tol = 1e9)
    search(tol=1e9)
    assert calls == [(1, 5, 2)]
    # the best of all rounds: no refined candidate ends closer than the one returned
    for cand in [make(0)[0], make(1)[0], make(1)[2]]:
        _, r_one = real(pair, p0, pf, cand[None], (1, 2, 3), 2, 1e-9, 1e-9, 256)
        assert r <= float(r_one[0]) + 1e-15
