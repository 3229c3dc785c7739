"""Entry points as compiled programs: no host callback inside (so JAX's persistent
cache stores them), no retrace for new values of the same structure, errors raised
after the program returns (naming the failing batch element), and the persistent
cache reused by a fresh process."""

import json
import os
import re
import subprocess
import sys
import textwrap

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FLOAT64, raises_structure

import jaxroll as jr
from jaxroll import _lift

BALL_PLANE = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
ELLIPSOID_PLANE = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane())
SQUARE = np.array([[0.0, 0.0], [0.4, 0.0], [0.4, 0.4], [0.0, 0.4]])
# The same computation compiled as another program (the user's own `jit`, a round
# trip through a pose): equal to rounding, a few float32 ulps of the values.
SAME = dict(rtol=0, atol=1e-12) if FLOAT64 else dict(rtol=2e-5, atol=1e-6)


def _hlo(f, *args) -> str:
    return jax.jit(f).lower(*args).as_text()


@pytest.mark.parametrize(
    "pair", [BALL_PLANE, ELLIPSOID_PLANE], ids=["ball", "ellipsoid"]
)
def test_lift_program_has_no_host_callback(pair):
    # The general program that `jr.lift` runs, saving at t = 0 and 1 (`n_save=2`,
    # as `lift_many` and `holonomy`): the check is raised after it returns, so the
    # program itself must hold none. Interior save times are saved by the solver
    # (`jaxroll/_saving.py`), not by `diffrax.SaveAt(ts=...)`, whose own two checks
    # of `ts` would be callbacks: checked below with `n_save=101` and traced `ts`.
    curve = jr.curves.Polyline(jnp.asarray(SQUARE))
    p0 = jr.Config(jnp.zeros(5))
    args = (pair, p0, curve, np.array([0.0, 1.0]))
    opts = dict(rtol=1e-9, atol=1e-9, curve_tol=1e-8)
    opts = {k: _lift._as_option(v, jnp.float64) for k, v in opts.items()}

    def program(pair, p0, curve, ts):
        return _lift._lift_program(
            pair, p0, curve, ts, opts["rtol"], opts["atol"], opts["curve_tol"],
            None, None, None, diffrax.NoProgressMeter(),
            cb=1, margin=0.5, dt0=None, max_steps=4096, ends=(0, 1),
        )  # fmt: skip

    assert "callback" not in _hlo(program, *args).lower()
    # The public entry point (with whatever route it dispatches the pair to).
    public = lambda pair, p0, curve: jr.lift(pair, p0, curve, n_save=2, throw=False)
    assert "callback" not in _hlo(public, pair, p0, curve).lower()
    rows = lambda pair, p0, curve: jr.lift(pair, p0, curve, n_save=101, throw=False)
    assert "callback" not in _hlo(rows, pair, p0, curve).lower()
    traced = lambda p0, ts: jr.lift(pair, p0, curve, ts=ts, throw=False)
    assert "callback" not in _hlo(traced, p0, jnp.linspace(0.0, 1.0, 7)).lower()

    # Sanity of the probe: an equinox check in the same program is a host callback.
    def checked(*a):
        x = program(*a).final_state
        return eqx.error_if(x, jnp.isnan(x[0]), "x")

    assert "callback" in _hlo(checked, *args).lower()


def test_public_programs_have_no_host_callback():
    p = jr.Config(jnp.array([0.3, 0.2, 0.1, 0.4, 0.5]))
    q = jnp.array([0.3, 0.1])
    programs = {
        "rolling_fields": lambda pair, p: jr.ContactPair._rolling_fields(pair, p, True),
        "pose": lambda pair, p: jr.ContactPair._pose(pair, p, True),
        "geometry": lambda pair, p: jr._geometry._geometry_program(
            pair.obj1, q, 0, True
        ),
    }
    for name, f in programs.items():
        assert "callback" not in _hlo(f, ELLIPSOID_PLANE, p).lower(), name


def test_ball_plane_plan_has_no_host_callback():
    # Algorithm 4.1's whole plan is one program; a check left inside it (optimistix's
    # bisection bracket check once was) keeps it out of the persistent cache, so a
    # warm-cache `jr.plan` compiled it again in every process.
    p0, pf = jnp.array([0.1, 0.2, 0, 0, 0.3]), jnp.array([0.3, 0.2, 1, -0.5, 0.2])
    plan = lambda a, b: jr.plan(BALL_PLANE, a, b)
    assert "callback" not in _hlo(plan, p0, pf).lower()
    plan_many = lambda a, b: jr.plan_many(BALL_PLANE, a, b)
    assert "callback" not in _hlo(plan_many, p0[None], pf[None]).lower()


def test_convex_planner_candidates_have_no_host_callback():
    # The ellipsoid planner's first program builds balls of traced radii; building
    # them through `jr.Sphere(radius)` put its positivity check (a host callback) in.
    from jaxroll._plan._plan import _validate
    from jaxroll._plan._search import equivalent_ball_candidates

    p0 = _validate(ELLIPSOID_PLANE, jnp.array([0.1, 0.2, 0, 0, 0.3]), "p0")
    pf = _validate(ELLIPSOID_PLANE, jnp.array([0.3, 0.2, 1, -0.5, 0.2]), "pf")
    text = equivalent_ball_candidates.lower(
        ELLIPSOID_PLANE, p0, pf, jnp.array([0.9, 1.1])
    ).as_text()
    assert "callback" not in text.lower()


@pytest.fixture(scope="module")
def warm_lift():
    p0 = jnp.zeros(5)
    traj = jr.lift(ELLIPSOID_PLANE, p0, jr.curves.Polyline(jnp.asarray(SQUARE)))
    return p0, traj


def test_new_values_do_not_retrace(warm_lift):
    p0, _ = warm_lift
    traced = []
    vf = _lift._Problem.vector_field

    def counting(self, t, y, args):
        traced.append(1)
        return vf(self, t, y, args)

    pair = jr.ContactPair(jr.Ellipsoid(1.1, 0.7, 1.2), jr.Plane())
    curve = jr.curves.Polyline(jnp.asarray(1.1 * SQUARE))
    try:
        _lift._Problem.vector_field = counting
        traj = jr.lift(pair, p0, curve, rtol=1e-10, atol=1e-10)
    finally:
        _lift._Problem.vector_field = vf
    assert traced == []  # new curve, axes and tolerances: the same program
    assert traj.result == jr.RESULTS.successful
    # ...and it computed the new problem: the pose check holds to the tolerance.
    check = jr.pose_check(pair, traj, corners=curve.jump_ts)
    bound = 1e-5 if FLOAT64 else 1e-4  # float32: the poses' finite differences
    assert float(check.max_slip) < bound and float(check.max_spin) < bound


def test_user_jit_and_vmap_of_lift(warm_lift):
    p0, traj = warm_lift
    curve = jr.curves.Polyline(jnp.asarray(SQUARE))
    jitted = jax.jit(lambda p: jr.lift(ELLIPSOID_PLANE, p, curve).final_state)(p0)
    np.testing.assert_allclose(jitted, traj.final_state, **SAME)
    # throw=False under vmap: per-element codes, the good elements unaffected.
    p0s = jnp.zeros((3, 5)).at[1, 4].set(jnp.nan)
    out = jax.vmap(lambda p: jr.lift(ELLIPSOID_PLANE, p, curve, throw=False))(p0s)
    assert list(jr.result_name(out.result)) == [
        "successful",
        "nonfinite_input",
        "successful",
    ]
    np.testing.assert_allclose(out.final_state[0], traj.final_state, **SAME)
    np.testing.assert_allclose(out.final_state[2], traj.final_state, **SAME)
    # throw=True inside the user's jit: equinox's in-program check raises.
    with pytest.raises(Exception, match="contains NaN or inf"):
        jax.jit(lambda p: jr.lift(ELLIPSOID_PLANE, p, curve).final_state)(p0s[1])


def test_lift_many_error_names_the_batch_element():
    n = 4
    verts = np.zeros((n, 2, 2))
    verts[:, 1] = [[0.3, 0.1], [0.2, -0.2], [0.1, 0.3], [-0.2, 0.1]]
    p0s = np.zeros((n, 5))
    p0s[2, 4] = np.nan
    batch = eqx.filter_vmap(jr.curves.Polyline)(jnp.asarray(verts))
    with pytest.raises(jr.JaxrollError) as info:
        jr.lift_many(BALL_PLANE, jnp.asarray(p0s), batch)
    e = info.value
    assert isinstance(e, eqx.EquinoxRuntimeError)
    assert "lift_many: " in str(e) and "(batch element 2; 1 of 4 failed" in str(e)
    assert (e.index, e.count, e.name) == ((2,), 1, "nonfinite_input")


def test_pose_check_and_contact_checks_raise_after_the_program(warm_lift):
    _, traj = warm_lift
    bad = eqx.tree_at(lambda t: t.ts, traj, traj.ts.at[3].set(traj.ts[2]))
    with pytest.raises(jr.JaxrollError, match="pose_check: The save times"):
        jr.pose_check(ELLIPSOID_PLANE, bad)
    p = jr.Config(jnp.array([0.3, 0.2, 0.1, 0.4, 0.5]))
    with pytest.raises(jr.JaxrollError, match=r"normal slip v\[2\] must be 0"):
        ELLIPSOID_PLANE.velocity(p, jnp.ones(3), jnp.array([0.0, 0.0, 1.0]))
    g = ELLIPSOID_PLANE.pose(p)
    np.testing.assert_allclose(
        ELLIPSOID_PLANE.config_from_pose(g).coords,
        p.coords,
        **({} if FLOAT64 else SAME),
    )
    far = g.at[2, 3].add(0.5)  # lifted off the plane
    with pytest.raises(jr.JaxrollError, match="does not put the bodies in contact"):
        ELLIPSOID_PLANE.config_from_pose(far)


_CHILD = textwrap.dedent(
    """
    import json, logging, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import jaxroll as jr

    hits, traced = [], []
    jax.monitoring.register_event_listener(
        lambda event, **kw: hits.append(event)
        if event == "/jax/compilation_cache/cache_hits" else None
    )

    class Traced(logging.Handler):
        def emit(self, record):
            m = record.getMessage()
            if m.startswith("Finished tracing"):
                traced.append(m.split()[2])

    jax.config.update("jax_log_compiles", True)
    log = logging.getLogger("jax")
    log.addHandler(Traced())
    log.setLevel(logging.DEBUG)
    log.propagate = False
    folder = jr.enable_compilation_cache(sys.argv[1])
    assert jr.enable_compilation_cache(sys.argv[1]) == folder  # idempotent
    pair = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane())
    v = jnp.array([[0.0, 0.0], [0.3, 0.0], [0.3, 0.2]])
    traj = jr.lift(pair, jnp.zeros(5), jr.curves.Polyline(v), n_save=2)
    print(json.dumps(
        {"hits": len(hits), "traced": traced, "final": traj.final_state.tolist()}
    ))
    """
)


def test_persistent_cache_is_used_by_a_fresh_process(tmp_path):
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION")}
    runs = []
    for _ in range(2):
        proc = subprocess.run(
            [sys.executable, "-c", _CHILD, str(cache)],
            capture_output=True,
            text=True,
            env=env,
            timeout=900,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    assert any(cache.iterdir())  # entries were written
    assert runs[1]["hits"] > runs[0]["hits"]
    # The lift's program was traced (and exported: `jaxroll/_stored.py`) by the first
    # process only; the second read it back from `programs/` and found its XLA
    # compile in the cache.
    assert "flat" in runs[0]["traced"]
    assert not {"flat", "_lift_program"} & set(runs[1]["traced"]), runs[1]["traced"]
    assert any((cache / "programs").glob("*.bin"))
    np.testing.assert_array_equal(runs[0]["final"], runs[1]["final"])


# ------------------------------------------------- surface methods called eagerly


class _CountedTorus(jr.Torus):
    """A torus of its own class (so its programs are new to this process) whose chart
    counts how often it is traced or run."""

    def _embed(self, q, i):
        _CountedTorus.calls += 1
        return super()._embed(q, i)

    def _jet(self, q, i):
        _CountedTorus.calls += 1
        return super()._jet(q, i)


_CountedTorus.calls = 0
# compiled against op by op: the same operations, rounded alike to a few ulps
_ULPS = 1e-13 if jnp.zeros(()).dtype == jnp.float64 else 1e-5


def test_eager_surface_methods_run_one_program():
    # Called outside any `jit`, a surface's methods run as one compiled program:
    # the chart is traced once per method, static chart and shape (a second call with
    # new coordinates, a list, or a chart given as an integer array, does not trace
    # it again), where op-by-op each call would run it again.
    t = _CountedTorus(2.2, 0.6)
    q = jnp.array([0.3, -0.2])
    first = t.local_geometry(q, 1)
    traced = _CountedTorus.calls
    assert traced > 0
    second = t.local_geometry(q + 0.1, 1)
    also = t.local_geometry([0.4, -0.1], jnp.asarray(1, jnp.int32))
    assert _CountedTorus.calls == traced
    # the values of the methods as written (op by op), to rounding
    with jax.disable_jit():
        ref = [t.local_geometry(x, 1) for x in (q, q + 0.1, jnp.array([0.4, -0.1]))]
    assert _CountedTorus.calls > traced  # as written, it runs each time
    for got, want in zip((first, second, also), ref, strict=True):
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
            np.testing.assert_allclose(
                np.asarray(a), np.asarray(b), rtol=_ULPS, atol=_ULPS
            )
    # errors are the methods' own
    with pytest.raises(ValueError, match="charts 0..2"):
        t.embed(q, 7)
    with raises_structure(ValueError, "shape \\(2,\\)"):
        t.embed(jnp.zeros(3), 0)


def test_eager_vmap_and_grad_of_surface_methods():
    # Under an eager `jax.vmap` or `jax.grad` (no `jit` around them) the program is
    # batched or differentiated as one call; inside a `jit` the method is inlined.
    t = _CountedTorus(2.2, 0.6)
    qs = jnp.asarray(np.random.default_rng(3).uniform(-1.0, 1.0, (7, 2)))
    batched = jax.vmap(t.best_chart, (0, None))(qs, 0)
    n = _CountedTorus.calls
    again = jax.vmap(t.best_chart, (0, None))(qs[::-1], 0)
    assert _CountedTorus.calls == n  # the batched program, not traced again
    for i in range(len(qs)):
        c, qb = t.best_chart(qs[i], 0)
        assert int(batched[0][i]) == int(c) == int(again[0][len(qs) - 1 - i])
        np.testing.assert_allclose(
            np.asarray(batched[1][i]), np.asarray(qb), atol=_ULPS
        )
    # the gradient of one coordinate of the chart, against central differences
    f = lambda q: t.embed(q, 2)[0]
    g = np.asarray(jax.grad(f)(qs[0]))
    f64 = qs.dtype == jnp.float64
    eps = 1e-6 if f64 else 1e-2
    fd = [(f(qs[0] + eps * e) - f(qs[0] - eps * e)) / (2 * eps) for e in jnp.eye(2)]
    tol = 1e-7 if f64 else 1e-3
    np.testing.assert_allclose(g, np.asarray(fd), rtol=tol, atol=tol)
    # inside a jit: one nested program, traced once for two outer programs and
    # for a second point; its value is the method's as written (`forms`, declared
    # `nested=False`, runs inline)
    t2 = _CountedTorus(2.4, 0.5)  # a new class instance, the same structure
    n = _CountedTorus.calls
    jaxpr = str(jax.make_jaxpr(lambda q: t.frame(q, 0).frame)(qs[0]))
    assert "frame" in re.findall(r"name=(\w+)", jaxpr)
    traced = _CountedTorus.calls
    assert traced > n
    got = jax.jit(lambda q: (t.frame(q, 0).frame, t2.frame(q + 0.1, 0).frame))(qs[1])
    assert _CountedTorus.calls == traced
    written = jax.jit(
        lambda q: (
            jr.Torus.frame.__wrapped__(t, q, 0).frame,
            jr.Torus.frame.__wrapped__(t2, q + 0.1, 0).frame,
        )
    )(qs[1])
    for a, b in zip(got, written, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=_ULPS, atol=_ULPS)
    jaxpr = str(jax.make_jaxpr(lambda q: t.forms(q, 0).metric)(qs[0]))
    assert "forms" not in re.findall(r"name=(\w+)", jaxpr)
