"""Every error of jaxroll's public API, tested by the content of its message (issue 7,
"never silent, never wrong"), in the three tiers of ../shared/STYLE.md:

1. wrong structure (shapes, dtypes, unknown charts, a surface function returning R^2,
   an untraceable user function): a `ValueError`/`TypeError` at trace time naming
   what was expected and what was given;
2. bad values under jit (non-positive traced radii, singular charts, points outside a
   chart, singular relative curvature, NaN/inf): `equinox.error_if` with an
   actionable message, eagerly and under `jit`;
3. failures of a computation: a `jr.RESULTS` code with `throw=` (raise with the
   code's message, or return it per batch element).

Plus the precision contract: importing jaxroll never changes `jax_enable_x64`.
"""

import math
import os
import subprocess
import sys
import types

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.special
from conftest import raises_structure

import jaxroll as jr
from jaxroll import curves

FLOAT64 = jnp.zeros(()).dtype == jnp.float64
PI = math.pi
# equinox raises EquinoxRuntimeError (eagerly and under eqx.filter_jit); under
# jax.jit the same text arrives in a JaxRuntimeError.
RUNTIME = (eqx.EquinoxRuntimeError, jax.errors.JaxRuntimeError)

BALL = jr.Sphere(1.0)
BALL_PLANE = jr.ContactPair(BALL, jr.Plane())
P = jnp.array([0.1, 0.2, 0.0, 0.0, 0.3])
LINE = curves.Polyline(jnp.array([[0.0, 0.0], [0.5, 0.2]]))


def unit_cup(radius=1.0):
    """The inside of a sphere as a body surface (normal into the cavity)."""
    s = jr.Sphere(radius)
    return jr.ParametricSurface(
        lambda q: s.embed(q, 0), (-PI / 2, -PI), (PI / 2, PI), flip_normal=True
    )


def graph(q):
    return jnp.stack([q[0], q[1], 0.5 * q[0] ** 2 + 0.25 * q[1] ** 2])


# Compiled once for the module; library functions themselves are jitted, so that
# test_fuzz.py and test_properties.py reuse the same compiled programs.
GEOMETRY = eqx.filter_jit(jr.geometry)
STATUS = eqx.filter_jit(jr.ContactPair.status)
FIELDS = eqx.filter_jit(jr.ContactPair.rolling_fields)
VELOCITY = eqx.filter_jit(jr.ContactPair.velocity)
REL = eqx.filter_jit(jr.ContactPair.relative_curvature)
GROWTH = eqx.filter_jit(jr.growth_vector)
LIFT = eqx.filter_jit(jr.lift)
CURVATURE_INTEGRAL = eqx.filter_jit(jr.curvature_integral)
LIE_FRAME = eqx.filter_jit(jr.lie_frame)


def lift_throw(p0, vertices):
    # as test_properties.py's solo lifts: one compiled program
    return LIFT(BALL_PLANE, jr.Config(p0), curves.Polyline(vertices), n_save=2)


def ball_plane_fields(q):
    return BALL_PLANE.rolling_fields(q, check=False)


def code(result) -> str:
    """The name of a RESULTS item."""
    return jr.result_name(result)


RESULTS_ITEMS = {
    # item: words its message must contain (what happened, and what to do)
    "successful": (),
    "max_steps": ("max_steps", "Increase"),
    "chart_singular": ("singular", "atlas", "another chart"),
    "outside_domain": ("left the domain", "add charts"),
    "relative_curvature_singular": ("K1 + K2~", "singular", "Change the surfaces"),
    "nonfinite_input": ("NaN", "inf", "Check the inputs"),
    "no_convergence": ("did not converge", "Raise the iteration budget"),
    "unreachable": ("not on the leaf", "Pick a target"),
    "curve_mismatch": ("does not start at p0", "Build the curve from p0"),
    "not_closed": ("does not close on its body", "Close the loop", "jr.lift"),
    "save_times_invalid": ("must be increasing", "[0, 1]", "n_save="),
}


# ------------------------------------------------------------ result codes


def test_one_result_scheme_with_actionable_messages():
    for name, words in RESULTS_ITEMS.items():
        message = jr.RESULTS[getattr(jr.RESULTS, name)]
        if name == "successful":
            assert message == ""
            continue
        for w in words:
            assert w in message, (name, w, message)
        assert message.endswith("."), name


def test_results_extend_diffrax_and_optimistix():
    """Solver codes promote into `jr.RESULTS` with their own name and message; every
    code has one name, read per element for a batch."""
    import diffrax
    import optimistix as optx

    for parent, name in (
        (diffrax.RESULTS, "dt_min_reached"),
        (diffrax.RESULTS, "max_steps_reached"),
        (optx.RESULTS, "nonlinear_max_steps_reached"),
    ):
        item = jr.RESULTS.promote(getattr(parent, name))
        assert item == getattr(jr.RESULTS, name)
        assert jr.result_name(item) == name
        assert jr.result_message(item) == parent[getattr(parent, name)] != ""
        assert jr.result_name(getattr(parent, name)) == name  # promoted on reading
    names = [jr.result_name(jr.result_from_name(n)) for n in RESULTS_ITEMS]
    assert names == list(RESULTS_ITEMS)
    batch = jr.result_from_name(np.array([["unreachable", "successful"]] * 3))
    assert jr.result_name(batch).shape == (3, 2)
    np.testing.assert_array_equal(
        np.asarray(batch == jr.RESULTS.unreachable), [[True, False]] * 3
    )
    assert jr.result_message(batch)[1, 0] == jr.RESULTS[jr.RESULTS.unreachable]
    with pytest.raises(ValueError, match="unknown result code.*'no_such_code'"):
        jr.result_from_name("no_such_code")
    with pytest.raises(TypeError, match="the result is traced"):
        jax.jit(lambda r: len(jr.result_name(r)))(jr.RESULTS.successful)


# -------------------------------------------------- non-positive radii, axes


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: jr.Sphere(0.0), r"Sphere: `radius` must be positive, got 0\.0"),
        (lambda: jr.Sphere(-1), r"Sphere: `radius` must be positive, got -1"),
        (lambda: jr.Sphere(np.nan), r"Sphere: `radius` must be finite, got nan"),
        (lambda: jr.Sphere(np.inf), r"Sphere: `radius` must be finite, got inf"),
        (
            lambda: jr.Sphere(jnp.array([1.0, -2.0])),
            r"`radius` must be positive, got Array\(\[ 1\., -2\.\]",
        ),
        (lambda: jr.Ellipsoid(1.0, 0.0, 1.0), "Ellipsoid: `b` must be positive"),
        (lambda: jr.Ellipsoid(-1.0, 1.0, 1.0), "Ellipsoid: `a` must be positive"),
        (lambda: jr.Ellipsoid(1.0, 1.0, -0.5), "Ellipsoid: `c` must be positive"),
        (lambda: jr.Torus(2.0, 0.0), "Torus: `r` must be positive"),
        (lambda: jr.Torus(-2.0, 1.0), "Torus: `R` must be positive"),
        (lambda: jr.Torus(1.0, 1.0), r"Torus: need R > r .* got R=1\.0, r=1\.0"),
        (lambda: jr.Torus(1.0, 2.0), "Torus: need R > r"),
        (lambda: jr.Cylinder(-2.0), "Cylinder: `radius` must be positive"),
        (lambda: jr.Disk(0.0), "Disk: `radius` must be positive"),
    ],
)
def test_nonpositive_radii_and_axes(make, message):
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize("value", ["a", True, 1 + 1j, None])
def test_radius_must_be_a_real_number(value):
    with pytest.raises(TypeError, match="`radius` must be a number"):
        jr.Sphere(value)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda r: jr.Sphere(r), "Sphere: `radius` must be positive"),
        (lambda r: jr.Ellipsoid(1.0, r, 2.0), "Ellipsoid: `b` must be positive"),
        (lambda r: jr.Cylinder(r), "Cylinder: `radius` must be positive"),
        (lambda r: jr.Torus(r + 3.0, 4.0), "Torus: need R > r"),
    ],
)
def test_traced_nonpositive_parameters_raise_under_jit(make, message):
    """Under jit the value is unknown at trace time: `eqx.error_if` catches it."""
    fn = eqx.filter_jit(lambda r: jr.geometry(make(r), jnp.array([0.3, 0.2])).curvature)
    assert np.all(np.isfinite(np.asarray(fn(jnp.asarray(1.5)))))
    with pytest.raises(RUNTIME, match=message):
        jax.block_until_ready(fn(jnp.asarray(-1.0)))


def test_traced_nonpositive_disk_radius():
    disk = eqx.filter_jit(
        lambda r: jr.ContactPair(jr.Disk(r), jr.Plane()).rolling_fields(jnp.zeros(4))
    )
    assert np.all(np.isfinite(np.asarray(disk(jnp.asarray(2.0)))))
    with pytest.raises(RUNTIME, match="Disk: `radius` must be positive"):
        jax.block_until_ready(disk(jnp.asarray(0.0)))


def test_traced_nan_parameter_is_nonfinite_input():
    """NaN passes the constructor's check so that batched lifts can return
    `nonfinite_input` per element; the status reports it."""
    status = eqx.filter_jit(
        lambda r: jr.ContactPair(jr.Sphere(r), jr.Plane()).status(P)
    )
    assert int(status(jnp.asarray(jnp.nan))) == 1
    assert int(status(jnp.asarray(1.0))) == 0
    fn = eqx.filter_jit(
        lambda r: jr.geometry(jr.Sphere(r), jnp.array([0.3, 0.2])).metric
    )
    with pytest.raises(RUNTIME, match=r"a surface's parameters\) contains NaN or inf"):
        jax.block_until_ready(fn(jnp.asarray(jnp.nan)))


# ------------------------------------------- singular charts, outside domains


@pytest.mark.parametrize(
    ("q", "chart", "message"),
    [
        ((PI / 2, 0.3), 0, "chart is singular at the point"),
        ((-PI / 2, 0.3), 0, "chart is singular at the point"),
        ((2.0, 0.3), 0, "outside the domain of its chart"),
        ((0.1, -4.0), 1, "outside the domain of its chart"),
        ((np.nan, 0.3), 0, "contains NaN or inf"),
        ((0.1, np.inf), 1, "contains NaN or inf"),
    ],
)
def test_geometry_value_errors(q, chart, message):
    q = jnp.asarray(q)
    with pytest.raises(RUNTIME, match=message):
        jax.block_until_ready(GEOMETRY(BALL, q, jnp.asarray(chart)))


def test_traced_chart_out_of_range_is_outside_its_domain():
    q = jnp.array([0.1, 0.2])
    for chart in (2, -1, 7):
        with pytest.raises(RUNTIME, match="chart index is out of range"):
            jax.block_until_ready(GEOMETRY(BALL, q, jnp.asarray(chart)))
    p = jr.Config(P, jnp.array([5, 0]))
    assert (
        int(eqx.filter_jit(lambda c: BALL_PLANE.status(jr.Config(P, c)))(p.charts)) == 2
    )


def test_user_chart_singular_point_and_nan_output():
    cone = jr.ParametricSurface(
        lambda q: jnp.stack([q[0] * jnp.cos(q[1]), q[0] * jnp.sin(q[1]), q[0]]),
        (-1.0, -PI),
        (1.0, PI),
    )
    with pytest.raises(RUNTIME, match="chart is singular at the point"):
        jax.block_until_ready(GEOMETRY(cone, jnp.array([0.0, 0.5]), 0))
    # a chart function that is NaN at q is reported, not returned
    sqrt = jr.ParametricSurface(lambda q: jnp.stack([q[0], q[1], jnp.sqrt(q[0] - 1.0)]))
    with pytest.raises(RUNTIME, match="chart function is NaN/inf there"):
        jax.block_until_ready(GEOMETRY(sqrt, jnp.zeros(2), 0))


def test_pair_configuration_errors():
    """Status codes, and the checked methods raise with the code's message."""
    pair = BALL_PLANE
    cases = (
        (P.at[0].set(PI / 2), 3, "ContactPair: A chart is singular at the point"),
        (P.at[1].set(4.0), 2, "outside the domain of its chart"),
        (P.at[4].set(jnp.nan), 1, "contains NaN or inf"),
        (P.at[0].set(-jnp.inf), 1, "contains NaN or inf"),
    )
    for p, status, message in cases:
        assert int(STATUS(pair, p)) == status
        with pytest.raises(RUNTIME, match=message):
            jax.block_until_ready(FIELDS(pair, p))
    with pytest.raises(RUNTIME, match="contains NaN or inf"):
        jax.block_until_ready(REL(pair, P.at[1].set(jnp.nan)))


def test_lift_start_outside_its_chart_is_outside_domain():
    """The chart formula continued outside its domain flips the sphere's frame: a
    start there is reported, not silently re-expressed."""
    with pytest.raises(RUNTIME, match="left the domain of every chart"):
        jax.block_until_ready(lift_throw(P.at[0].set(2.0), LINE.vertices))


def test_curvature_integral_region_must_be_regular():
    """A region that leaves the chart (here: past the sphere's poles) or holds a
    singular point would give a finite but wrong integral."""
    ci = CURVATURE_INTEGRAL
    REGION = r"curvature_integral: at a quadrature node of the region swept .*: "
    # unit sphere, chart disc of radius 0.5: int cos(u) du dv = pi J1(0.5)
    area = float(ci(BALL, curves.Circle(jnp.zeros(2), 0.5)))
    assert abs(area - PI * scipy.special.j1(0.5)) < (1e-9 if FLOAT64 else 1e-4)
    for loop in (
        curves.Circle(jnp.zeros(2), 3.0),
        curves.Circle(jnp.array([1.4, 0.0]), 0.3),  # around the pole u = pi/2
    ):
        with pytest.raises(RUNTIME, match=REGION + "A point is outside the domain"):
            jax.block_until_ready(ci(BALL, loop))
    nan_chart = jr.ParametricSurface(
        lambda q: jnp.stack([q[0], q[1], jnp.sqrt(q[0] - 1.0)])
    )
    with pytest.raises(RUNTIME, match=REGION + "A chart is singular at the point"):
        jax.block_until_ready(ci(nan_chart, curves.Circle(jnp.zeros(2), 0.3)))
    with pytest.raises(RUNTIME, match=REGION + "An input .* contains NaN or inf"):
        jax.block_until_ready(ci(BALL, curves.Circle(jnp.array([jnp.nan, 0.0]), 0.3)))


# ------------------------------------------------- singular relative curvature


@pytest.mark.parametrize(
    "pair",
    [
        jr.ContactPair(jr.Plane(), jr.Plane()),
        jr.ContactPair(jr.Sphere(1.0), unit_cup(1.0)),  # a ball in a cup of its radius
    ],
    ids=["two planes", "unit ball in unit cup"],
)
def test_singular_relative_curvature(pair):
    assert int(STATUS(pair, P)) == 4
    message = r"relative curvature K1 \+ K2~ is singular \(conforming contact"
    with pytest.raises(RUNTIME, match=message):
        jax.block_until_ready(FIELDS(pair, P))
    if isinstance(pair.obj1, jr.Plane):
        with pytest.raises(RUNTIME, match=message):
            jax.block_until_ready(
                VELOCITY(pair, P, jnp.array([0.1, 0.2, 0.0]), jnp.zeros(3))
            )
        result = GROWTH(pair, P, depth=1, throw=False).result
        assert code(result) == "relative_curvature_singular"
    else:
        # the value itself can still be asked for: it is (numerically) zero
        assert np.max(np.abs(np.asarray(REL(pair, P)))) < 1e-5


def test_nonconforming_contact_is_fine():
    assert int(STATUS(jr.ContactPair(jr.Sphere(1.0), unit_cup(2.0)), P)) == 0
    assert int(STATUS(jr.ContactPair(jr.Sphere(1.0), jr.Sphere(1.0)), P)) == 0


# ---------------------------------------------------------- NaN / inf inputs


def test_nonfinite_commands_and_poses():
    with pytest.raises(RUNTIME, match="`omega` and `v` must be finite"):
        jax.block_until_ready(
            VELOCITY(BALL_PLANE, P, jnp.array([jnp.nan, 0.0, 0.0]), jnp.zeros(3))
        )
    with pytest.raises(RUNTIME, match="`omega` and `v` must be finite"):
        jax.block_until_ready(
            VELOCITY(BALL_PLANE, P, jnp.zeros(3), jnp.array([jnp.inf, 0.0, 0.0]))
        )
    with pytest.raises(RUNTIME, match=r"normal slip v\[2\] must be 0"):
        jax.block_until_ready(
            VELOCITY(BALL_PLANE, P, jnp.zeros(3), jnp.array([0.0, 0.0, 0.1]))
        )
    with pytest.raises(ValueError, match="the pose `g` contains NaN or inf"):
        BALL_PLANE.config_from_pose(jnp.eye(4).at[0, 3].set(jnp.nan))


def test_nonfinite_lift_inputs():
    """Tier 3: `throw=True` raises with the code's message; NaN anywhere in p0, the
    curve or the surfaces is `nonfinite_input`."""
    v = LINE.vertices
    for p0, verts in ((P.at[0].set(jnp.nan), v), (P, v.at[1, 0].set(jnp.inf))):
        with pytest.raises(RUNTIME, match="contains NaN or inf. Check the inputs"):
            jax.block_until_ready(lift_throw(p0, verts))
    with pytest.raises(RUNTIME, match="does not start at p0's contact point"):
        jax.block_until_ready(lift_throw(P, v + 0.5))
    traj = lift_throw(P, v)
    assert code(traj.result) == "successful"


def test_nonfinite_options_and_save_times():
    with pytest.raises(
        ValueError, match=r"`ts` must be increasing and lie in \[0, 1\] "
    ):
        jr.lift(BALL_PLANE, P, LINE, ts=jnp.array([0.0, jnp.nan]))
    with pytest.raises(ValueError, match=r"`ts` must be increasing"):
        jr.lift(BALL_PLANE, P, LINE, ts=jnp.array([0.5, 0.2]))
    for name in ("rtol", "atol", "curve_tol", "chart_margin"):
        for bad in (float("nan"), -1.0, float("inf")):
            with pytest.raises(ValueError, match=f"`{name}` must be finite and >= 0"):
                jr.lift(BALL_PLANE, P, LINE, **{name: bad})
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="`max_steps` must be a positive int"):
            jr.lift(BALL_PLANE, P, LINE, max_steps=bad)
    with pytest.raises(ValueError, match="`n_save` must be a positive int, got 0"):
        jr.lift(BALL_PLANE, P, LINE, n_save=0)


def test_nonfinite_curves_loops_and_points():
    ell = jr.Ellipsoid(1.0, 0.8, 1.2)
    with pytest.raises(RUNTIME, match="Geodesic: `start`, `heading`, `length`"):
        curves.Geodesic(ell, jnp.array([jnp.nan, 0.0]), 0.1, 1.0)
    with pytest.raises(RUNTIME, match="Geodesic: .* must be finite"):
        curves.Geodesic(ell, jnp.zeros(2), 0.1, jnp.inf)
    assert np.all(np.isfinite(np.asarray(LIE_FRAME(ball_plane_fields, P, 1)[0])))
    with pytest.raises(RUNTIME, match="lie_frame: the point `p` contains NaN or inf"):
        jax.block_until_ready(LIE_FRAME(ball_plane_fields, P.at[2].set(jnp.nan), 1))
    with pytest.raises(ValueError, match=r"plan: `p0` contains NaN or inf"):
        jr.plan(BALL_PLANE, P.at[0].set(jnp.nan), P)
    with pytest.raises(ValueError, match=r"design_loop: `p0` contains NaN or inf"):
        jr.design_loop(BALL_PLANE, P.at[0].set(jnp.nan), holonomy=0.3)
    with pytest.raises(ValueError, match=r"design_loop: `holonomy` must be finite"):
        jr.design_loop(BALL_PLANE, P, holonomy=float("nan"))
    with pytest.raises(ValueError, match=r"design_loop: `target` contains NaN or inf"):
        jr.design_loop(BALL_PLANE, P, target=P.at[0].set(jnp.nan))


def test_pose_check_needs_a_finite_trajectory():
    n = 5
    traj = types.SimpleNamespace(
        ts=jnp.linspace(0.0, 1.0, n),
        states=jnp.zeros((n, 5)),
        charts=jnp.zeros((n, 2), jnp.int32),
        poses=jnp.broadcast_to(jnp.eye(4), (n, 4, 4)).at[2, 0, 0].set(jnp.nan),
    )
    with pytest.raises(RUNTIME, match="pose_check: the trajectory contains NaN or inf"):
        jax.block_until_ready(jr.pose_check(BALL_PLANE, traj).slip)
    short = types.SimpleNamespace(**{k: v[:2] for k, v in vars(traj).items()})
    with pytest.raises(ValueError, match=r"at least 3 samples .* got \(2,\)"):
        jr.pose_check(BALL_PLANE, short, order=2)
    with pytest.raises(ValueError, match=r"at least 5 samples .* order 4.* got \(2,\)"):
        jr.pose_check(BALL_PLANE, short)
    with pytest.raises(ValueError, match="`order` must be 2 or 4"):
        jr.pose_check(BALL_PLANE, traj, order=3)
    with pytest.raises(TypeError, match="`trajectory` must be a jr.Trajectory"):
        jr.pose_check(BALL_PLANE, 3)
    with pytest.raises(TypeError, match="`pair` must be a jr.ContactPair"):
        jr.pose_check(BALL, traj)


# --------------------------------------------------- wrong shapes and dtypes


@pytest.mark.parametrize(
    ("call", "error", "message"),
    [
        (
            lambda: jr.geometry(BALL, jnp.zeros(3)),
            ValueError,
            r"shape \(2,\), got shape \(3,\)",
        ),
        (
            lambda: jr.geometry(BALL, jnp.zeros((1, 2))),
            ValueError,
            r"shape \(2,\), got shape \(1, 2\)",
        ),
        (
            lambda: jr.geometry(BALL, jnp.zeros(())),
            ValueError,
            r"shape \(2,\), got shape \(\)",
        ),
        (
            lambda: jr.geometry(BALL, jnp.zeros(2, complex)),
            TypeError,
            "Expected real numbers, got an array of dtype complex",
        ),
        (
            lambda: jr.geometry(BALL, jnp.zeros(2), 1.0),
            TypeError,
            "must be a Python int or a scalar integer array, got shape \\(\\) and dtype float",
        ),
        (
            lambda: jr.geometry(BALL, jnp.zeros(2), jnp.zeros(2, int)),
            TypeError,
            r"scalar integer array, got shape \(2,\)",
        ),
        (
            lambda: jr.geometry(BALL, jnp.zeros(2), 2),
            ValueError,
            r"Sphere has charts 0\.\.1, got chart=2",
        ),
        (
            lambda: jr.geometry(BALL, jnp.zeros(2), jnp.asarray(3)),
            ValueError,
            r"Sphere has charts 0\.\.1, got chart=3",
        ),
        (
            lambda: jr.geometry("ball", jnp.zeros(2)),
            TypeError,
            "expected a jaxroll surface, got str",
        ),
        (
            lambda: BALL.embed(jnp.zeros(3)),
            ValueError,
            r"`q` must have shape \(2,\), got shape \(3,\)",
        ),
        (
            lambda: BALL.edge_distance(jnp.zeros(4), 0),
            ValueError,
            r"`q` must have shape \(2,\), got shape \(4,\)",
        ),
        (
            lambda: BALL.best_chart(jnp.zeros(3), 0),
            ValueError,
            r"`q` must have shape \(2,\)",
        ),
        (
            lambda: BALL.inverse(jnp.zeros(2)),
            ValueError,
            r"point in R\^3 must have shape \(3,\), got shape \(2,\)",
        ),
        (
            lambda: jr.Plane().inverse(jnp.zeros(2)),
            ValueError,
            r"shape \(3,\), got shape \(2,\)",
        ),
        (
            lambda: jr.Torus().inverse(jnp.zeros((2, 3))),
            ValueError,
            r"shape \(3,\), got shape \(2, 3\)",
        ),
        (
            lambda: BALL.transition(jnp.zeros(2), 0, 4),
            ValueError,
            r"charts 0\.\.1, got chart=4",
        ),
        (
            lambda: BALL_PLANE.pose(jnp.zeros(4)),
            ValueError,
            r"has shape \(5,\), got \(4,\)",
        ),
        (
            lambda: BALL_PLANE.pose(jnp.zeros((3, 5))),
            ValueError,
            r"has shape \(5,\), got \(3, 5\)",
        ),
        (lambda: BALL_PLANE.pose(jnp.zeros(5, complex)), TypeError, "dtype complex"),
        (
            lambda: BALL_PLANE.pose(jr.Config(P, (0, 0, 0))),
            ValueError,
            r"charts must have shape \(2,\), got \(3,\)",
        ),
        (
            lambda: BALL_PLANE.pose(jr.Config(P, (0.5, 0))),
            TypeError,
            "`charts` must be integer chart indices, got dtype float",
        ),
        (
            lambda: BALL_PLANE.pose(jr.Config(P, (2, 0))),
            ValueError,
            r"chart1 = 2, but obj1 \(Sphere\) has charts 0\.\.1",
        ),
        (
            lambda: BALL_PLANE.pose(jr.Config(P, (0, 1))),
            ValueError,
            r"chart2 = 1, but obj2 \(Plane\) has charts 0\.\.0",
        ),
        (
            lambda: BALL_PLANE.velocity(P, jnp.zeros(2)),
            ValueError,
            r"`omega` must have shape \(3,\), got \(2,\)",
        ),
        (
            lambda: BALL_PLANE.velocity(P, jnp.zeros(3), jnp.zeros(4)),
            ValueError,
            r"`v` must have shape \(3,\), got \(4,\)",
        ),
        (
            lambda: BALL_PLANE.config_from_pose(jnp.eye(3)),
            ValueError,
            r"`g` must have shape \(4, 4\), got \(3, 3\)",
        ),
        (
            lambda: jr.rechart(BALL_PLANE, P, (1, 0, 0)),
            ValueError,
            r"charts must have shape \(2,\), got \(3,\)",
        ),
        (
            lambda: jr.rechart(BALL_PLANE, P, (3, 0)),
            ValueError,
            r"chart1 = 3, but obj1 \(Sphere\)",
        ),
        (
            lambda: jr.lift(BALL_PLANE, jnp.zeros(4), LINE),
            ValueError,
            r"has shape \(5,\), got \(4,\)",
        ),
        (
            lambda: jr.lift(BALL_PLANE, P, LINE, ts=jnp.zeros((2, 2))),
            ValueError,
            r"`ts` must be a non-empty 1-d array, got \(2, 2\)",
        ),
        (
            lambda: jr.lift(BALL_PLANE, P, LINE, on="obj3"),
            ValueError,
            r'`on` must be "obj1" or "obj2", got \'obj3\'',
        ),
        (
            lambda: jr.lift("pair", P, LINE),
            TypeError,
            "`pair` must be a jr.ContactPair, got str",
        ),
        (
            lambda: jr.lift(BALL_PLANE, P, 3.0),
            TypeError,
            "Expected a curve: .* got float",
        ),
        (
            lambda: jr.lift(BALL_PLANE, P, lambda t: jnp.zeros(3)),
            ValueError,
            r"curve must return chart coordinates of shape \(2,\), got \(3,\)",
        ),
        (
            lambda: jr.lift(
                jr.ContactPair(jr.Disk(), jr.Plane()), jnp.zeros(4), LINE, on="obj1"
            ),
            ValueError,
            "jr.Disk pairs have no surface chart",
        ),
        (
            lambda: jr.lift_many(BALL_PLANE, jnp.zeros((3, 5)), [LINE, LINE]),
            ValueError,
            r"batch of 2, got coords \(3, 5\)",
        ),
        (lambda: jr.lift_many(BALL_PLANE, P, []), ValueError, "empty list of curves"),
        (
            lambda: jr.lift_many(BALL_PLANE, P, [LINE, LINE], ts=[0.0, 0.6, 0.5]),
            ValueError,
            r"lift_many: `ts` must be increasing and lie in \[0, 1\]",
        ),
        (
            lambda: jr.lift_many(BALL_PLANE, P, [LINE, LINE], rtol=float("nan")),
            ValueError,
            r"lift_many: `rtol` must be finite and >= 0, got nan",
        ),
        (
            lambda: curves.Polyline(jnp.zeros((3, 3))),
            ValueError,
            r"shape \(n, 2\) with n >= 2 .* got shape \(3, 3\)",
        ),
        (
            lambda: curves.Polyline(jnp.zeros((1, 2))),
            ValueError,
            r"n >= 2 .* got shape \(1, 2\)",
        ),
        (
            lambda: curves.Polyline(jnp.zeros((3, 2)), knots=[0, 0.7, 0.5]),
            ValueError,
            "knots` must be 3 increasing times from 0 to 1",
        ),
        (
            lambda: curves.Circle(jnp.zeros(3), 1.0),
            ValueError,
            r"`center` must have shape \(2,\), got \(3,\)",
        ),
        (
            lambda: curves.Circle(jnp.zeros(2), jnp.ones(2)),
            ValueError,
            r"`radius` must be a scalar, got shape \(2,\)",
        ),
        (
            lambda: curves.Arc(jnp.zeros(2), 1.0, jnp.zeros(2), 1.0),
            ValueError,
            r"`start` must be a scalar",
        ),
        (
            lambda: curves.FourierLoop(
                jnp.zeros(2), jnp.zeros((2, 2)), jnp.zeros((3, 2))
            ),
            ValueError,
            r"same shape, got \(2, 2\) and \(3, 2\)",
        ),
        (
            lambda: curves.Spline(jnp.zeros((3, 2)), closed=True),
            ValueError,
            "closed spline needs at least 4 points",
        ),
        (
            lambda: curves.Geodesic("ball", jnp.zeros(2), 0.0, 1.0),
            TypeError,
            "expected a jaxroll surface, got str",
        ),
        (
            lambda: curves.Geodesic(BALL, jnp.zeros(2), 0.0, 1.0, chart=2),
            ValueError,
            r"`chart` must be a Python int in 0\.\.1, got 2",
        ),
        (
            lambda: LINE(jnp.zeros(2)),
            ValueError,
            r"evaluated at a scalar time t, got shape \(2,\)",
        ),
        (
            lambda: curves.UserCurve(lambda t: t, jump_ts=[1.5]),
            ValueError,
            "`jump_ts` must lie strictly inside",
        ),
        (lambda: jr.curvature_integral(LINE, LINE), TypeError, "expected a surface"),
        (lambda: jr.lie_bracket(1, 2), TypeError, "both arguments must be callables"),
        (
            lambda: jr.lie_bracket(lambda p: p[:3], lambda p: p)(P),
            ValueError,
            r"point's shape \(5,\), got \(3,\) and \(5,\)",
        ),
        (
            lambda: jr.lie_frame(lambda p: jnp.zeros(3), P),
            ValueError,
            r"`fields\(p\)` must have shape \(5, 3\)",
        ),
        (lambda: jr.hall_basis(0, 3), ValueError, "num_generators >= 1 and depth >= 1"),
        (
            lambda: jr.growth_vector(BALL_PLANE, P, depth=0),
            ValueError,
            "depth must be >= 1",
        ),
        (
            lambda: jr.growth_vector(BALL_PLANE, jnp.zeros(6)),
            ValueError,
            r"has shape \(5,\), got \(6,\)",
        ),
        (
            lambda: jr.sample_configs(BALL_PLANE, 0),
            ValueError,
            "`num_samples` must be a positive int, got 0",
        ),
        (
            lambda: jr.controllability(BALL_PLANE, num_samples=-2),
            ValueError,
            "`num_samples` must be a positive int, got -2",
        ),
        (
            lambda: jr.rank_sweep(lambda r: BALL_PLANE, [1.0, 2.0]),
            ValueError,
            ">= 3 values",
        ),
        (
            lambda: jr.plan(BALL_PLANE, jnp.zeros(4), P),
            ValueError,
            r"plan: `p0`: .* has shape \(5,\), got \(4,\)",
        ),
        (
            lambda: jr.plan(BALL_PLANE, P.at[0].set(3.0), P),
            ValueError,
            r"`p0`'s contact point on obj1 is outside its chart 0 .* got q = \[3\.0, 0\.2",
        ),
        (lambda: jr.plan("pair", P, P), TypeError, "`pair` must be a jr.ContactPair"),
        (
            lambda: jr.plan_many(BALL_PLANE, jnp.zeros((2, 5)), jnp.zeros((3, 5))),
            ValueError,
            r"same size, shape \(B, 5\), got \(2, 5\) and \(3, 5\)",
        ),
        (
            lambda: jr.plan_many(
                jr.ContactPair(BALL, BALL), jnp.zeros((2, 5)), jnp.zeros((2, 5))
            ),
            ValueError,
            "batched planning is for a ball",
        ),
        (
            lambda: jr.design_loop(BALL_PLANE, P),
            ValueError,
            "exactly one of `holonomy=` or `target=`",
        ),
        (
            lambda: jr.design_loop(BALL_PLANE, P, holonomy=0.1, steps=0),
            ValueError,
            "`steps` must be a positive int, got 0",
        ),
        (
            lambda: jr.design_loop(BALL_PLANE, P, holonomy=0.1, learning_rate=0.0),
            ValueError,
            "`learning_rate` must be a finite real number > 0, got 0.0",
        ),
        (
            lambda: jr.design_loop(BALL_PLANE, P, holonomy=0.1, tol=float("nan")),
            ValueError,
            "`tol` must be a finite real number > 0, got nan",
        ),
        (
            lambda: jr.design_loop(BALL_PLANE, P, holonomy=0.1, length_weight=-1.0),
            ValueError,
            "`length_weight` must be a finite real number >= 0, got -1.0",
        ),
        (
            lambda: jr.design_loop(BALL_PLANE, P, holonomy=0.1, restarts=0),
            ValueError,
            "`restarts` must be a positive int, got 0",
        ),
        (
            lambda: jr.design_loop(BALL_PLANE, P, holonomy=0.1, harmonics=0),
            ValueError,
            "`harmonics` must be a positive int, got 0",
        ),
        (
            lambda: jr.design_loop(BALL_PLANE, P, target=P.at[2].set(1.0)),
            ValueError,
            "same contact point on obj2",
        ),
        (
            lambda: jr.ContactPair(jr.Disk(), BALL),
            ValueError,
            r"rolls on jr.Plane\(\) only",
        ),
        (
            lambda: jr.ContactPair(object(), jr.Plane()),
            TypeError,
            "obj1 must be a jaxroll surface, got object",
        ),
        (
            lambda: jr.ContactPair(BALL, "plane"),
            TypeError,
            "obj2 must be a jaxroll surface, got str",
        ),
        (lambda: jr.Atlas([]), ValueError, "at least one chart"),
        (
            lambda: jr.Atlas([BALL]),
            TypeError,
            "every chart must be a one-chart surface",
        ),
        (
            lambda: jr.load_plan("/nonexistent/plan.json"),
            ValueError,
            "load_plan: cannot read",
        ),
    ],
)
def test_structure_errors_name_expected_and_actual(call, error, message):
    with raises_structure(error, message):
        call()


# -------------------------------------------- user functions: shape, tracing


@pytest.mark.parametrize(
    ("fn", "got"),
    [
        (lambda q: q, r"\(2,\)"),
        (lambda q: q[0], r"\(\)"),
        (lambda q: (q[0], q[1], q[0]), "tuple"),
        (lambda q: jnp.stack([q[0], q[1], q[0]])[:, None], r"\(3, 1\)"),
        (lambda q: jnp.concatenate([q, q]), r"\(4,\)"),
    ],
)
def test_surface_function_must_return_a_point_in_r3(fn, got):
    with pytest.raises(
        ValueError, match=r"must return a point of shape \(3,\), got " + got
    ):
        jr.ParametricSurface(fn)


def test_surface_function_must_return_real_floats():
    with pytest.raises(
        TypeError, match="real floating-point coordinates, got dtype int"
    ):
        jr.ParametricSurface(lambda q: jnp.array([1, 2, 3]))
    with pytest.raises(TypeError, match="got dtype complex"):
        jr.ParametricSurface(lambda q: graph(q).astype(jnp.complex64))


@pytest.mark.parametrize(
    ("fn", "why"),
    [
        (lambda q: graph(q) if q[0] > 0 else -graph(q), "TracerBoolConversionError"),
        (lambda q: np.array([np.sin(q[0]), q[1], 0.0]), "TracerArrayConversionError"),
        (lambda q: jnp.stack([q[0], q[1], math.sin(q[0])]), "ConcretizationTypeError"),
        (lambda q: 1 / 0, "ZeroDivisionError: division by zero"),
        (lambda q, a, b: q, "missing 2 required positional arguments"),
    ],
)
def test_untraceable_surface_function_says_why(fn, why):
    with pytest.raises(TypeError, match="could not be traced by JAX") as info:
        jr.ParametricSurface(fn)
    assert why in str(info.value)
    assert "jax.numpy operations only" in str(info.value)


def test_surface_function_params_mismatch_and_bounds():
    with pytest.raises(TypeError, match="takes 1 positional argument but 2 were given"):
        jr.ParametricSurface(graph, params=jnp.ones(2))
    with pytest.raises(TypeError, match="`fn` must be callable, got 3"):
        jr.ParametricSurface(3)
    with pytest.raises(ValueError, match=r"need lower < upper .* lower=\(nan, 0\.0\)"):
        jr.ParametricSurface(graph, (np.nan, 0.0), (1.0, 1.0))
    with pytest.raises(ValueError, match="need lower < upper"):
        jr.ParametricSurface(graph, (1.0, 0.0), (0.0, 1.0))
    with pytest.raises(ValueError, match="must have 2 entries each"):
        jr.ParametricSurface(graph, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))


@pytest.mark.parametrize(
    ("fn", "why"),
    [
        (
            lambda t: jnp.stack([t, t]) if t > 0.5 else jnp.zeros(2),
            "TracerBoolConversionError",
        ),
        (lambda t: np.array([float(t), 0.0]), "ConcretizationTypeError"),
        (lambda t, p: jnp.stack([t, p]), "missing 1 required positional argument"),
    ],
)
def test_untraceable_curve_says_why(fn, why):
    with pytest.raises(
        TypeError, match="could not be traced by JAX with a scalar t"
    ) as info:
        curves.UserCurve(fn)
    assert why in str(info.value)
    with pytest.raises(TypeError, match="could not be traced"):
        jr.lift(BALL_PLANE, P, fn)  # a bare callable is wrapped the same way


# -------------------------------------------------- throw= and batch indices


def test_lift_many_throw_names_count_and_first_index():
    """`throw=True` on a batch raises after the whole batch ran, naming how many
    failed and the first index, with the code's message; `throw=False` returns the
    codes per element."""
    n = 256  # the shape the fuzz test's batches use: one compiled program
    rng = np.random.default_rng(0)
    coords = np.zeros((n, 5))
    coords[:, :2] = rng.uniform(-0.5, 0.5, (n, 2))
    verts = np.zeros((n, 2, 2))
    verts[:, 1] = rng.normal(scale=0.5, size=(n, 2))
    coords[17, 0] = np.nan
    coords[200, 4] = np.inf
    verts[40, 0] = [0.3, 0.0]  # does not start at p0's contact point
    batch = eqx.filter_vmap(curves.Polyline)(jnp.asarray(verts))
    p0s = jnp.asarray(coords)
    with pytest.raises(
        jr.JaxrollError,
        match=r"lift_many: An input .* NaN.*\(batch element 17; 3 of 256 failed",
    ):
        jr.lift_many(BALL_PLANE, p0s, batch)
    traj = jr.lift_many(BALL_PLANE, p0s, batch, throw=False)
    codes = jr.result_name(traj.result)
    assert codes[17] == codes[200] == "nonfinite_input"
    assert codes[40] == "curve_mismatch"
    ok = np.ones(n, bool)
    ok[[17, 40, 200]] = False
    assert np.all(codes[ok] == "successful")
    np.testing.assert_array_equal(np.asarray(traj.result == jr.RESULTS.successful), ok)
    messages = jr.result_message(traj.result)
    assert messages[40] == jr.RESULTS[jr.RESULTS.curve_mismatch]
    assert np.all(messages[ok] == "")
    assert np.all(np.isnan(np.asarray(traj.final_state[17])))
    assert np.all(np.isfinite(np.asarray(traj.final_state[ok])))


# ------------------------------------------------------------------ precision


def test_importing_jaxroll_does_not_change_x64():
    """In a fresh interpreter (JAX's default, float32) and here (the suite enabled
    x64 before importing jaxroll): the setting survives the import."""
    assert jax.config.jax_enable_x64 == (
        os.environ.get("JAXROLL_TEST_FLOAT32", "0") != "1"
    )
    code = (
        "import jax; before = jax.config.jax_enable_x64; import jaxroll; "
        "after = jax.config.jax_enable_x64; "
        "import jax.numpy as jnp; print(before, after, jnp.zeros(()).dtype)"
    )
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False", "float32"]
