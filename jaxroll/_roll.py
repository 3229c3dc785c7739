"""Commanded motion: `jr.roll` integrates Montana's equations for a given relative
angular velocity `omega(t)` and sliding velocity `v(t)` (the paper's Theorem 2.1;
docs/math.md section 3), sliding and spinning included, for any pair (the disk too).

The ODE state is `(coords, s, bad, chart1, chart2)`: the configuration (5,) ((4,) for
the disk), the length `s` of the contact point's path on obj2, the integral `bad` of
the commanded components that would break contact (`|v_z|`, and `|omega_x|` for the
upright disk), and the chart index of each body carried as floats with zero
derivative. It is integrated with diffrax through the lift's chart-switching solver
wrapper (`jaxroll._lift._ChartSwitching`): after every accepted step a contact point
near the edge of its chart moves to the best chart of its atlas, with `psi`
re-expressed in the new frame, per batch element.

Commands are callables of `t` (any jit-able function, or an equinox Module such as
`jr.PiecewiseConstant` and `jr.CubicSpline` built from samples, whose arrays are
differentiable). `frame=` says in which frame their components are given; only the
body frames are independent of the charts the solve passes through.
"""

from typing import Any, Literal

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Float

from ._contact import Config, ContactPair, as_config
from ._curves import _check_user_curve
from ._custom_types import ArrayLikeOrSequence, ConfigCoords
from ._lift import (
    _all_finite,
    _bounded,
    _ChartSwitching,
    _check_options,
    _default_tols,
    _frame_angle,
    _pack,
    _point_status,
    _unpack,
)
from ._misc import as_float, q_psi, safe_norm
from ._progress import as_meter
from ._results import RESULTS, raise_if_failed
from ._saving import (
    SaveTimes,
    loop_kind,
    rows_with_final,
    save_times_valid,
)
from ._stored import stored_program
from ._types import Trajectory

__all__ = ["CubicSpline", "PiecewiseConstant", "roll", "roll_many"]


# ------------------------------------------------------------------ commands


def _knots(ts, values, who: str, min_knots: int) -> tuple[Array, Array]:
    ts, values = as_float(ts), as_float(values)
    if ts.ndim != 1 or ts.shape[0] < min_knots:
        raise ValueError(
            f"{who}: `ts` must be 1-d with at least {min_knots} knot(s), got shape "
            f"{ts.shape}."
        )
    if values.ndim != 2 or values.shape[0] != ts.shape[0]:
        raise ValueError(
            f"{who}: `values` must have shape (K, d) with K = len(ts) = {ts.shape[0]} "
            f"(one row per knot), got {values.shape}."
        )
    if not isinstance(ts, jax.core.Tracer):
        t = np.asarray(ts)
        if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
            raise ValueError(
                f"{who}: `ts` must be finite and strictly increasing, got {t.tolist()}."
            )
    dtype = jnp.result_type(ts, values)
    return ts.astype(dtype), values.astype(dtype)


class PiecewiseConstant(eqx.Module):
    """A piecewise-constant command: `values[k]` on `ts[k] <= t < ts[k + 1]` (the last
    row from `ts[-1]` on, the first row before `ts[0]`).

    - `ts` (K,): strictly increasing knot times.
    - `values` (K, d): one row per piece, e.g. d = 3 for an angular velocity.

    `jump_ts` (the knots after the first) are handed to the step-size controller by
    `jr.roll`, so steps end exactly at the jumps. Differentiable in `values`.

    **Example:** `jr.PiecewiseConstant([0.0, 0.5], [[0, 1.0, 0], [0, 0, 2.0]])`:
    roll about y1 for t < 0.5, then spin.
    """

    ts: Float[Array, " K"]
    values: Float[Array, "K d"]

    def __init__(self, ts: ArrayLikeOrSequence, values: ArrayLikeOrSequence):
        self.ts, self.values = _knots(ts, values, "PiecewiseConstant", 1)

    def __call__(self, t: ArrayLike) -> Float[Array, " d"]:
        if self.ts.shape[0] == 1:
            # A constant (as `jr.roll` makes of a (3,) array): no search, no gather
            # in the vector field.
            return self.values[0]
        k = jnp.searchsorted(self.ts, t, side="right") - 1
        return self.values[jnp.clip(k, 0, self.ts.shape[0] - 1)]

    @property
    def jump_ts(self) -> Array | None:
        return self.ts[1:] if self.ts.shape[0] > 1 else None


class CubicSpline(eqx.Module):
    """The natural cubic spline through samples `values[k]` at `ts[k]` (C2, zero
    second derivative at both ends; outside `[ts[0], ts[-1]]` the end cubics
    continue).

    - `ts` (K,), K >= 2: strictly increasing sample times.
    - `values` (K, d): samples.

    The second derivatives at the knots (`moments`, (K, d)) are solved for once, by
    the tridiagonal system of the natural spline, when the spline is built: to
    differentiate with respect to the samples, build the spline inside the
    differentiated function (as with diffrax's interpolation coefficients).
    """

    ts: Float[Array, " K"]
    values: Float[Array, "K d"]
    moments: Float[Array, "K d"]

    def __init__(self, ts: ArrayLikeOrSequence, values: ArrayLikeOrSequence):
        ts, values = _knots(ts, values, "CubicSpline", 2)
        h = jnp.diff(ts)
        slopes = jnp.diff(values, axis=0) / h[:, None]
        n = ts.shape[0]
        if n == 2:
            moments = jnp.zeros_like(values)
        else:
            # h[i-1] M[i-1] + 2 (h[i-1] + h[i]) M[i] + h[i] M[i+1] = 6 (slope[i] -
            # slope[i-1]) for the interior knots, M = 0 at both ends.
            zero = jnp.zeros((1,), ts.dtype)
            lower = jnp.concatenate([zero, h[1:-1]])
            diag = 2 * (h[:-1] + h[1:])
            upper = jnp.concatenate([h[1:-1], zero])
            rhs = 6 * (slopes[1:] - slopes[:-1])
            inner = jax.lax.linalg.tridiagonal_solve(lower, diag, upper, rhs)
            edge = jnp.zeros((1, values.shape[1]), ts.dtype)
            moments = jnp.concatenate([edge, inner, edge])
        self.ts, self.values, self.moments = ts, values, moments

    def __call__(self, t: ArrayLike) -> Float[Array, " d"]:
        k = jnp.clip(jnp.searchsorted(self.ts, t, side="right") - 1, 0, len(self) - 2)
        t0, t1 = self.ts[k], self.ts[k + 1]
        y0, y1 = self.values[k], self.values[k + 1]
        m0, m1 = self.moments[k], self.moments[k + 1]
        h = t1 - t0
        a, b = (t1 - t) / h, (t - t0) / h
        return a * y0 + b * y1 + ((a**3 - a) * m0 + (b**3 - b) * m1) * (h * h) / 6

    def __len__(self) -> int:
        return self.ts.shape[0]


def _as_command(x, name: str):
    """A callable `t -> (d,)`: callables as they are, an array as a constant."""
    if x is None or callable(x):
        return x
    arr = as_float(x)
    if arr.ndim != 1:
        raise ValueError(
            f"roll: `{name}` must be a callable of t, or a constant of shape (3,) "
            f"(or (2,) for `v`), got an array of shape {arr.shape}. For samples use "
            "jr.PiecewiseConstant(ts, values) or jr.CubicSpline(ts, values)."
        )
    return PiecewiseConstant(jnp.zeros((1,), arr.dtype), arr[None])


def _command_shape(command, name: str, allowed, dtype) -> tuple[int, ...]:
    try:
        out = eqx.filter_eval_shape(command, jnp.zeros((), dtype))
    except Exception as e:
        raise TypeError(
            f"roll: `{name}` must be a jit-able callable of a scalar time t; calling "
            f"it on a traced scalar failed: {type(e).__name__}: {e}"
        ) from None
    shape = getattr(out, "shape", None)
    if shape not in allowed or not jnp.issubdtype(out.dtype, jnp.floating):
        raise ValueError(
            f"roll: `{name}(t)` must return a float array of shape "
            f"{' or '.join(map(str, allowed))}, got "
            f"{shape if shape is not None else type(out).__name__}"
            f"{'' if shape is None else ' of dtype ' + str(out.dtype)}."
        )
    return shape


def _jump_ts(*commands):
    jumps = [
        c.jump_ts
        for c in commands
        if c is not None and getattr(c, "jump_ts", None) is not None
    ]
    return jnp.concatenate([jnp.ravel(j) for j in jumps]) if jumps else None


# --------------------------------------------------------------- the problem


class _RollProblem(eqx.Module):
    """Everything the vector field needs; passed to diffrax as `args`. Provides what
    `_ChartSwitching` reads of its problem (`surf_o`, `surf_c`, `edges`, `switch`,
    `can_switch`): here "o" is obj1 and "c" is obj2."""

    pair: ContactPair
    omega: Any
    v: Any
    frame: str = eqx.field(static=True)
    margin: float = eqx.field(static=True)

    @property
    def dim(self) -> int:
        return self.pair.dim

    @property
    def surf_o(self):
        # The disk's rim has no charts: stand in with obj2's one-chart plane (no
        # edge, nothing to switch).
        return self.pair.obj2 if self.pair.is_disk else self.pair.obj1

    @property
    def surf_c(self):
        return self.pair.obj2

    @property
    def can_switch(self) -> bool:
        return self.surf_o.num_charts > 1 or self.surf_c.num_charts > 1

    def config(self, y) -> Config:
        """The configuration of state `y`; charts stay static (NumPy) when no
        surface of the pair has several, so the geometry dispatches statically."""
        coords = y[: self.dim]
        if self.can_switch:
            charts = jnp.round(y[self.dim + 2 :]).astype(jnp.int32)
        else:
            charts = np.zeros((2,), np.int32)
        return Config(coords, charts)

    def commands(self, t, p: Config) -> tuple[Array, Array]:
        """`(omega, v)` (3,) each in obj1's contact frame at `p`."""
        dtype = p.coords.dtype
        w = jnp.asarray(self.omega(t), dtype)
        if self.v is None:
            v = jnp.zeros((3,), dtype)
        else:
            v = jnp.asarray(self.v(t), dtype)
            if v.shape == (2,):
                v = jnp.concatenate([v, jnp.zeros((1,), dtype)])
        if self.frame != "contact":
            F1, _, F2, _ = self.pair.contact_frames(p)
            if self.frame == "body1":
                to_contact = F1.T
            else:  # body2: F1^T R12^T = Q(psi) F2^T
                to_contact = q_psi(p.psi) @ F2.T
            w, v = to_contact @ w, to_contact @ v
        return w, v

    def rates(self, t, y):
        """`(p', s', bad')`."""
        p = self.config(y)
        w, v = self.commands(t, p)
        dp = self.pair.velocity(p, w, v, check=False)
        du2 = dp[-3:-1]
        # The speed of the contact point over obj2, |f2_u du2| (= |M2 du2|, M2 = E
        # f2_u with E orthonormal): one first-order jvp of the embedding, not a
        # second `local_geometry` (its second derivatives and forms), which XLA does
        # not merge with the one inside `pair.velocity` (a quarter of a batched
        # roll's cost; bench/bench_roll.py).
        _, dx2 = jax.jvp(lambda q: self.pair.obj2.embed(q, p.chart2), (p.u2,), (du2,))
        ds = safe_norm(dx2)
        bad = jnp.abs(v[2])
        if self.pair.is_disk:
            bad = bad + jnp.abs(w[0])
        return dp, ds, bad

    def vector_field(self, t, y, args):
        dp, ds, bad = self.rates(t, _unpack(y))
        zero = jnp.zeros((2,), dp.dtype)
        return _pack(jnp.concatenate([dp, ds[None], bad[None], zero]))

    def edges(self, t, y):
        p = self.config(y)
        inf = jnp.full((), jnp.inf, y.dtype)
        e1, e2 = inf, inf
        if not self.pair.is_disk and _bounded(self.pair.obj1):
            e1 = self.pair.obj1.edge_distance(p.u1, p.chart1)
        if _bounded(self.pair.obj2):
            e2 = self.pair.obj2.edge_distance(p.u2, p.chart2)
        return e1, e2

    def switch(self, t, y, edges=None):
        """Move contact points near the edge of their chart to the chart of their
        atlas farthest from its edge (`psi` re-expressed by the frame angle, as the
        lift does). Returns `(y, switched, outside)`."""
        e = self.edges(t, y) if edges is None else edges
        if not self.can_switch:
            return y, jnp.zeros((), bool), (e[0] < 0) | (e[1] < 0)
        p = self.config(y)
        d = self.dim

        def do(y):
            coords, charts = y[:d], y[d + 2 :]
            psi = coords[-1]
            moved = jnp.zeros((), bool)
            parts = []
            for i, (surf, q, c) in enumerate(
                ((self.surf_o, p.u1, p.chart1), (self.surf_c, p.u2, p.chart2))
            ):
                if surf.num_charts == 1 or (i == 0 and self.pair.is_disk):
                    parts.append((q, charts[i]))
                    continue
                best, qb = surf.best_chart(q, c)
                eb = surf.edge_distance(qb, best)
                ok = (e[i] < self.margin) & (best != c) & (eb > e[i])
                delta = jnp.where(ok, _frame_angle(surf, q, c, qb, best), 0.0)
                psi = psi - delta
                moved = moved | ok
                parts.append(
                    (
                        jnp.where(ok, qb, q),
                        jnp.where(ok, best.astype(y.dtype), charts[i]),
                    )
                )
            (q1, c1), (q2, c2) = parts
            coords = jnp.concatenate([q1, q2, psi[None]])
            return jnp.concatenate([coords, y[d : d + 2], jnp.stack([c1, c2])]), moved

        def skip(y):
            return y, jnp.zeros((), bool)

        need = (e[0] < self.margin) | (e[1] < self.margin)
        # Under vmap: one cond for the batch (`do` moves only the elements that
        # need it), not both branches for every element.
        y, switched = jax.lax.cond(eqxi.unvmap_any(need), do, skip, y)
        e = self.edges(t, y)
        return y, switched, (e[0] < 0) | (e[1] < 0)

    def outputs(self, t, y):
        """One saved row: state, charts, pose (as `pair.pose`), the commanded omega
        in obj1's contact frame, the length so far and `bad`."""
        finite = jnp.all(jnp.isfinite(y))
        y = jnp.where(finite, y, 0.0)
        p = self.config(y)
        pose = self.pair.pose(p, check=False)
        w, _ = self.commands(t, p)
        charts = jnp.broadcast_to(jnp.asarray(p.charts, jnp.int32), (2,))
        bad = lambda x: jnp.where(finite, x, jnp.inf)
        s, viol = y[self.dim], y[self.dim + 1]
        return bad(p.coords), charts, bad(pose), bad(w), bad(s), viol


def _state_norm(y) -> Array:
    # The chart indices carry no error.
    return optx.rms_norm(y[:-2])


# ---------------------------------------------------------------- the program


@stored_program
@eqx.filter_jit
def _roll_program(pair, p0, omega, v, ts, t1, options):
    """One roll, compiled: start checks, the diffrax solve, saved rows, result."""
    (frame, solver, rtol, atol, dt0, controller, max_steps, margin, adjoint, meter) = (
        options[:-1]
    )
    ends = options[-1]
    dtype = p0.coords.dtype
    # The commands' structure is checked here, at trace time: outside the program
    # tracing them again on every call cost more than a small batch's solve.
    _command_shape(omega, "omega", ((3,),), dtype)
    if v is not None:
        _command_shape(v, "v", ((2,), (3,)), dtype)
    ts = jnp.asarray(ts, dtype)
    # The time span as Python numbers (static, as in `jr.lift`): diffrax's check of
    # its direction is then decided at trace time, not a host callback in the
    # program (a new `t1` compiles anew).
    t0 = jnp.zeros((), dtype)
    finite = _all_finite((p0.coords, omega, v, pair)) & jnp.isfinite(jnp.asarray(t1))
    stand_in = lambda tree: jax.tree_util.tree_map(
        lambda x: (
            jnp.where(finite, x, jnp.ones_like(x)) if eqx.is_inexact_array(x) else x
        ),
        tree,
    )
    coords0 = stand_in(p0.coords)
    omega, v, pair = stand_in(omega), stand_in(v), stand_in(pair)
    problem = _RollProblem(pair, omega, v, frame, margin)

    zero2 = jnp.zeros((2,), dtype)
    y0 = jnp.concatenate([coords0, zero2, jnp.asarray(p0.charts, dtype)])
    y0, _, outside0 = problem.switch(t0, y0)
    p_start = problem.config(y0)
    if pair.is_disk:
        start_status = jnp.zeros((), jnp.int32)
        outside_p0 = jnp.zeros((), bool)
    else:
        start_status = jnp.maximum(
            _point_status(pair.obj1, p_start.u1, p_start.chart1),
            _point_status(pair.obj2, p_start.u2, p_start.chart2),
        )
        outside_p0 = (pair.obj1.edge_distance(p0.u1, p0.chart1) < 0) | (
            pair.obj2.edge_distance(p0.u2, p0.chart2) < 0
        )
    singular0 = pair.status(p_start) == 4

    if solver is None:
        inner = diffrax.Dopri8() if dtype == jnp.float64 else diffrax.Tsit5()
    else:
        inner = solver.solver if isinstance(solver, _ChartSwitching) else solver
    if controller is None:
        controller = diffrax.PIDController(rtol=rtol, atol=atol, norm=_state_norm)
    adaptive = isinstance(controller, diffrax.AbstractAdaptiveStepSizeController)
    jumps = _jump_ts(omega, v)
    if jumps is not None and adaptive:
        controller = diffrax.ClipStepSizeController(controller, jump_ts=jumps)
    if dt0 is None and adaptive:
        dt0 = t1 / 64
    stepper = _ChartSwitching(inner)
    own_saves = ends is None and loop_kind(adjoint) is not None
    if ends is not None:
        saveat = diffrax.SaveAt(t0=True, t1=True)
    elif own_saves:
        # Interior rows saved by the solver itself (no host callback: `_saving.py`).
        stepper = SaveTimes(stepper, ts, kind=loop_kind(adjoint))
        saveat = diffrax.SaveAt(t1=True, solver_state=True)
    else:
        saveat = diffrax.SaveAt(ts=ts, t1=True)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(problem.vector_field),
        stepper,
        t0=0.0,
        t1=t1,
        dt0=dt0,
        y0=_pack(y0),
        args=problem,
        saveat=saveat,
        stepsize_controller=controller,
        max_steps=max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        progress_meter=meter,
        throw=False,
    )
    ys = rows_with_final(sol, _pack(y0)) if own_saves else sol.ys
    ys = jnp.stack(ys, axis=-1)
    if ends is not None:
        ys = ys[np.asarray(ends + (1,))]
    ts_all = jnp.concatenate([ts, jnp.full((1,), t1, dtype)])
    states, charts, poses, omegas, length, viol = jax.vmap(problem.outputs)(ts_all, ys)

    res = RESULTS.promote(sol.result)
    res = RESULTS.where(res == RESULTS.max_steps_reached, RESULTS.max_steps, res)
    res = RESULTS.where(res == RESULTS.breakdown, RESULTS.outside_domain, res)
    nonfinite_out = ~(
        jnp.all(jnp.isfinite(states))
        & jnp.all(jnp.isfinite(poses))
        & jnp.all(jnp.isfinite(omegas))
    )
    ok = res == RESULTS.successful
    res = RESULTS.where(ok & nonfinite_out, RESULTS.chart_singular, res)
    # Contact is broken where the step loop ran: the integral is exact (zero for
    # commands that keep contact), not a tolerance.
    ok = res == RESULTS.successful
    res = RESULTS.where(ok & (viol[-1] > 0), RESULTS.breaks_contact, res)
    res = RESULTS.where(start_status == 3, RESULTS.chart_singular, res)
    res = RESULTS.where(singular0, RESULTS.relative_curvature_singular, res)
    res = RESULTS.where(
        (start_status == 2) | outside0 | outside_p0, RESULTS.outside_domain, res
    )
    res = RESULTS.where(~save_times_valid(ts, t1), RESULTS.save_times_invalid, res)
    res = RESULTS.where(~finite, RESULTS.nonfinite_input, res)

    nan = lambda x: jnp.where(finite, x, jnp.nan)
    return Trajectory(
        ts=ts,
        states=nan(states[:-1]),
        charts=charts[:-1],
        poses=nan(poses[:-1]),
        omega=nan(omegas[:-1]),
        length=nan(length[:-1]),
        final_state=nan(states[-1]),
        final_charts=charts[-1],
        final_length=nan(length[-1]),
        result=res,
        num_steps=sol.stats["num_steps"],
    )


_FRAMES = ("contact", "body1", "body2")


def _prepare(pair, omega, t1, ts, n_save, frame, who):
    """Checks shared by `roll` and `roll_many` before the program: the pair, the
    frame, the time span; returns the save times. (The commands' shapes are checked
    when the program is traced, `_roll_program`.)"""
    if not isinstance(pair, ContactPair):
        raise TypeError(f"{who}: `pair` must be a jr.ContactPair, got {type(pair)}.")
    if frame not in _FRAMES:
        raise ValueError(f"{who}: `frame` must be one of {_FRAMES}, got {frame!r}.")
    if omega is None:
        raise TypeError(
            f"{who}: `omega` is required (a callable of t or a (3,) array)."
        )
    if not isinstance(t1, jax.core.Tracer):
        if not (np.ndim(t1) == 0 and np.isfinite(float(t1)) and float(t1) > 0):
            raise ValueError(f"{who}: `t1` must be a finite time > 0, got {t1!r}.")
    if ts is None:
        if not (isinstance(n_save, (int, np.integer)) and n_save >= 1):
            raise ValueError(f"{who}: `n_save` must be a positive int, got {n_save!r}.")
        ts = np.linspace(0.0, 1.0, int(n_save)) * (
            t1 if isinstance(t1, jax.core.Tracer) else float(t1)
        )
    if not isinstance(ts, jax.core.Tracer) and not isinstance(t1, jax.core.Tracer):
        tc = np.asarray(ts, dtype=np.float64)
        if tc.ndim != 1 or tc.shape[0] < 1:
            raise ValueError(
                f"{who}: `ts` must be a non-empty 1-d array, got {tc.shape}."
            )
        if not (np.all((tc >= 0) & (tc <= float(t1))) and np.all(np.diff(tc) >= 0)):
            raise ValueError(
                f"{who}: `ts` must be increasing and lie in [0, t1] = [0, {float(t1)}], "
                f"got {tc.tolist()}."
            )
    return ts


def _ends(ts, t1):
    """`ts` (concrete) as row indices 0/1 when every save time is `0` or `t1`: then
    only the ends are saved (no dense interpolation, and no host callback of
    `diffrax.SaveAt(ts=...)`'s checks in the program), else None."""
    if isinstance(ts, jax.core.Tracer) or isinstance(t1, jax.core.Tracer):
        return None
    ts = np.asarray(ts)
    if np.all((ts == 0.0) | (ts == float(t1))):
        return tuple(int(x) for x in (ts == float(t1)))
    return None


def _options(
    dtype,
    frame,
    solver,
    rtol,
    atol,
    dt0,
    controller,
    max_steps,
    margin,
    adjoint,
    meter,
    who,
):
    rtol_d, atol_d = _default_tols(dtype)
    rtol = rtol_d if rtol is None else rtol
    atol = atol_d if atol is None else atol
    try:
        _check_options(rtol, atol, 0.0, chart_margin=margin, max_steps=max_steps)
    except ValueError as e:
        raise ValueError(str(e).replace("lift:", f"{who}:", 1)) from None
    return (
        frame,
        solver,
        rtol,
        atol,
        dt0,
        controller,
        max_steps,
        float(margin),
        adjoint,
        as_meter(meter, who),
    )


def roll(
    pair: ContactPair,
    p0: Config | ConfigCoords,
    omega: Any,
    v: Any = None,
    *,
    t1: float = 1.0,
    ts: ArrayLikeOrSequence | None = None,
    n_save: int = 101,
    frame: Literal["contact", "body1", "body2"] = "contact",
    solver: diffrax.AbstractSolver | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    dt0: float | None = None,
    stepsize_controller: diffrax.AbstractStepSizeController | None = None,
    max_steps: int = 4096,
    chart_margin: float = 0.5,
    adjoint: diffrax.AbstractAdjoint | None = None,
    progress_meter: diffrax.AbstractProgressMeter | None = None,
    throw: bool = True,
) -> Trajectory:
    """Commanded motion: integrate Montana's equations (the paper's Theorem 2.1;
    docs/math.md section 3) from `p0` over `0 <= t <= t1` for a commanded relative
    angular velocity `omega(t)` and sliding velocity `v(t)` of obj1 on obj2.

    **Arguments:**

    - `pair`: a `jr.ContactPair` (two surfaces, or `jr.Disk` on the plane).
    - `p0`: the start, a `jr.Config` or an array of shape (`pair.dim`,) ((5,), (4,)
      for the disk; charts (0, 0)).
    - `omega`: obj1's angular velocity relative to obj2, a jit-able callable
      `t -> (3,)` (e.g. `jr.PiecewiseConstant(ts, values)`, `jr.CubicSpline(ts,
      values)`, any equinox Module with `__call__`) or a constant (3,) array.
      For the disk `omega = (0, -drive, steer)`: `omega[1]` turns the rim (`u1' =
      -omega[1]`), `omega[2]` steers; it stays upright, so `omega[0]` must be 0.
    - `v`: the slip velocity of obj1's material point at the contact, `t -> (2,)` or
      `(3,)` (or a constant); None (default) for no slip. `v[2]` must be 0.
    - `frame`: the frame of the components of `omega` and `v`: `"contact"` (default)
      obj1's contact frame `x1, y1, n1` of the chart in use (as `pair.velocity` and
      a lift's `trajectory.omega`; when a contact point changes chart the frame
      changes with it, so on a surface with several charts give commands in a body
      frame for motions that leave a chart); `"body1"` obj1's body coordinates;
      `"body2"` obj2's body coordinates (for a plane obj2, the world).
    - `t1`: the end time (> 0); `ts` save times in `[0, t1]` (1-d, increasing), else
      `n_save` equally spaced.
    - `solver`, `rtol`, `atol`, `dt0`, `stepsize_controller`, `max_steps`,
      `chart_margin`, `adjoint`, `progress_meter`: as for `jr.lift` (defaults Dopri8
      in float64, Tsit5 in float32, tolerances 1e-9 / 1e-5). The commands'
      `jump_ts` (the knots of a `jr.PiecewiseConstant`) are added to adaptive
      controllers with `diffrax.ClipStepSizeController`.
    - `throw`: raise `jr.JaxrollError` after the program on failure (default); with
      `throw=False` read `result` (per element under `vmap`).

    **Returns:** a `jr.Trajectory` with `ts` (N,) in `[0, t1]`, `states` (N, dim),
    `charts`, `poses`, `omega` (N, 3) (the command in obj1's contact frame of the
    chart in `charts`), `length` (N,) (length of the contact point's path on obj2),
    `final_state`, `result` (`RESULTS.breaks_contact` when a command has `v[2] != 0`,
    or `omega[0] != 0` for the disk, anywhere it was applied).

    **Example:** spin a ball on the plane while it rolls and slides,

        pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
        traj = jr.roll(pair, jnp.zeros(5), jnp.array([0.3, -0.2, 0.5]),
                       jnp.array([0.1, 0.25]), t1=2.0)
    """
    if not isinstance(pair, ContactPair):
        raise TypeError(f"roll: `pair` must be a jr.ContactPair, got {type(pair)}.")
    p0 = pair.config(as_config(p0, pair.dim))
    dtype = p0.coords.dtype
    omega, v = _as_command(omega, "omega"), _as_command(v, "v")
    ts = _prepare(pair, omega, t1, ts, n_save, frame, "roll")
    options = _options(
        dtype,
        frame,
        solver,
        rtol,
        atol,
        dt0,
        stepsize_controller,
        max_steps,
        chart_margin,
        adjoint,
        progress_meter,
        "roll",
    )
    if not isinstance(ts, jax.core.Tracer):
        ts = np.asarray(ts, dtype=np.float64)
    t1 = t1 if isinstance(t1, jax.core.Tracer) else float(t1)
    options = options + (_ends(ts, t1),)
    traj = _roll_program(pair, p0, omega, v, ts, t1, options)
    return raise_if_failed(traj, traj.result, "roll: ", throw)


@stored_program
@eqx.filter_jit
def _roll_many_program(pair, p0s, omega, v, ts, t1, options, chunk):
    """`lax.map` over chunks of `vmap(roll)` (memory bounded by one chunk)."""
    arrays, static = eqx.partition((p0s, omega, v), eqx.is_array)

    def one(arrays):
        p, w, u = eqx.combine(arrays, static)
        # A (B, d) array of constants becomes one command per element here, in the
        # trace (built outside, a vmapped construction ran on every call).
        w, u = _as_command(w, "omega"), _as_command(u, "v")
        return _roll_program.__wrapped__(pair, p, w, u, ts, t1, options)

    return jax.lax.map(one, arrays, batch_size=chunk)


def _stack_commands(x, name: str, B: int):
    """A batch of commands: a list of commands (stacked), a (B, d) array of
    constants (returned as the array; `_roll_many_program` makes each row a
    command), or a command whose every array has leading axis B."""
    if x is None:
        return None
    if isinstance(x, (list, tuple)):
        cs = [_as_command(c, name) for c in x]
        if len(cs) != B:
            raise ValueError(
                f"roll_many: `{name}` lists {len(cs)} commands for {B} starts."
            )
        arrays = [eqx.filter(c, eqx.is_array) for c in cs]
        static = eqx.filter(cs[0], eqx.is_array, inverse=True)
        return eqx.combine(
            jax.tree_util.tree_map(lambda *a: jnp.stack(a), *arrays), static
        )
    if not callable(x):
        arr = as_float(x)
        if arr.ndim != 2 or arr.shape[0] != B:
            raise ValueError(
                f"roll_many: a constant `{name}` must have shape (B, d) = ({B}, d), got "
                f"{arr.shape}."
            )
        return arr
    sizes = {
        a.shape[0] if a.ndim else -1
        for a in jax.tree_util.tree_leaves(eqx.filter(x, eqx.is_array))
    }
    if sizes and sizes != {B}:
        raise ValueError(
            f"roll_many: every array of the batched `{name}` must have the leading "
            f"(batch) axis B = {B}, found sizes {sorted(sizes)}. Build a batch with "
            f"eqx.filter_vmap(jr.PiecewiseConstant)(ts, values) or pass a list."
        )
    if not sizes:
        raise ValueError(
            f"roll_many: `{name}` holds no arrays to batch over; use jr.roll, or "
            "jax.vmap(jr.roll) with throw=False, for one shared command."
        )
    return x


def roll_many(
    pair: ContactPair,
    p0: Any,
    omega: Any,
    v: Any = None,
    *,
    chunk_size: int = 256,
    t1: float = 1.0,
    ts: ArrayLikeOrSequence | None = None,
    n_save: int = 2,
    frame: Literal["contact", "body1", "body2"] = "contact",
    solver: diffrax.AbstractSolver | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    dt0: float | None = None,
    stepsize_controller: diffrax.AbstractStepSizeController | None = None,
    max_steps: int = 4096,
    chart_margin: float = 0.5,
    adjoint: diffrax.AbstractAdjoint | None = None,
    throw: bool = True,
) -> Trajectory:
    """A batch of commanded motions (`jr.roll` for each), one compiled program:
    `jax.lax.map` over chunks of `chunk_size` vmapped rolls.

    - `p0`: one start for all, or a batch (`Config` with coords (B, dim) and charts
      (B, 2), or an array (B, dim)).
    - `omega`, `v`: batched commands: a command whose every array has a leading
      axis B (e.g. `eqx.filter_vmap(jr.PiecewiseConstant)(ts, values)` with values
      (B, K, 3)), a list of B commands of one kind and shape, or a (B, 3) array of
      constants (`v`: (B, 2) or (B, 3), or None).
    - `n_save`: default 2 (start and end only); other options as for `jr.roll`.
    - `throw`: raise after the batch has run if any roll failed, naming the first
      failing index (`jr.JaxrollError`); with `throw=False` read `result` per
      element. One failing element never changes the others.

    **Returns:** a `jr.Trajectory` whose fields have a leading batch axis B.
    """
    if not isinstance(pair, ContactPair):
        raise TypeError(
            f"roll_many: `pair` must be a jr.ContactPair, got {type(pair)}."
        )
    if isinstance(p0, Config):
        coords, charts = p0.coords, p0.charts
    else:
        coords = as_float(p0)
        charts = np.zeros(coords.shape[:-1] + (2,), np.int32)
    d = pair.dim
    if coords.ndim == 2:
        B = coords.shape[0]
    else:
        B = None
        for x in (omega, v):
            if isinstance(x, (list, tuple)):
                B = len(x)
            elif x is not None and not callable(x) and np.ndim(x) == 2:
                B = np.shape(x)[0]
            elif x is not None and callable(x):
                leaves = jax.tree_util.tree_leaves(eqx.filter(x, eqx.is_array))
                if leaves and leaves[0].ndim:
                    B = leaves[0].shape[0]
            if B is not None:
                break
        if B is None:
            raise ValueError(
                "roll_many: cannot tell the batch size: give p0 as (B, dim)."
            )
        coords = jnp.broadcast_to(coords, (B,) + coords.shape)
        charts = jnp.broadcast_to(jnp.asarray(charts), (B, 2))
    if coords.shape != (B, d) or charts.shape != (B, 2):
        raise ValueError(
            f"roll_many: p0 must be one configuration ({d},) or a batch (B, {d}) with "
            f"charts (B, 2), got coords {coords.shape} and charts {charts.shape}."
        )
    dtype = coords.dtype
    ts = _prepare(pair, omega, t1, ts, n_save, frame, "roll_many")
    omega = _stack_commands(omega, "omega", B)
    v = _stack_commands(v, "v", B)
    options = _options(
        dtype,
        frame,
        solver,
        rtol,
        atol,
        dt0,
        stepsize_controller,
        max_steps,
        chart_margin,
        adjoint,
        None,
        "roll_many",
    )
    if not isinstance(ts, jax.core.Tracer):
        ts = np.asarray(ts, dtype=np.float64)
    chunk = int(max(1, min(chunk_size, B)))
    t1 = t1 if isinstance(t1, jax.core.Tracer) else float(t1)
    options = options + (_ends(ts, t1),)
    traj = _roll_many_program(
        pair,
        Config(coords, jnp.asarray(charts, jnp.int32)),
        omega,
        v,
        ts,
        t1,
        options,
        chunk,
    )
    return raise_if_failed(traj, traj.result, "roll_many: ", throw)


# ------------------------------------------------------------ the disk's lift


def _wrap(a):
    """`a` in (-pi, pi]."""
    return jnp.pi - jnp.mod(jnp.pi - a, 2 * jnp.pi)


@stored_program
@eqx.filter_jit
def disk_lift_program(pair, p0, curve, ts, rtol, atol, curve_tol, max_steps):
    """The lift of a plane curve `u2(t)` for `jr.Disk` on the plane (`jr.lift`'s
    route for the disk; Example 2.5): the disk rolls along the curve, its heading
    along the tangent, forwards if `p0`'s heading is within 90 degrees of the
    tangent at `t = 0`, else backwards, turning in place (a spin, the disk's
    steering input) to align at the start and at each corner.

    Closed form but for the arc length `s(t)` (diffrax, `s' = |u2'|`, the curve's
    `jump_ts` as step ends): `u1 = u1^0 +- s / r`, `psi = -arg(+-u2')` continued
    from `p0`'s heading (kept through pieces of zero speed). `omega` (N, 3) is
    `(0, -u1', psi')` (drive and steering rates of the smooth pieces)."""
    _check_user_curve(curve)
    dtype = p0.coords.dtype
    ts = jnp.asarray(ts, dtype)
    r = pair.obj1.radius.astype(dtype)
    finite = _all_finite((p0.coords, curve, pair))
    u1_0, x0, psi0 = p0.coords[0], p0.coords[1:3], p0.coords[3]

    def jet(t):
        x, dx = jax.jvp(curve, (t,), (jnp.ones_like(t),))
        _, ddx = jax.jvp(
            lambda t: jax.jvp(curve, (t,), (jnp.ones_like(t),))[1],
            (t,),
            (jnp.ones_like(t),),
        )
        return x, dx, ddx

    _, d0, _ = jet(jnp.zeros((), dtype))
    heading0 = jnp.stack([jnp.cos(psi0), -jnp.sin(psi0)])
    sigma = jnp.where(jnp.dot(heading0, d0) < 0, -1.0, 1.0).astype(dtype)
    mismatch = ~(
        safe_norm(curve(jnp.zeros((), dtype)) - x0) <= curve_tol * (1 + safe_norm(x0))
    )

    def speed(t, s, args):
        return safe_norm(jet(t)[1])

    controller = diffrax.PIDController(rtol=rtol, atol=atol)
    jumps = getattr(curve, "jump_ts", None)
    if jumps is not None:
        controller = diffrax.ClipStepSizeController(
            controller, jump_ts=jnp.asarray(jumps, dtype)
        )
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(speed),
        # the rows saved by the solver itself: no host callback (`_saving.py`)
        SaveTimes(diffrax.Dopri8() if dtype == jnp.float64 else diffrax.Tsit5(), ts),
        t0=0.0,
        t1=1.0,
        dt0=1.0 / 64,
        y0=jnp.zeros((), dtype),
        saveat=diffrax.SaveAt(t1=True, solver_state=True),
        stepsize_controller=controller,
        max_steps=max_steps,
        throw=False,
    )
    ts_all = jnp.concatenate([ts, jnp.ones((1,), dtype)])
    x, dx, ddx = jax.vmap(jet)(ts_all)
    v = safe_norm(dx)
    moving = v > 0
    raw = -jnp.arctan2(sigma * dx[:, 1], sigma * dx[:, 0])

    def unwrap(prev, row):
        raw_i, moving_i = row
        psi = jnp.where(moving_i, prev + _wrap(raw_i - prev), prev)
        return psi, psi

    _, psi = jax.lax.scan(unwrap, psi0, (raw, moving))
    s = rows_with_final(sol, jnp.zeros((), dtype))
    u1 = u1_0 + sigma * s / r
    states = jnp.concatenate([u1[:, None], x, psi[:, None]], axis=1)
    vv = jnp.where(moving, v, 1.0)
    dpsi = -(dx[:, 0] * ddx[:, 1] - dx[:, 1] * ddx[:, 0]) / vv**2
    omega = jnp.stack(
        [jnp.zeros_like(v), -sigma * v / r, jnp.where(moving, dpsi, 0.0)], axis=1
    )
    poses = jax.vmap(lambda c: pair.pose(Config(c), check=False))(states)

    res = RESULTS.promote(sol.result)
    res = RESULTS.where(res == RESULTS.max_steps_reached, RESULTS.max_steps, res)
    res = RESULTS.where(mismatch, RESULTS.curve_mismatch, res)
    res = RESULTS.where(~save_times_valid(ts, 1.0), RESULTS.save_times_invalid, res)
    res = RESULTS.where(~finite, RESULTS.nonfinite_input, res)
    nan = lambda a: jnp.where(finite, a, jnp.nan)
    charts = jnp.zeros((ts_all.shape[0], 2), jnp.int32)
    return Trajectory(
        ts=ts,
        states=nan(states[:-1]),
        charts=charts[:-1],
        poses=nan(poses[:-1]),
        omega=nan(omega[:-1]),
        length=nan(s[:-1]),
        final_state=nan(states[-1]),
        final_charts=charts[-1],
        final_length=nan(s[-1]),
        result=res,
        num_steps=sol.stats["num_steps"],
    )
