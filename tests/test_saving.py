"""`SaveTimes` (jaxroll/_saving.py): interior save times written by the solver itself,
without `diffrax.SaveAt(ts=...)`'s host callbacks. It must return what `SaveAt(ts=...)`
returns (the same steps, the same dense output), in value and in both derivative
modes, and the solution itself to the tolerance."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxroll._saving import SaveTimes, loop_kind, save_times_valid, saved_rows

# Duplicates, both ends, and a dense cluster that a single step must cover.
TS = np.concatenate([[0.0, 0.0], np.linspace(0.05, 0.06, 20), [0.5, 0.5, 0.9, 2.0]])
T1 = 2.0
FLOAT64 = jnp.zeros(()).dtype == jnp.float64
# the controller's tolerance, the solution against its closed form, saved-row
# derivatives against SaveAt(ts)'s and against their closed form
SOLVE, EXACT, SAME, CLOSED = (
    (1e-11, 1e-8, 1e-12, 1e-7) if FLOAT64 else (1e-6, 1e-4, 1e-5, 1e-3)
)


def _solve(y0, omega, ts, own: bool, adjoint):
    # y'' = -omega^2 y as a pair (y, y'): y = y0 cos(omega t), exactly.
    term = diffrax.ODETerm(lambda t, y, w: (y[1], -(w**2) * y[0]))
    solver = diffrax.Dopri8()
    if own:
        solver = SaveTimes(solver, jnp.asarray(ts), kind=loop_kind(adjoint))
        saveat = diffrax.SaveAt(t1=True, solver_state=True)
    else:
        saveat = diffrax.SaveAt(ts=jnp.asarray(ts))
    sol = diffrax.diffeqsolve(
        term,
        solver,
        0.0,
        T1,
        # a first step far too long: the controller rejects steps at the start
        1.0,
        (y0, jnp.zeros_like(y0)),
        args=omega,
        saveat=saveat,
        stepsize_controller=diffrax.PIDController(rtol=SOLVE, atol=SOLVE),
        max_steps=4096,
        adjoint=adjoint,
        throw=False,
    )
    rows = saved_rows(sol, (y0, y0)) if own else sol.ys
    return jnp.stack(rows, axis=-1), sol.stats["num_rejected_steps"]


@pytest.mark.parametrize(
    "adjoint",
    [diffrax.RecursiveCheckpointAdjoint(), diffrax.ForwardMode()],
    ids=["reverse", "forward"],
)
def test_save_times_match_saveat_ts(adjoint):
    y0, omega = jnp.asarray(0.7), jnp.asarray(3.0)
    own, rejected = jax.jit(lambda a, b: _solve(a, b, TS, True, adjoint))(y0, omega)
    ref, _ = jax.jit(lambda a, b: _solve(a, b, TS, False, adjoint))(y0, omega)
    assert int(rejected) > 0  # rejected steps' rows were discarded
    np.testing.assert_array_equal(own, ref)
    exact = 0.7 * np.cos(3.0 * TS)
    np.testing.assert_allclose(own[:, 0], exact, rtol=0, atol=EXACT)

    # Derivatives through the saved rows, in the mode the adjoint supports.
    def loss(own):
        return lambda b: jnp.sum(_solve(y0, b, TS, own, adjoint)[0][:, 0] ** 2)

    if isinstance(adjoint, diffrax.ForwardMode):
        d = jax.jit(
            lambda own: jax.jvp(loss(own), (omega,), (1.0,))[1], static_argnums=0
        )
    else:
        d = jax.jit(lambda own: jax.grad(loss(own))(omega), static_argnums=0)
    d_own, d_ref = d(True), d(False)
    np.testing.assert_allclose(d_own, d_ref, rtol=SAME, atol=0)
    # against the closed form: d/dw sum (y0 cos(w t))^2 = -sum y0^2 t sin(2 w t)
    closed = -np.sum(0.49 * TS * np.sin(2 * 3.0 * TS))
    np.testing.assert_allclose(d_own, closed, rtol=CLOSED)


def test_save_times_valid():
    ok = [np.array([0.0, 0.5, 0.5, 1.0]), np.array([1.0])]
    bad = [
        np.array([0.0, 0.6, 0.5]),
        np.array([-0.1, 0.5]),
        np.array([0.5, 1.5]),
        np.array([0.2, np.nan]),
    ]
    for ts in ok:
        assert bool(save_times_valid(jnp.asarray(ts), 1.0)), ts
    for ts in bad:
        assert not bool(save_times_valid(jnp.asarray(ts), 1.0)), ts
    assert loop_kind(diffrax.DirectAdjoint()) is None


def test_lift_reports_invalid_traced_save_times():
    # Save times traced in the user's program are checked there, as a result code
    # (what diffrax's callbacks checked before).
    import jaxroll as jr

    pair = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane())
    p0 = jr.Config(jnp.zeros(5))
    curve = jr.curves.Polyline(jnp.array([[0.0, 0.0], [0.3, 0.0], [0.3, 0.2]]))
    result = jax.jit(lambda ts: jr.lift(pair, p0, curve, ts=ts, throw=False).result)
    assert result(jnp.array([0.0, 0.3, 0.7])) == jr.RESULTS.successful
    for ts in ([0.0, 0.7, 0.3], [0.0, 0.5, 1.2]):
        assert result(jnp.array(ts)) == jr.RESULTS.save_times_invalid
    # raised by the program (the user's jit holds the check)
    with pytest.raises(Exception, match="must be increasing"):
        jax.jit(lambda ts: jr.lift(pair, p0, curve, ts=ts).states)(
            jnp.array([0.0, 0.7, 0.3])
        )
