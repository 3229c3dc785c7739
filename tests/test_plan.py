"""Planning (issue 5): Algorithm 4.1 for the ball, flat convex obj1, any pair, design,
export. Each plan is checked physically (pose no-slip/no-spin by finite differences
of its poses) and by its end pose against pf's, not only by its own error field."""

import contextlib
import logging
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import jaxroll as jr
from jaxroll._plan import _ball as B
from jaxroll._plan._ball_plan import ball_plan_polylines, holonomy_search

FLOAT64 = jax.config.jax_enable_x64

pytestmark = pytest.mark.skipif(not FLOAT64, reason="planning tolerances are float64")

BALL = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
LIFT = eqx.filter_jit(jr.lift)


@jax.jit
def end_pose_errors(trajectories, p0s, pfs, corners):
    def one(tr, p0, pf, c):
        a = jnp.max(jnp.abs(tr.poses[0] - BALL.pose(p0, check=False)))
        b = jnp.max(jnp.abs(tr.poses[-1] - BALL.pose(pf, check=False)))
        chk = jr.pose_check(BALL, tr, c)
        return a, b, chk.max_slip, chk.max_spin

    return jax.vmap(one)(trajectories, p0s, pfs, corners)


def random_configs(seed, n, u1_box=(1.3, 3.0), u2_scale=1.0):
    rng = np.random.default_rng(seed)
    u1 = rng.uniform(-1, 1, (n, 2)) * np.asarray(u1_box)
    u2 = rng.normal(0, u2_scale, (n, 2))
    psi = rng.uniform(-np.pi, np.pi, (n, 1))
    return jnp.asarray(np.concatenate([u1, u2, psi], 1))


@pytest.fixture(scope="module")
def ball_batch():
    p0s, pfs = random_configs(1, 100), random_configs(2, 100)
    # dense samples: the finite-difference pose check is O(dt^2)
    plans = jr.plan_many(BALL, p0s, pfs, n_save=3201)
    return p0s, pfs, plans


def test_step2b_roots():
    # MATH.md section 7: l = 0.3, 0.7, 1.2 give x = 0.398379, 0.842114, 1.286058.
    for l, x in [(0.3, 0.398379), (0.7, 0.842114), (1.2, 1.286058)]:
        got = float(B.step2b_x(jnp.asarray(l)))
        assert abs(got - x) < 1e-6
        assert abs(2 * got - 2 * np.arctan(2 * got / np.pi) - l) < 1e-13


def test_holonomy_family_matches_lift():
    # The Step 3 family's closed-form holonomy equals the diffrax lift's psi change,
    # and the loop closes on the ball and in the plane.
    for s in [0.2, -0.7, 1.3]:
        h = float(B.loop_holonomy(jnp.asarray(s), jnp.asarray(1.0)))
        verts = B.step3_loop(
            jnp.eye(3), jnp.abs(jnp.asarray(s)), jnp.asarray(s), 1.0, jnp.zeros(2)
        )
        p0 = jr.Config(jnp.array([0.0, 0.0, 0.0, 0.0, 0.0]))
        tr = LIFT(BALL, p0, jr.curves.Polyline(verts), rtol=1e-12, atol=1e-12)
        end = jr._lift.rechart(BALL, tr.final, p0.charts)
        assert np.allclose(np.asarray(end.coords[:4]), 0.0, atol=1e-9)
        dpsi = float(jr._misc.wrap_angle(end.psi - p0.psi))
        assert abs(dpsi - h) < 1e-9


def test_aimed_rotations_are_the_products_of_their_segments():
    # The rotations that aiming carries along (a conjugation by the aiming turn)
    # equal the products of the aimed polygons' own segment rotations.
    rng = np.random.default_rng(3)
    radius = jnp.asarray(1.3)
    R = jnp.asarray(Rotation.random(random_state=4).as_matrix())
    start = jnp.array([0.4, -0.2])
    polygon = jnp.asarray(np.concatenate([np.zeros((1, 2)), rng.normal(size=(4, 2))]))
    # a reachable target: where the polygon turned by 0.7 about its start takes
    # the contact point
    c, s = np.cos(0.7), np.sin(0.7)
    turned = polygon @ jnp.array([[c, s], [-s, c]]) + start[None, :]
    target = B.contact_body_point(B.roll_polygon(R, turned, radius))
    P, M = jax.jit(B.aim_with_rotation)(R, polygon, target, radius, start)
    np.testing.assert_allclose(M @ R, B.roll_polygon(R, P, radius), atol=1e-14)
    np.testing.assert_allclose(P[0], start, atol=1e-15)
    np.testing.assert_allclose(
        B.contact_body_point(M @ R), target, atol=1e-13
    )  # the aim is met
    for x in (0.3, -1.1, B.HALF_PI):
        loop, M = jax.jit(B.step3_loop_with_rotation)(R, jnp.asarray(x), radius, start)
        np.testing.assert_allclose(M @ R, B.roll_polygon(R, loop, radius), atol=1e-14)
        np.testing.assert_allclose(loop[-1], start, atol=1e-13)  # closed in the plane


def test_holonomy_family_is_increasing_from_minus_pi_to_pi():
    # What the Step 3 bisection over the whole parameter interval rests on: the
    # family's closed-form holonomy is odd and strictly increasing, from -pi to pi,
    # for every radius (it scales out: the polygons are scaled by the radius).
    xs = jnp.linspace(-B.HALF_PI, B.HALF_PI, 4001)
    for radius in (0.3, 1.0, 2.5):
        h = np.asarray(
            jax.jit(jax.vmap(lambda x, r=radius: B.loop_holonomy_x(x, jnp.asarray(r))))(
                xs
            )
        )
        assert np.all(np.diff(h) > 0)
        assert abs(h[0] + np.pi) < 1e-12 and abs(h[-1] - np.pi) < 1e-12
        assert np.allclose(h, -h[::-1], atol=1e-12)


def test_holonomy_search_hits_targets():
    deltas = jnp.array([1e-10, 0.3, -1.0, 2.5, -3.1, np.pi - 1e-9, -np.pi, 4.0, -7.0])

    @jax.jit
    def residual(delta):
        s = holonomy_search(delta, jnp.asarray(1.0))
        return jr._misc.wrap_angle(B.loop_holonomy(s, jnp.asarray(1.0)) - delta)

    assert float(jnp.max(jnp.abs(jax.vmap(residual)(deltas)))) < 1e-12


def test_ball_100_random_plans(ball_batch):
    p0s, pfs, plans = ball_batch
    ok = np.asarray(plans.result == jr.RESULTS.successful)
    assert ok.all(), f"{(~ok).sum()} plans not converged: {plans.message[~ok][:3]}"
    err = np.asarray(plans.error)
    assert err.max() <= 1e-9
    # independent of the plan's own bookkeeping: start and end poses, and physics
    start, end, slip, spin = end_pose_errors(
        plans.trajectory, p0s, pfs, jnp.asarray(plans.corner_ts)
    )
    assert float(start.max()) < 1e-12
    assert float(end.max()) < 1e-8
    assert float(slip.max()) < 2e-4
    assert float(spin.max()) < 2e-4


def test_pose_check_detects_slip():
    # The check is not vacuous: a trajectory whose poses slide fails it.
    tr = LIFT(
        BALL, jnp.zeros(5), jr.curves.Polyline(jnp.array([[0.0, 0.0], [1.0, 0.0]]))
    )
    shift = jnp.zeros_like(tr.poses).at[:, 0, 3].set(0.3 * tr.ts)
    bad = eqx.tree_at(lambda t: t.poses, tr, tr.poses + shift)
    chk = jr.pose_check(BALL, bad)
    assert float(chk.max_slip) > 0.1


def test_pose_check_converges_at_its_order():
    """The check's own discretisation error on an exact rolling trajectory falls as
    dt^2 (three-point) and dt^4 (five-point stencils): halving dt divides it by ~4
    and ~16. A smooth loop (no corners), lifted tightly at 201 and 401 samples."""
    loop = jr.curves.FourierLoop(
        jnp.zeros(2), jnp.array([[0.8, 0.1]]), jnp.array([[0.0, 0.6]])
    )
    ratios = {}
    for order in (2, 4):
        errs = []
        for n in (201, 401):
            tr = LIFT(BALL, jnp.zeros(5), loop, n_save=n, rtol=1e-13, atol=1e-13)
            errs.append(float(jr.pose_check(BALL, tr, order=order).max_slip))
        ratios[order] = errs[0] / errs[1]
    assert 3.5 < ratios[2] < 4.5, ratios
    assert 12.0 < ratios[4] < 20.0, ratios


def test_single_plan_matches_batched(ball_batch):
    p0s, pfs, plans = ball_batch
    one = jr.plan(BALL, p0s[3], pfs[3])
    assert one.status == "converged"
    assert np.allclose(
        one.trajectory.final_state, plans.trajectory.final_state[3], atol=1e-12
    )
    assert [s.role for s in one.segments] == [
        "step 1",
        "bracket",
        "bracket",
        "bracket",
        "holonomy",
    ]
    assert 0 < float(one.length) == pytest.approx(float(plans.length[3]))


def test_closed_form_prediction(ball_batch):
    # Algorithm 4.1's closed-form roll predicts the same end as the diffrax lift.
    p0s, pfs, plans = ball_batch

    @jax.jit
    @jax.vmap
    def predicted_vs_lifted(p0, pf, final_state, final_charts):
        _, pred = ball_plan_polylines(BALL, jr.Config(p0), jr.Config(pf))
        lifted = jr.Config(final_state, final_charts)
        return jr.config_error(BALL, pred, pf), jr.config_error(BALL, pred, lifted)

    to_target, to_lift = predicted_vs_lifted(
        p0s, pfs, plans.trajectory.final_state, plans.trajectory.final_charts
    )
    assert float(to_target.max()) < 1e-12
    assert float(to_lift.max()) < 1e-9


def test_ball_radius_two_and_chart1_target():
    pair = jr.ContactPair(jr.Sphere(2.0), jr.Plane())
    p0 = jr.Config(jnp.array([0.2, 0.1, 0.0, 0.0, 0.0]))
    pf = jr.Config(jnp.array([0.3, -0.4, 1.0, 2.0, 1.0]), charts=(1, 0))
    res = jr.plan(pair, p0, pf)
    assert res.status == "converged" and float(res.error) <= 1e-9
    assert np.abs(res.trajectory.poses[-1] - pair.pose(pf)).max() < 1e-8


def test_deterministic():
    a = jr.plan(BALL, jnp.zeros(5), jnp.array([0.5, 1.0, 2.0, -1.0, 0.3]))
    b = jr.plan(BALL, jnp.zeros(5), jnp.array([0.5, 1.0, 2.0, -1.0, 0.3]))
    assert np.array_equal(
        np.asarray(a.trajectory.states), np.asarray(b.trajectory.states)
    )


@pytest.mark.parametrize(
    "pf, match",
    [
        (jnp.array([jnp.nan, 0, 0, 0, 0]), "NaN"),
        (jnp.array([2.0, 0, 0, 0, 0]), "outside its chart"),
        (jnp.array([0.0, 0, 0, 0]), r"shape \(5,\)"),
    ],
)
def test_bad_targets(pf, match):
    with pytest.raises(ValueError, match=match):
        jr.plan(BALL, jnp.zeros(5), pf)


def test_bad_chart_index():
    with pytest.raises(ValueError, match="chart 3"):
        jr.plan(BALL, jnp.zeros(5), jr.Config(jnp.zeros(5), charts=(3, 0)))


def test_batched_status_and_message_read_per_plan(ball_batch):
    """`Plan.status`/`Plan.message` of a `plan_many` batch are arrays that agree,
    element by element, with the readings of the single plans sliced from it."""
    _, _, plans = ball_batch
    n = plans.error.shape[0]
    np.testing.assert_array_equal(plans.status, np.full(n, "converged"))
    # the same batch with a mix of codes, as a partly failed batch would carry
    names = ["successful", "unreachable", "no_convergence", "dt_min_reached"]
    mixed = eqx.tree_at(
        lambda p: p.result,
        plans,
        jr.result_from_name([names[i % len(names)] for i in range(n)]),
    )
    status, message = mixed.status, mixed.message
    assert status.shape == message.shape == (n,)
    for i in range(0, n, 7):
        one = jax.tree_util.tree_map(lambda x, i=i: x[i], mixed)
        assert isinstance(one.status, str) and isinstance(one.message, str)
        assert status[i] == one.status
        assert message[i] == one.message
        assert jr.result_name(one.result) == names[i % len(names)]
    assert list(status[:4]) == ["converged", "unreachable", "failed", "failed"]
    assert message[0].startswith("converged")
    assert message[3].startswith("The minimum step size was reached")


def test_every_result_code_survives_save_and_load(tmp_path):
    """Every code of `jr.RESULTS`, jaxroll's and the promoted diffrax/optimistix
    ones, is written by name and read back as the same code."""
    from jaxroll._results import NAMES

    res = jr.plan(BALL, jnp.zeros(5), jnp.array([0.3, -0.2, 0.5, 0.1, 0.2]))
    assert len(NAMES) == len(jr.RESULTS) and "curve_mismatch" in NAMES
    for name in NAMES:
        plan = eqx.tree_at(lambda p: p.result, res, jr.result_from_name(name))
        for suffix in ("json", "npz"):
            path = tmp_path / f"{name}.{suffix}"
            plan.save(path)
            back = jr.load_plan(path)
            assert jr.result_name(back.result) == name, (name, suffix)
            assert back.result == getattr(jr.RESULTS, name)
            assert back.status == plan.status
            assert back.trajectory.result == back.result


def test_export_roundtrip(tmp_path, ball_batch):
    res = jr.plan(BALL, jnp.zeros(5), jnp.array([0.5, 1.0, 2.0, -1.0, 0.3]))
    for name in ["plan.json", "plan.npz"]:
        path = tmp_path / name
        res.save(path)
        back = jr.load_plan(path)
        assert back.status == "converged"
        assert np.array_equal(
            np.asarray(back.trajectory.poses), np.asarray(res.trajectory.poses)
        )
        assert np.array_equal(
            np.asarray(back.trajectory.charts), np.asarray(res.trajectory.charts)
        )
        assert [s.role for s in back.segments] == [s.role for s in res.segments]
        assert float(back.error) == float(res.error)
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "other"}')
    with pytest.raises(ValueError, match="not a jaxroll plan"):
        jr.load_plan(bad)


# ---------------------------------------------------------- other pairs (few)


@pytest.mark.slow
def test_ellipsoid_on_plane():
    pair = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane())
    p0 = jnp.array([0.1, 0.2, 0.3, 0.4, 0.5])
    pf = jnp.array([-0.5, 1.0, 1.0, -1.0, -2.0])
    res = jr.plan(pair, p0, pf, n_save=3201)
    assert res.status == "converged", res.message
    assert float(res.error) <= 1e-8
    assert np.abs(res.trajectory.poses[-1] - pair.pose(pf)).max() < 1e-7
    chk = jr.pose_check(pair, res.trajectory, res.corner_ts)
    assert float(chk.max_slip) < 2e-4 and float(chk.max_spin) < 2e-4
    # Another ellipsoid (its axes are traced arrays) reuses every compiled program.
    other = jr.ContactPair(jr.Ellipsoid(1.1, 0.9, 1.2), jr.Plane())
    with compile_log() as compiled:
        res2 = jr.plan(other, p0, pf, n_save=3201)
        float(res2.error)
    assert compiled == [], compiled
    assert res2.status == "converged" and float(res2.error) <= 1e-8
    assert np.abs(res2.trajectory.poses[-1] - other.pose(pf)).max() < 1e-7


@pytest.mark.slow
def test_ball_on_ball():
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))
    p0 = jnp.array([0.1, 0.2, 0.3, -0.2, 0.5])
    pf = jnp.array([-0.4, 0.6, 0.8, 0.5, -1.0])
    res = jr.plan(pair, p0, pf, n_save=3201)
    assert res.status == "converged", res.message
    assert float(res.error) <= 1e-8
    assert np.abs(res.trajectory.poses[-1] - pair.pose(pf)).max() < 1e-7
    chk = jr.pose_check(pair, res.trajectory, res.corner_ts)
    assert float(chk.max_slip) < 2e-4 and float(chk.max_spin) < 2e-4


@pytest.mark.slow
def test_design_loop_holonomy():
    d = jr.design_loop(BALL, jnp.zeros(5), holonomy=0.8, steps=40, restarts=4)
    assert d.result == jr.RESULTS.successful
    # independent: re-lift the designed loop tightly; closed on the ball, psi + 0.8
    tr = LIFT(BALL, jnp.zeros(5), d.curve, rtol=1e-12, atol=1e-12)
    end = jr._lift.rechart(BALL, tr.final, (0, 0))
    assert np.allclose(np.asarray(end.coords[:4]), 0.0, atol=1e-7)
    assert abs(float(jr._misc.wrap_angle(end.psi - 0.8))) < 1e-7
    # Another schedule, tolerance and length weight: the same programs (they are
    # traced arrays, not static options), nothing traced again.
    from test_programs import traces

    with traces() as t:
        d2 = jr.design_loop(
            BALL, jnp.zeros(5), holonomy=0.8, steps=5, restarts=4,
            learning_rate=0.05, tol=10.0, length_weight=0.0,
        )  # fmt: skip
    names = ("_design_step", "_penalties", "_polish", "_design_result")
    assert not [n for n in t if n in names], t
    assert d2.losses.shape == (5,) and d.losses.shape == (40,)
    # tol = 10 accepts any finite error; the error is the design's own
    assert d2.result == jr.RESULTS.successful and 0 < float(d2.error) < 10.0


@pytest.mark.slow
def test_design_loop_reaches_a_target_with_u2_fixed():
    """`target=` mode: one closed plane loop that moves u1 and psi to the target's;
    checked by re-lifting the designed loop tightly (chart-free error and end pose)."""
    pf = jnp.array([0.3, -0.2, 0.0, 0.0, 0.4])
    d = jr.design_loop(BALL, jnp.zeros(5), target=pf, steps=60, restarts=4)
    assert d.result == jr.RESULTS.successful
    tr = LIFT(BALL, jnp.zeros(5), d.curve, rtol=1e-12, atol=1e-12)
    assert float(jr.config_error(BALL, tr.final, pf)) < 1e-7
    assert np.abs(np.asarray(tr.poses[-1] - BALL.pose(pf))).max() < 1e-7


@pytest.mark.slow
@pytest.mark.parametrize(
    "pair",
    [
        jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane()),
        jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0)),
    ],
    ids=["ellipsoid-plane", "ball-ball"],
)
def test_50_random_pairs(pair):
    p0s, pfs = random_configs(5, 50, u2_scale=0.5), random_configs(6, 50, u2_scale=0.5)
    good = 0
    for p0, pf in zip(p0s, pfs, strict=True):
        res = jr.plan(pair, p0, pf)
        if res.status == "converged" and float(res.error) <= 1e-8:
            chk = jr.pose_check(pair, res.trajectory, res.corner_ts)
            assert float(chk.max_slip) < 2e-3 and float(chk.max_spin) < 2e-3
            good += 1
    assert good >= 48, f"{good}/50 converged"


EQUAL = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(1.0))


def test_equal_balls_off_leaf_is_unreachable():
    import time

    p0 = jnp.array([0.1, 0.2, 0.3, -0.2, 0.5])
    pf = jnp.array([0.1, 0.2, 0.3, -0.2, 1.5])  # same contact points, other angle
    t = time.perf_counter()
    res = jr.plan(EQUAL, p0, pf)
    elapsed = time.perf_counter() - t
    assert res.status == "unreachable"
    assert "2-dimensional leaf" in res.message
    assert float(res.error) > 0.5
    print(f"unreachable verdict in {elapsed:.1f} s (compile included)")


@pytest.mark.slow
def test_equal_balls_on_leaf_is_reached():
    p0 = jr.Config(jnp.array([0.1, 0.2, 0.3, -0.2, 0.5]))
    curve = jr.curves.Polyline(jnp.array([[0.3, -0.2], [0.6, 0.1], [0.4, 0.5]]))
    pf = LIFT(EQUAL, p0, curve, rtol=1e-12, atol=1e-12).final
    res = jr.plan(EQUAL, p0, pf, n_save=3201)
    assert res.status == "converged", res.message
    assert float(res.error) <= 1e-8
    assert np.abs(res.trajectory.poses[-1] - EQUAL.pose(pf)).max() < 1e-7
    chk = jr.pose_check(EQUAL, res.trajectory, res.corner_ts)
    assert float(chk.max_slip) < 2e-4 and float(chk.max_spin) < 2e-4


def test_rotation_residual_is_zero_only_at_the_target():
    """The planners' rotation residual: zero at the target, squared norm
    2 (1 - cos angle) for rotations by any angle about any axis (pi included, where
    the skew part alone would vanish), against scipy's rotations."""
    from scipy.spatial.transform import Rotation

    from jaxroll._misc import rotation_residual

    rng = np.random.default_rng(3)
    target = Rotation.random(random_state=4).as_matrix()
    for angle in (0.0, 1e-3, 0.7, 2.5, np.pi):
        axis = rng.normal(size=3)
        rel = Rotation.from_rotvec(angle * axis / np.linalg.norm(axis)).as_matrix()
        r = np.asarray(
            rotation_residual(jnp.asarray(rel @ target), jnp.asarray(target))
        )
        np.testing.assert_allclose(np.sum(r**2), 2 * (1 - np.cos(angle)), atol=1e-14)


# ------------------------------------------------------ planners as strategies


@contextlib.contextmanager
def compile_log():
    """The names of the programs XLA compiles inside the block (jax.log_compiles)."""
    compiled = []

    class Handler(logging.Handler):
        def emit(self, record):
            msg = record.getMessage()
            if msg.startswith("Compiling"):
                compiled.append(msg.split(" with ")[0])

    handler = Handler()
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    try:
        with jax.log_compiles(True):
            yield compiled
    finally:
        logger.removeHandler(handler)


class RoundBall(jr.AbstractSurface):
    """A ball written from scratch (not jr.Sphere: autodiff geometry, Gauss-Newton
    inverse) in the paper's two charts, declaring its radius and convexity."""

    r: jax.Array

    @property
    def num_charts(self):
        return 2

    def domain(self, i):
        return ((-math.pi / 2, -math.pi), (math.pi / 2, math.pi))

    def orientation(self, i):
        return 1 if i == 0 else -1

    def _embed(self, q, i):
        cu, su, cv, sv = jnp.cos(q[0]), jnp.sin(q[0]), jnp.cos(q[1]), jnp.sin(q[1])
        if i == 0:
            return self.r * jnp.stack([cu * cv, -cu * sv, su])
        return self.r * jnp.stack([-cu * cv, su, cu * sv])

    @property
    def sphere_radius(self):
        return self.r

    @property
    def strictly_convex(self):
        return True


class Sheet(jr.AbstractSurface):
    """The plane z = 0 written from scratch, declaring that it is flat."""

    @property
    def num_charts(self):
        return 1

    def domain(self, i):
        return ((-math.inf, -math.inf), (math.inf, math.inf))

    def _embed(self, q, i):
        return jnp.stack([q[0], q[1], jnp.zeros_like(q[0])])

    @property
    def flat(self):
        return True


class Pebble(jr.AbstractSurface):
    """An ellipsoid-like user surface that declares only strict convexity."""

    @property
    def num_charts(self):
        return 1

    def domain(self, i):
        return ((-1.5, -3.0), (1.5, 3.0))

    def _embed(self, q, i):
        cu = jnp.cos(q[0])
        return jnp.stack([cu * jnp.cos(q[1]), -0.7 * cu * jnp.sin(q[1]), jnp.sin(q[0])])

    @property
    def strictly_convex(self):
        return True


def test_default_planner_follows_capabilities():
    """The default planner comes from what the surfaces declare, not their classes:
    user surfaces declaring `sphere_radius` / `flat` / `strictly_convex` get the
    built-ins' planners; a surface that declares nothing gets shooting."""
    user_plane = jr.ParametricSurface(lambda q: jnp.stack([q[0], q[1], 0 * q[0]]))
    cases = [
        (jr.Sphere(1.0), jr.Plane(), jr.BallPlanePlanner),
        (RoundBall(jnp.asarray(1.0)), jr.Plane(), jr.BallPlanePlanner),
        (jr.Sphere(2.0), Sheet(), jr.BallPlanePlanner),
        (jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane(), jr.ConvexPlanePlanner),
        (jr.Ellipsoid(1.0, 0.8, 1.3), Sheet(), jr.ConvexPlanePlanner),
        (Pebble(), jr.Plane(), jr.ConvexPlanePlanner),
        (jr.Sphere(1.0), jr.Sphere(2.0), jr.ShootingPlanner),
        (jr.Torus(2.0, 1.0), jr.Plane(), jr.ShootingPlanner),
        (jr.Ellipsoid(1.0, 0.8, 1.3), jr.Sphere(3.0), jr.ShootingPlanner),
        # the same plane, but it does not say it is flat
        (jr.Sphere(1.0), user_plane, jr.ShootingPlanner),
    ]
    for obj1, obj2, expected in cases:
        got = jr.default_planner(jr.ContactPair(obj1, obj2))
        assert type(got) is expected, (obj1, obj2, got)
    disk = jr.ContactPair(jr.Disk(1.0), jr.Plane())
    assert type(jr.default_planner(disk)) is jr.DiskPlanePlanner
    with pytest.raises(ValueError, match="jr.Disk"):
        jr.BallPlanePlanner().plan(disk, jnp.zeros(4), jnp.zeros(4))


def test_user_ball_on_user_plane_gets_algorithm_41():
    """A ball and a plane written from scratch, declaring `sphere_radius` and
    `flat`, are planned by Algorithm 4.1 to 1e-9, with the same path as jr.Sphere
    on jr.Plane (and a physically valid roll)."""
    pair = jr.ContactPair(RoundBall(jnp.asarray(1.0)), Sheet())
    p0 = jnp.array([0.2, -0.4, 0.1, 0.3, 0.5])
    pf = jr.Config(jnp.array([0.3, -0.4, 1.0, 2.0, 1.0]), charts=(1, 0))
    res = jr.plan(pair, p0, pf)
    assert res.status == "converged", res.message
    assert float(jr.config_error(pair, res.trajectory.final, pf)) <= 1e-9
    assert np.abs(res.trajectory.poses[-1] - pair.pose(pf)).max() < 1e-8
    ref = jr.plan(BALL, p0, pf)
    assert np.abs(np.asarray(res.trajectory.poses - ref.trajectory.poses)).max() < 1e-8
    chk = jr.pose_check(pair, res.trajectory, res.corner_ts)
    assert float(chk.max_slip) < 1e-3 and float(chk.max_spin) < 1e-3


def test_planner_options_round_trip():
    """Keyword options build the default planner's fields; a planner is a hashable,
    comparable Module; `planner=` and keywords give the same plan."""
    planner = jr.default_planner(BALL, tol=1e-8, n_save=101, seed=3)
    assert planner == jr.BallPlanePlanner(tol=1e-8, n_save=101)
    assert hash(planner) == hash(jr.BallPlanePlanner(tol=np.float64(1e-8), n_save=101))
    assert (planner.rtol, planner.atol, planner.tol) == (None, None, 1e-8)
    assert (planner.n_save, planner.max_steps) == (101, 16384)
    shooting = jr.default_planner(
        jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0)),
        seed=5,
        restarts=2,
        n_vertices=3,
        rtol=1e-10,
        atol=1e-11,
        tol=1e-7,
        n_save=11,
        max_steps=99,
    )
    assert shooting == jr.ShootingPlanner(
        rtol=1e-10,
        atol=1e-11,
        tol=1e-7,
        n_save=11,
        max_steps=99,
        seed=5,
        restarts=2,
        n_vertices=3,
    )
    convex = jr.default_planner(
        jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane()), seed=1, n_vertices=9
    )
    assert convex == jr.ConvexPlanePlanner(seed=1)

    pf = jnp.array([0.5, 1.0, 2.0, -1.0, 0.3])
    a = jr.plan(BALL, jnp.zeros(5), pf, n_save=101, tol=1e-8)
    b = jr.plan(BALL, jnp.zeros(5), pf, planner=planner)
    c = planner.plan(BALL, jnp.zeros(5), pf)
    assert a.trajectory.states.shape == (101, 5)
    for other in (b, c):
        assert np.array_equal(
            np.asarray(a.trajectory.states), np.asarray(other.trajectory.states)
        )
    assert a.status == "converged" and float(a.error) <= 1e-9


def test_planner_errors():
    pf = jnp.array([0.5, 1.0, 2.0, -1.0, 0.3])
    ellipsoid = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane())
    with pytest.raises(TypeError, match="unknown keyword arguments"):
        jr.plan(BALL, jnp.zeros(5), pf, restart=3)
    with pytest.raises(TypeError, match="go to the planner"):
        jr.plan(BALL, jnp.zeros(5), pf, planner=jr.BallPlanePlanner(), tol=1e-8)
    with pytest.raises(TypeError, match="must be a planner"):
        jr.plan(BALL, jnp.zeros(5), pf, planner="ball")
    with pytest.raises(ValueError, match="needs a round ball"):
        jr.plan(ellipsoid, jnp.zeros(5), pf, planner=jr.BallPlanePlanner())
    with pytest.raises(ValueError, match="needs a strictly convex obj1"):
        jr.ConvexPlanePlanner().plan(
            jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0)), pf, pf
        )
    with pytest.raises(ValueError, match="batched planning is for a ball"):
        jr.plan_many(ellipsoid, jnp.zeros((2, 5)), jnp.zeros((2, 5)))
    with pytest.raises(ValueError, match="batched planning is for a ball"):
        jr.plan_many(
            BALL, jnp.zeros((2, 5)), jnp.zeros((2, 5)), planner=jr.ShootingPlanner()
        )
    for bad in (dict(tol=-1.0), dict(rtol=float("nan")), dict(n_save=0)):
        with pytest.raises(ValueError, match=list(bad)[0]):
            jr.BallPlanePlanner(**bad)
    with pytest.raises(ValueError, match="restarts"):
        jr.ShootingPlanner(restarts=0)
    with pytest.raises(ValueError, match="seed"):
        jr.ConvexPlanePlanner(seed=1.5)


def test_second_plan_does_not_compile(ball_batch):
    """One compiled program serves every plan with the same options and pair
    structure: other targets, another radius (a traced field), the same options
    given as a planner, and plan_many of another batch of the same size."""
    p0s, pfs, _ = ball_batch
    other = jr.ContactPair(jr.Sphere(1.7), jr.Plane())
    more0, moref = random_configs(7, p0s.shape[0]), random_configs(8, p0s.shape[0])
    jr.plan(BALL, p0s[0], pfs[0])
    with compile_log() as compiled:
        a = jr.plan(BALL, more0[1], moref[1])
        b = jr.plan(other, more0[2], moref[2], planner=jr.BallPlanePlanner())
        c = jr.plan_many(other, more0, moref, n_save=3201)
        jax.block_until_ready((a.error, b.error, c.error))
    assert compiled == [], compiled
    assert float(a.error) <= 1e-9 and float(b.error) <= 1e-9
    assert float(jnp.max(c.error)) <= 1e-9


@pytest.mark.slow
def test_shooting_planner_on_ball_plane():
    """The any-pair planner, chosen explicitly for a ball on the plane, reaches the
    target to its tolerance (independently: chart-free error, end pose, no slip)."""
    p0 = jnp.array([0.1, 0.2, 0.0, 0.0, 0.3])
    pf = jnp.array([-0.3, 0.5, 0.8, -0.4, -0.6])
    planner = jr.ShootingPlanner(n_save=3201)
    res = jr.plan(BALL, p0, pf, planner=planner)
    assert res.status == "converged", res.message
    assert [s.role for s in res.segments] == ["shooting"]
    assert float(jr.config_error(BALL, res.trajectory.final, pf)) <= 1e-9
    assert np.abs(res.trajectory.poses[-1] - BALL.pose(pf)).max() < 1e-7
    chk = jr.pose_check(BALL, res.trajectory, res.corner_ts)
    assert float(chk.max_slip) < 2e-4 and float(chk.max_spin) < 2e-4


def test_shooting_candidates_keep_the_ends_and_the_box():
    # The shooting planner's random starts (one compiled program for every round):
    # each candidate starts and ends exactly at the straight segment's ends (u2 of
    # p0 and of the target), its interior vertices are the segment plus N(0, span^2)
    # noise clipped to the box; rounds differ, and one seed gives the same rounds.
    from jaxroll._plan._plan import _shooting_candidates

    a, b = np.array([0.1, 0.2]), np.array([0.35, -0.7])
    straight = a + np.linspace(0, 1, 6)[:, None] * (b - a)
    straight[-1] = b
    box = np.array([[-0.3, -0.9], [0.5, 1.0]])
    span = np.asarray(0.4)
    rounds = [
        np.asarray(
            _shooting_candidates(0, np.asarray(r, np.int32), n, straight, span, box)
        )
        for r, n in ((0, 1), (1, 64), (2, 64))
    ]
    assert [c.shape for c in rounds] == [(1, 6, 2), (64, 6, 2), (64, 6, 2)]
    for c in rounds:
        assert (c[:, 0] == a).all() and (c[:, -1] == b).all()
        assert (c[:, 1:-1] >= box[0]).all() and (c[:, 1:-1] <= box[1]).all()
    assert not np.allclose(rounds[1], rounds[2])
    again = _shooting_candidates(0, np.asarray(2, np.int32), 64, straight, span, box)
    np.testing.assert_array_equal(np.asarray(again), rounds[2])
    # the unclipped interior noise has the standard deviation span (64 x 4 x 2 draws)
    inner = np.concatenate([c[:, 1:-1] for c in rounds[1:]]) - straight[1:-1]
    free = (inner > box[0] - straight[1:-1] + 1e-12) & (
        inner < box[1] - straight[1:-1] - 1e-12
    )
    assert abs(np.std(inner[free]) / 0.4 - 1) < 0.25
