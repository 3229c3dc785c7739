"""Fuzz test of the public API with random bad inputs (issue 7): at least 10^4 cases
per run, each of which must end in a *clear* error -- a `ValueError`/`TypeError`
at trace time naming what was wrong, an `equinox` runtime error with one of the
library's messages, or a non-success code (`pair.status`, `jr.RESULTS`) -- and never
in a silent NaN, a silently accepted bad input, or a hang.

Cheap by construction: value-level cases are batched through vmapped code paths
(`pair.status`, `jr.lift_many(throw=False)`) and counted by code; trace-time cases
run in-process; runtime checks under jit reuse one compiled function per kind. The
summary is printed (see `pytest -s`) and written as JSON to the test's temporary
folder, or to `$JAXROLL_FUZZ_SUMMARY` (`bench/bench_fuzz.py` sets it to
`bench/results/fuzz.json`; the tests themselves never write there).
"""

import faulthandler
import json
import math
import os
import pathlib
import time
from collections import Counter

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import TYPECHECK
from jaxtyping import TypeCheckError

import jaxroll as jr
from jaxroll import curves

PI = math.pi
SEED = 20240607
HANG_S = 120.0  # a single case (or one batch) taking longer than this is a hang
SUMMARY_ENV = "JAXROLL_FUZZ_SUMMARY"  # where test_fuzz_summary writes its JSON
RUNTIME = (eqx.EquinoxRuntimeError, jax.errors.JaxRuntimeError)
STRUCTURE = (ValueError, TypeError)


class Tally:
    """Outcome counts per group; `failures` keeps a few examples of each bad kind."""

    def __init__(self):
        self.groups: dict[str, Counter] = {}
        self.failures: list[str] = []
        self.slowest = 0.0
        self.start = time.perf_counter()

    def add(self, group, outcome, n=1, detail=None):
        self.groups.setdefault(group, Counter())[outcome] += int(n)
        if outcome != "clear" and detail is not None and len(self.failures) < 40:
            self.failures.append(f"{group}: {outcome}: {detail}")

    def timed(self, seconds):
        self.slowest = max(self.slowest, seconds)
        return seconds > HANG_S

    def total(self, outcome=None):
        return sum(
            sum(c.values()) if outcome is None else c[outcome]
            for c in self.groups.values()
        )


@pytest.fixture(scope="module")
def tally():
    t = Tally()
    faulthandler.dump_traceback_later(1800, exit=True)  # a real hang fails the run
    yield t
    faulthandler.cancel_dump_traceback_later()


def run_case(tally, group, fn, *, messages=(), expect=STRUCTURE):
    """One in-process case that must raise `expect` with a message containing all of
    `messages`."""
    t0 = time.perf_counter()
    try:
        out = jax.block_until_ready(fn())
    except expect as e:
        text = str(e)
        missing = [m for m in messages if m not in text]
        if TYPECHECK and isinstance(e, TypeCheckError):
            missing = []  # the hook's check of the annotations came first
        if missing or not text.strip():
            tally.add(group, "unclear", detail=f"{type(e).__name__}: {text[:200]}")
        else:
            tally.add(group, "clear")
    except Exception as e:  # noqa: BLE001 - any other error is an unclear one
        tally.add(group, "unclear", detail=f"{type(e).__name__}: {str(e)[:200]}")
    else:
        leaves = [
            np.asarray(x) for x in jax.tree_util.tree_leaves(out) if eqx.is_array(x)
        ]
        nan = any(
            np.issubdtype(x.dtype, np.floating) and not np.all(np.isfinite(x))
            for x in leaves
        )
        tally.add(group, "silent_nan" if nan else "silent_accept", detail=str(fn))
    if tally.timed(time.perf_counter() - t0):
        tally.add(group, "hang", detail=str(fn))


# ------------------------------------------------- value level: status codes

BALL = jr.Sphere(1.0)
BALL_PLANE = jr.ContactPair(BALL, jr.Plane())


def graph_chart(q, c):
    return jnp.stack([q[0], q[1], c[0] * q[0] ** 2 + c[1] * q[1] ** 2])


def cup_chart(q):
    return BALL.embed(q, 0)


GRAPH = jr.ParametricSurface(graph_chart, (-2.0, -2.0), (2.0, 2.0), params=jnp.ones(2))
CUP = jr.ParametricSurface(cup_chart, (-PI / 2, -PI), (PI / 2, PI), flip_normal=True)
PAIRS = {
    "ball_plane": BALL_PLANE,
    "ellipsoid_torus": jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Torus(2.0, 0.5)),
    "graph_plane": jr.ContactPair(GRAPH, jr.Plane()),
    "ball_in_cup": jr.ContactPair(BALL, CUP),
}
STATUS = eqx.filter_jit(eqx.filter_vmap(jr.ContactPair.status))


def chart_box(surface, chart):
    lo, hi = surface.domain(chart)
    lo, hi = np.maximum(lo, -2.0), np.minimum(hi, 2.0)
    w = hi - lo
    return lo + 0.1 * w, hi - 0.1 * w


def valid_configs(rng, pair, n):
    coords = np.zeros((n, 5))
    charts = np.zeros((n, 2), np.int32)
    for body, surf in enumerate((pair.obj1, pair.obj2)):
        c = rng.integers(0, surf.num_charts, n)
        charts[:, body] = c
        for k in range(surf.num_charts):
            lo, hi = chart_box(surf, k)
            m = c == k
            coords[m, 2 * body : 2 * body + 2] = rng.uniform(lo, hi, (m.sum(), 2))
    coords[:, 4] = rng.uniform(-PI, PI, n)
    return coords, charts


def spoil_configs(rng, pair, coords, charts, params):
    """Spoil every configuration (or its pair's parameters) in one random way;
    returns the kind of each and the set of acceptable status codes."""
    n = coords.shape[0]
    kinds = ["nan", "inf", "chart"]
    # (every chart of these pairs' bounded surfaces is bounded on both sides of u or
    # of v, the same in all its charts)
    if any(np.isfinite(pair.obj1.domain(0)[1])):
        kinds.append("outside1")
    if any(np.isfinite(pair.obj2.domain(0)[1])):
        kinds.append("outside2")
    if isinstance(pair.obj1, (jr.Sphere, jr.Ellipsoid)):
        kinds.append("pole")
    if params is not None:
        kinds.append("nan_param")
    choice = rng.choice(kinds, n)
    allowed = []
    for i, kind in enumerate(choice):
        if kind == "nan":
            coords[i, rng.integers(0, 5)] = np.nan
            allowed.append({1})
        elif kind == "inf":
            coords[i, rng.integers(0, 5)] = rng.choice([np.inf, -np.inf])
            allowed.append({1})
        elif kind == "chart":
            body = rng.integers(0, 2)
            m = (pair.obj1, pair.obj2)[body].num_charts
            charts[i, body] = rng.choice([-5, -1, m, m + 3])
            allowed.append({2})
        elif kind.startswith("outside"):
            body = int(kind[-1]) - 1
            lo, hi = (pair.obj1, pair.obj2)[body].domain(int(charts[i, body]))
            j = rng.choice([k for k in range(2) if np.isfinite(hi[k])])
            side = rng.choice([-1, 1])
            edge = hi[j] if side > 0 else lo[j]
            coords[i, 2 * body + j] = edge + side * rng.uniform(1e-6, 3.0)
            allowed.append({2, 3})
        elif kind == "pole":
            coords[i, 0] = rng.choice([-PI / 2, PI / 2])
            allowed.append({2, 3})
        elif kind == "nan_param":
            leaf = rng.integers(0, len(params))
            params[leaf][i] = rng.choice([np.nan, np.inf])
            allowed.append({1})
    return choice, allowed


def batched_pair(pair, n, params):
    """`pair` with every floating leaf repeated n times (rows of `params`)."""
    leaves, treedef = jax.tree_util.tree_flatten(pair)
    out, k = [], 0
    for x in leaves:
        if eqx.is_inexact_array(x):
            out.append(jnp.asarray(params[k]).reshape((n,) + x.shape))
            k += 1
        else:
            out.append(x)
    return jax.tree_util.tree_unflatten(treedef, out)


def pair_params(pair, n):
    leaves = [x for x in jax.tree_util.tree_leaves(pair) if eqx.is_inexact_array(x)]
    return [np.repeat(np.asarray(x)[None], n, 0).reshape(n, -1) for x in leaves]


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_fuzz_status_codes(tally, name):
    """Bad configurations (NaN/inf, outside a chart, a pole, a chart index out of
    range, NaN surface parameters) get a non-zero status code, the one for their
    kind; a conforming pair gets code 4 at valid configurations."""
    pair = PAIRS[name]
    rng = np.random.default_rng([SEED, len(name)])
    n = 1536
    coords, charts = valid_configs(rng, pair, n)
    params = pair_params(pair, n) if name != "ball_plane" else None
    if name == "ball_in_cup":
        half = n // 2  # half valid (conforming contact), half spoiled
        kinds, allowed = spoil_configs(
            rng, pair, coords[half:], charts[half:], [p[half:] for p in params]
        )
        kinds = np.concatenate([["conforming"] * half, kinds])
        allowed = [{4}] * half + allowed
    else:
        kinds, allowed = spoil_configs(rng, pair, coords, charts, params)
    pairs = batched_pair(pair, n, params if params else pair_params(pair, n))
    t0 = time.perf_counter()
    codes = np.asarray(
        STATUS(pairs, jr.Config(jnp.asarray(coords), jnp.asarray(charts)))
    )
    if tally.timed(time.perf_counter() - t0):
        tally.add(f"status/{name}", "hang", n)
    for code, kind, ok in zip(codes, kinds, allowed, strict=True):
        if code == 0:
            tally.add(f"status/{name}", "silent_accept", detail=kind)
        elif int(code) in ok:
            tally.add(f"status/{name}", "clear")
        else:
            tally.add(f"status/{name}", "wrong_code", detail=f"{kind}: {code}")
    assert tally.groups[f"status/{name}"]["clear"] == n, tally.failures


# The same jitted library functions as test_errors.py: shared compiled programs.
FIELDS = eqx.filter_jit(jr.ContactPair.rolling_fields)
PAIR_MESSAGES = {
    1: "contains NaN or inf",
    2: "outside the domain of its chart",
    3: "chart is singular at the point",
    4: "relative curvature K1 + K2~ is singular",
}


@pytest.mark.parametrize("name", ["ball_plane"])
def test_fuzz_checked_fields_raise_the_status_message(tally, name):
    """The checked path raises exactly when the status is non-zero, with its
    message (one compiled function, many values)."""
    pair = PAIRS[name]
    rng = np.random.default_rng([SEED, 7, len(name)])
    n = 25
    coords, charts = valid_configs(rng, pair, n)
    _, allowed = spoil_configs(rng, pair, coords, charts, None)
    codes = np.asarray(
        STATUS(
            batched_pair(pair, n, pair_params(pair, n)),
            jr.Config(jnp.asarray(coords), jnp.asarray(charts)),
        )
    )
    for i in range(n):
        p = jr.Config(jnp.asarray(coords[i]), jnp.asarray(charts[i]))
        message = PAIR_MESSAGES[int(codes[i])] if codes[i] else "(none)"
        run_case(
            tally,
            f"fields/{name}",
            lambda p=p: FIELDS(pair, p),
            messages=(message,),
            expect=RUNTIME,
        )
    assert tally.groups[f"fields/{name}"]["clear"] == n, tally.failures


# -------------------------------------------------------- value level: lifts

LIFT_BATCH = 256  # the shape test_errors.py's lift_many case compiles too
LIFT_ROUNDS = 16
LIFT_KINDS = {
    "nan_p0": "nonfinite_input",
    "inf_p0": "nonfinite_input",
    "nan_curve": "nonfinite_input",
    "inf_curve": "nonfinite_input",
    "mismatch": "curve_mismatch",
    "outside": "outside_domain",
}


def bad_lift_batch(rng):
    n = LIFT_BATCH
    coords = np.zeros((n, 5))
    coords[:, :2] = rng.uniform(-0.5, 0.5, (n, 2))
    coords[:, 4] = rng.uniform(-PI, PI, n)
    verts = np.zeros((n, 2, 2))
    verts[:, 1] = rng.normal(scale=0.5, size=(n, 2))
    kinds = rng.choice(sorted(LIFT_KINDS), n)
    for i, kind in enumerate(kinds):
        if kind == "nan_p0":
            coords[i, rng.integers(0, 5)] = np.nan
        elif kind == "inf_p0":
            coords[i, rng.integers(0, 5)] = rng.choice([np.inf, -np.inf])
        elif kind == "nan_curve":
            verts[i, 1, rng.integers(0, 2)] = np.nan
        elif kind == "inf_curve":
            verts[i, rng.integers(0, 2), rng.integers(0, 2)] = np.inf
        elif kind == "mismatch":
            verts[i, 0] = rng.normal(size=2)
            verts[i, 0] += np.sign(verts[i, 0]) * 1e-3  # clearly off p0's point
        elif kind == "outside":
            coords[i, 0] = rng.choice([-1, 1]) * rng.uniform(PI / 2 + 1e-3, 3.0)
    return (
        jnp.asarray(coords),
        eqx.filter_vmap(curves.Polyline)(jnp.asarray(verts)),
        kinds,
    )


def test_fuzz_lift_result_codes(tally):
    """Batches of bad lifts (`jr.lift_many(throw=False)`): every element gets its
    non-success code, and NaN appears only with `nonfinite_input`."""
    rng = np.random.default_rng([SEED, 2])
    for _ in range(LIFT_ROUNDS):
        p0s, batch, kinds = bad_lift_batch(rng)
        t0 = time.perf_counter()
        traj = jr.lift_many(BALL_PLANE, p0s, batch, throw=False)
        codes = jr.result_name(traj.result)
        if tally.timed(time.perf_counter() - t0):
            tally.add("lift", "hang", LIFT_BATCH)
        final = np.asarray(traj.final_state)
        for code, kind, row in zip(codes, kinds, final, strict=True):
            want = LIFT_KINDS[kind]
            if code == "successful":
                outcome = "silent_accept" if np.all(np.isfinite(row)) else "silent_nan"
                tally.add("lift", outcome, detail=kind)
            elif code != want:
                tally.add("lift", "wrong_code", detail=f"{kind}: {code}")
            else:
                tally.add("lift", "clear")
    assert tally.groups["lift"]["clear"] == LIFT_BATCH * LIFT_ROUNDS, tally.failures


# ------------------------------------------------------ trace time: structure


def bad_shape(rng, good):
    while True:
        shape = tuple(int(d) for d in rng.integers(0, 5, rng.integers(0, 4)))
        if shape != good:
            return shape


def bad_value(rng):
    kind = rng.integers(0, 6)
    if kind == 0:
        return rng.uniform(-5, 0)
    if kind == 1:
        return 0.0
    if kind == 2:
        return float(rng.choice([np.nan, np.inf, -np.inf]))
    if kind == 3:
        return complex(rng.uniform(0.5, 2), 1.0)
    if kind == 4:
        return bool(rng.integers(0, 2))
    return str(rng.uniform())


def returning(shape):
    """A surface function whose output has the given (wrong) shape."""
    return lambda q: jnp.zeros(shape) + q[0]


def bad_times(rng):
    ts = np.sort(rng.uniform(0, 1, int(rng.integers(2, 6))))
    kind = rng.integers(0, 3)
    if kind == 0:
        ts[rng.integers(0, ts.size)] = rng.choice([-0.5, 1.5, -1e-9, 1 + 1e-9])
    elif kind == 1:
        ts[rng.integers(0, ts.size)] = np.nan
    else:
        ts = ts[::-1].copy()
        ts[0] += 1e-3  # strictly decreasing somewhere
    return ts  # NumPy float64: 1 + 1e-9 would round to 1 in float32


def structure_cases(rng):
    """(group, call, words the message must contain) for random wrong structure."""
    cases = []
    ell = jr.Ellipsoid(1.0, 0.8, 1.3)
    line = curves.Polyline(jnp.array([[0.0, 0.0], [0.5, 0.2]]))
    p = jnp.array([0.1, 0.2, 0.0, 0.0, 0.3])
    for _ in range(45):
        s = bad_shape(rng, (2,))
        q = jnp.zeros(s)
        words = ("shape (2,)", f"got shape {s}")
        cases += [
            ("q shape", lambda q=q: jr.geometry(ell, q), words),
            ("q shape", lambda q=q: BALL.embed(q, 1), words),
            ("q shape", lambda q=q: ell.edge_distance(q, 0), words),
            ("q shape", lambda q=q: jr.Torus().best_chart(q, 2), words),
        ]
        s = bad_shape(rng, (3,))
        x = jnp.zeros(s)
        words = ("shape (3,)", f"got shape {s}")
        cases += [
            ("point shape", lambda x=x: BALL.inverse(x, 0), words),
            ("point shape", lambda x=x: jr.Plane().inverse(x), words),
            ("point shape", lambda x=x: jr.Cylinder().inverse(x, 1), words),
        ]
        s = bad_shape(rng, (5,))
        c = jnp.zeros(s)
        words = ("has shape (5,)", f"got {s}")
        cases += [
            ("config shape", lambda c=c: BALL_PLANE.pose(c), words),
            ("config shape", lambda c=c: BALL_PLANE.status(c), words),
            ("config shape", lambda c=c: BALL_PLANE.rolling_fields(c), words),
            ("config shape", lambda c=c: jr.lift(BALL_PLANE, c, line), words),
            ("config shape", lambda c=c: jr.growth_vector(BALL_PLANE, c), words),
        ]
        s = bad_shape(rng, (3,))
        w = jnp.zeros(s)
        cases += [
            (
                "command shape",
                lambda w=w: BALL_PLANE.velocity(p, w),
                ("`omega` must have shape (3,)", f"got {s}"),
            ),
            (
                "command shape",
                lambda w=w: BALL_PLANE.velocity(p, jnp.zeros(3), w),
                ("`v` must have shape (3,)", f"got {s}"),
            ),
        ]
        s = bad_shape(rng, (4, 4))
        cases.append(
            (
                "pose shape",
                lambda s=s: BALL_PLANE.config_from_pose(jnp.zeros(s)),
                ("(4, 4)", f"got {s}"),
            )
        )
        # chart indices: out of range, float, wrong shape
        k = int(rng.choice([-7, -1, 2, 3, 11]))
        cases += [
            ("chart", lambda k=k: jr.geometry(BALL, jnp.zeros(2), k), (f"chart={k}",)),
            (
                "chart",
                lambda k=k: BALL_PLANE.pose(jr.Config(p, (k, 0))),
                (f"chart1 = {k}", "charts 0..1"),
            ),
            (
                "chart",
                lambda k=k: BALL.transition(jnp.zeros(2), 0, k),
                (f"got chart={k}",),
            ),
            (
                "chart",
                lambda k=k: jr.geometry(BALL, jnp.zeros(2), float(k)),
                ("scalar integer array",),
            ),
            (
                "chart",
                lambda: BALL_PLANE.pose(jr.Config(p, (0.5, 0.0))),
                ("integer chart indices",),
            ),
        ]
        # shape parameters
        v = bad_value(rng)
        words = ("must be",)
        cases += [
            ("parameter", lambda v=v: jr.Sphere(v), words),
            ("parameter", lambda v=v: jr.Ellipsoid(1.0, v, 1.0), words),
            ("parameter", lambda v=v: jr.Torus(v, 0.5), words),
            ("parameter", lambda v=v: jr.Cylinder(v), words),
            ("parameter", lambda v=v: jr.Disk(v), words),
        ]
        # dtypes
        cases += [
            ("dtype", lambda: jr.geometry(BALL, jnp.zeros(2, complex)), ("complex",)),
            ("dtype", lambda: BALL_PLANE.pose(jnp.ones(5, complex)), ("complex",)),
        ]
        # surface functions
        s = bad_shape(rng, (3,))
        cases.append(
            (
                "surface fn",
                lambda s=s: jr.ParametricSurface(returning(s)),
                ("must return a point of shape (3,)", f"got {s}"),
            )
        )
        # curves
        s = bad_shape(rng, (2,))
        cases += [
            (
                "curve",
                lambda s=s: curves.Circle(jnp.zeros(s), 1.0),
                ("`center` must have shape (2,)",),
            ),
            (
                "curve",
                lambda s=s: jr.lift(BALL_PLANE, p, lambda t: jnp.zeros(s) + t),
                ("shape (2,)", f"got {s}"),
            ),
        ]
        n = int(rng.integers(0, 4))
        d = int(rng.choice([1, 3, 4]))
        cases.append(
            (
                "curve",
                lambda n=n, d=d: curves.Polyline(jnp.zeros((n, d))),
                ("shape (n, 2)", f"got shape ({n}, {d})"),
            )
        )
        # lift options
        bad = float(rng.choice([np.nan, np.inf, -1.0, -1e-9]))
        name = str(rng.choice(["rtol", "atol", "curve_tol", "chart_margin"]))
        cases += [
            (
                "lift option",
                lambda name=name, bad=bad: jr.lift(BALL_PLANE, p, line, **{name: bad}),
                (f"`{name}` must be finite and >= 0",),
            ),
            (
                "lift option",
                lambda: jr.lift(
                    BALL_PLANE, p, line, max_steps=int(rng.integers(-3, 1))
                ),
                ("`max_steps` must be a positive int",),
            ),
            (
                "lift option",
                lambda ts=bad_times(rng): jr.lift(BALL_PLANE, p, line, ts=ts),
                ("`ts` must be increasing and lie in [0, 1]",),
            ),
        ]
    return cases


def test_fuzz_trace_time_structure(tally):
    rng = np.random.default_rng([SEED, 3])
    cases = structure_cases(rng)
    for group, call, words in cases:
        run_case(tally, f"structure/{group}", call, messages=words)
    groups = [g for g in tally.groups if g.startswith("structure/")]
    clear = sum(tally.groups[g]["clear"] for g in groups)
    assert clear == len(cases), tally.failures


# ------------------------------------------------- runtime checks under jit

GEOMETRY = eqx.filter_jit(jr.geometry)
VELOCITY = eqx.filter_jit(jr.ContactPair.velocity)
SPHERE_GEOMETRY = eqx.filter_jit(
    lambda r: jr.geometry(jr.Sphere(r), jnp.array([0.3, 0.2])).curvature
)
CURVATURE_INTEGRAL = eqx.filter_jit(jr.curvature_integral)


class FakeTrajectory(eqx.Module):
    ts: jax.Array
    states: jax.Array
    charts: jax.Array
    poses: jax.Array


POSE_CHECK = eqx.filter_jit(jr.pose_check)


def test_fuzz_runtime_checks(tally):
    """Bad values under jit: each raises with its message (no NaN returned)."""
    rng = np.random.default_rng([SEED, 4])
    p = jnp.array([0.1, 0.2, 0.0, 0.0, 0.3])
    for _ in range(25):
        u = rng.uniform(-1, 1, 2)
        kind = rng.integers(0, 3)
        if kind == 0:
            u[rng.integers(0, 2)] = rng.choice([np.nan, np.inf, -np.inf])
            words = ("contains NaN or inf",)
        elif kind == 1:
            u[0] = rng.choice([-1, 1]) * rng.uniform(PI / 2 + 1e-6, 4.0)
            words = ("outside the domain of its chart",)
        else:
            u[0] = rng.choice([-PI / 2, PI / 2])
            words = ("chart is singular at the point",)
        chart = jnp.asarray(int(rng.integers(0, 2)))
        run_case(
            tally,
            "runtime/geometry",
            lambda u=u, chart=chart: GEOMETRY(BALL, jnp.asarray(u), chart),
            messages=words,
            expect=RUNTIME,
        )
        w, v = rng.normal(size=3), np.zeros(3)
        (w if rng.integers(0, 2) else v)[rng.integers(0, 3)] = rng.choice(
            [np.nan, np.inf]
        )
        run_case(
            tally,
            "runtime/velocity",
            lambda w=w, v=v: VELOCITY(BALL_PLANE, p, jnp.asarray(w), jnp.asarray(v)),
            messages=("`omega` and `v` must be finite",),
            expect=RUNTIME,
        )
        r = jnp.asarray(-rng.uniform(0, 3) if rng.integers(0, 4) else 0.0)
        run_case(
            tally,
            "runtime/radius",
            lambda r=r: SPHERE_GEOMETRY(r),
            messages=("`radius` must be positive",),
            expect=RUNTIME,
        )
        centre = rng.uniform(-0.5, 0.5, 2)
        kind = rng.integers(0, 2)
        if kind == 0:
            centre[rng.integers(0, 2)] = np.nan
            radius, words = 0.3, ("contains NaN or inf",)
        else:
            # |u| reaches past the pole u = pi/2 of chart 0
            radius, words = rng.uniform(1.7, 3.0), ("outside the domain of its chart",)
        loop = curves.Circle(jnp.asarray(centre), jnp.asarray(radius))
        run_case(
            tally,
            "runtime/curvature_integral",
            lambda loop=loop: CURVATURE_INTEGRAL(BALL, loop),
            messages=words,
            expect=RUNTIME,
        )
        n = 6
        poses = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
        poses[rng.integers(0, n), rng.integers(0, 4), rng.integers(0, 4)] = np.nan
        tr = FakeTrajectory(
            jnp.linspace(0.0, 1.0, n),
            jnp.zeros((n, 5)),
            jnp.zeros((n, 2), jnp.int32),
            jnp.asarray(poses),
        )
        run_case(
            tally,
            "runtime/pose_check",
            lambda tr=tr: POSE_CHECK(BALL_PLANE, tr),
            messages=("trajectory contains NaN or inf",),
            expect=RUNTIME,
        )
    groups = [g for g in tally.groups if g.startswith("runtime/")]
    assert all(
        tally.groups[g]["clear"] == sum(tally.groups[g].values()) for g in groups
    ), tally.failures


# ------------------------------------------------------------------ summary


def test_fuzz_summary(tally, tmp_path):
    """Runs last (file order): the figures of issue 7, printed and saved."""
    tried = tally.total()
    summary = dict(
        cases_tried=tried,
        clear_errors=tally.total("clear"),
        silent_nans=tally.total("silent_nan"),
        silent_accepts=tally.total("silent_accept"),
        unclear_errors=tally.total("unclear"),
        wrong_codes=tally.total("wrong_code"),
        hangs=tally.total("hang"),
        slowest_case_s=round(tally.slowest, 3),
        wall_s=round(time.perf_counter() - tally.start, 1),
        float64=bool(jax.config.jax_enable_x64),
        groups={g: dict(c) for g, c in sorted(tally.groups.items())},
        failures=tally.failures,
    )
    print(
        f"\nfuzz: {tried} cases tried, {summary['clear_errors']} clear errors, "
        f"{summary['silent_nans']} silent NaNs, {summary['hangs']} hangs "
        f"({summary['silent_accepts']} silently accepted, "
        f"{summary['unclear_errors']} unclear, {summary['wrong_codes']} wrong codes; "
        f"{summary['wall_s']} s)"
    )
    path = pathlib.Path(os.environ.get(SUMMARY_ENV) or tmp_path / "fuzz.json")
    path.write_text(json.dumps(summary, indent=1) + "\n")
    assert json.loads(path.read_text())["cases_tried"] == tried
    if tried < 10_000:
        pytest.skip(f"only {tried} cases ran (a subset of the fuzz tests was selected)")
    assert summary["silent_nans"] == 0
    assert summary["hangs"] == 0
    assert summary["clear_errors"] == tried, tally.failures
