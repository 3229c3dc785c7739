"""`jr.shorten` / `jr.plan(objective="length")` and the plans' time axis (timed by
rolled length). Checked against the pose check (no slip, no spin), the chart-aware
end error computed again from the trajectory, lengths summed independently from the
path's vertices, and, for the time axis, the ball's pure-rolling relation
|omega| = speed / r."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxroll as jr
from jaxroll._plan._shorten import plan_vertices

FLOAT64 = jax.config.jax_enable_x64

F64 = pytest.mark.skipif(not FLOAT64, reason="float64 tolerances")
# The shortening test runs in CI's float32 pass too, at the planners' float32 `tol`.
PLAN_TOL = 1e-9 if FLOAT64 else 1e-3
EXACT = 1e-12 if FLOAT64 else 1e-5

BALL = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
N_SAVE = 201
# The last target is one where Algorithm 4.1 needs no Lemma 4.1 square (its null
# polygons used to take 4/21 of the time axis each, with zero inputs).
P0S = np.array(
    [[0.1, 0.2, 0.0, 0.0, 0.0], [-0.4, 1.0, 0.5, 0.3, 1.0], [0.0, 0.0, 0.0, 0.0, 0.0]]
)
PFS = np.array(
    [
        [0.5, 1.0, 2.0, -1.0, 0.3],
        [0.7, -2.0, -1.0, 1.5, -2.0],
        [0.3, 0.2, 0.5, 0.1, 0.2],
    ]
)


def _element(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i] if hasattr(x, "ndim") else x, tree)


@pytest.fixture(scope="module")
def plans():
    return jr.plan_many(BALL, P0S, PFS, n_save=N_SAVE)


@pytest.fixture(scope="module")
def shortened(plans):
    return jr.shorten(BALL, plans)


@F64
def test_time_axis_is_rolled_length(plans):
    """Equally spaced samples, corners at the rolled-length fractions of the path's
    vertices, constant speed = total length between corners, and no sample with
    zero input (|omega| = speed / r for a ball of radius r = 1)."""
    for i in range(len(P0S)):
        p = _element(plans, i)
        assert str(jr.result_name(p.result)) == "successful"
        ts = np.asarray(p.trajectory.ts)
        np.testing.assert_allclose(ts, np.linspace(0, 1, N_SAVE), atol=1e-15)
        v = np.asarray(plan_vertices(p))
        seg = np.linalg.norm(np.diff(v, axis=0), axis=1)
        total = seg.sum()
        knots = np.concatenate([[0.0], np.cumsum(seg) / total])
        np.testing.assert_allclose(np.asarray(p.knots), knots, atol=1e-12)
        np.testing.assert_allclose(p.corner_ts, knots[1:-1], atol=1e-12)
        np.testing.assert_allclose(float(p.length), total, rtol=1e-12)
        x = np.asarray(p.trajectory.states[:, 2:4])
        speed = np.linalg.norm(np.diff(x, axis=0), axis=1) / np.diff(ts)
        straddle = np.any(
            (ts[:-1, None] < knots[None, 1:-1]) & (knots[None, 1:-1] < ts[1:, None]),
            axis=1,
        )
        np.testing.assert_allclose(speed[~straddle], total, rtol=1e-9)
        omega = np.linalg.norm(np.asarray(p.trajectory.omega), axis=1)
        np.testing.assert_allclose(omega, total / 1.0, rtol=1e-9)
        chk = jr.pose_check(BALL, p.trajectory, p.corner_ts)
        assert float(chk.max_slip) < 2e-4 and float(chk.max_spin) < 2e-4


@F64
def test_null_squares_take_no_time(plans):
    """The third plan's unneeded squares are null polygons: their corners all sit
    at one time (zero-length intervals), and no interval of positive length has
    zero input."""
    p = _element(plans, 2)
    knots = np.asarray(p.knots)
    assert np.sum(np.diff(knots) == 0) >= 8  # two null squares, 4 segments each
    assert np.all(np.linalg.norm(np.asarray(p.trajectory.omega), axis=1) > 1.0)


def test_shortened_reaches_target_and_is_shorter(plans, shortened):
    for i in range(len(P0S)):
        old, new = _element(plans, i), _element(shortened, i)
        assert str(jr.result_name(new.result)) == "successful"
        assert [s.role for s in new.segments] == ["shortened"]
        # the end, recomputed from the trajectory, chart-aware
        err = float(jr.config_error(BALL, new.trajectory.final, new.pf))
        assert err <= PLAN_TOL and float(new.error) <= PLAN_TOL
        np.testing.assert_allclose(
            np.asarray(new.trajectory.states[0]), P0S[i], atol=EXACT
        )
        # not longer; here much shorter (Algorithm 4.1's squares leave much room)
        assert float(new.length) <= 0.9 * float(old.length)
        v = np.asarray(plan_vertices(new))
        np.testing.assert_allclose(
            float(new.length), np.linalg.norm(np.diff(v, axis=0), axis=1).sum(),
            rtol=EXACT,
        )  # fmt: skip
        np.testing.assert_allclose(
            float(new.trajectory.final_length),
            float(new.length),
            rtol=1e-9 if FLOAT64 else 1e-4,
        )
        chk = jr.pose_check(BALL, new.trajectory, new.corner_ts)
        assert float(chk.max_slip) < 2e-4 and float(chk.max_spin) < 2e-4


def test_another_schedule_compiles_nothing_new(plans):
    # The Adam steps and learning rate are arrays of the program: another schedule
    # traces nothing new, and still reaches each target on a path no longer than
    # the plan's.
    from test_programs import traces

    jr.shorten(BALL, plans, steps=40)  # compiled here if this test runs alone
    with traces() as t:
        other = jr.shorten(BALL, plans, steps=300, learning_rate=0.03)
    assert t == [], t  # (under the batch's vmap a retrace is named "_fn")
    for i in range(len(P0S)):
        old, new = _element(plans, i), _element(other, i)
        assert str(jr.result_name(new.result)) == "successful"
        err = float(jr.config_error(BALL, new.trajectory.final, new.pf))
        assert err <= PLAN_TOL and float(new.length) <= float(old.length)


@F64
def test_objective_length_matches_shorten(shortened):
    """`jr.plan(..., objective="length")` is `jr.shorten` of the planner's plan."""
    p = jr.plan(BALL, P0S[0], PFS[0], n_save=N_SAVE, objective="length")
    ref = _element(shortened, 0)
    assert p.status == "converged" and float(p.error) <= 1e-9
    # the same optimisation alone and in a vmapped batch: rounding differs over the
    # Adam steps, so the local optima agree only closely
    np.testing.assert_allclose(float(p.length), float(ref.length), rtol=1e-3)


def test_errors(plans):
    with pytest.raises(TypeError, match="jr.Plan"):
        jr.shorten(BALL, jnp.zeros(5))
    for lr in (float("nan"), 0.0):
        with pytest.raises(ValueError, match="`learning_rate` must be a finite"):
            jr.shorten(BALL, plans, learning_rate=lr)
    with pytest.raises(ValueError, match="objective"):
        jr.plan(BALL, P0S[0], PFS[0], objective="time")
    with pytest.raises(TypeError, match="region1"):
        jr.plan(BALL, P0S[0], PFS[0], region1="band")


@F64
@pytest.mark.slow
def test_shorten_ellipsoid_plane():
    pair = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane())
    p0, pf = jnp.zeros(5), jnp.array([0.3, 0.5, 1.0, -0.5, 0.4])
    old = jr.plan(pair, p0, pf, n_save=N_SAVE)
    new = jr.shorten(pair, old)
    assert old.status == "converged" and new.status == "converged"
    assert float(jr.config_error(pair, new.trajectory.final, pf)) <= 1e-9
    assert float(new.length) < float(old.length)
    chk = jr.pose_check(pair, new.trajectory, new.corner_ts)
    assert float(chk.max_slip) < 2e-4 and float(chk.max_spin) < 2e-4


@F64
def test_plan_file_keeps_the_time_axis(plans, tmp_path):
    p = _element(plans, 0)
    for name in ("p.json", "p.npz"):
        p.save(tmp_path / name)
        back = jr.load_plan(tmp_path / name)
        np.testing.assert_allclose(np.asarray(back.knots), np.asarray(p.knots))
        np.testing.assert_allclose(back.corner_ts, p.corner_ts)
        np.testing.assert_allclose(
            np.asarray(back.trajectory.omega), np.asarray(p.trajectory.omega)
        )
