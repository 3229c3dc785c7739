"""Lifts of contact curves (the paper's Proposition 4.1 and Corollary 4.1).

A curve on one body's surface determines the rolling motion uniquely (docs/math.md section
5). With the curve on body `c` (its chart coordinates `u_c(t)` given) and the other
body `o`:

    u_o' = M_o^-1 R_psi M_c u_c',    psi' = T_c M_c u_c' + T_o R_psi M_c u_c'

(`R_psi` is symmetric with `R_psi^2 = I`, so the same formula serves both ways round).
This is integrated with diffrax. The ODE state is `(u_o, psi, s)` (`s` the rolled
length) together with the chart index of each body, carried as floats with zero
derivative; diffrax sees it as a tuple of six scalars (`_pack`), the layout that a
vmapped Runge-Kutta step handles fastest. After every accepted step a thin solver
wrapper (`_ChartSwitching`) checks both contact points; one that is within `chart_margin` of the edge of its
chart is moved to the atlas chart where it is farthest from the edge (transition map
for `q`, `psi` re-expressed by the angle between the two Gaussian frames), and an FSAL
solver re-evaluates its first stage. This happens per batch element, under `jit` and
`vmap`, so results do not depend on the charts used.
"""

from typing import Any, Literal

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array

from ._contact import Config, ContactPair, as_config
from ._curves import AbstractCurve, _check_user_curve, as_curve, step_controller
from ._custom_types import (
    ArrayLikeOrSequence,
    BatchConfigCoords,
    ChartIndex,
    ConfigCoords,
    ScalarLike,
)
from ._geometry import singular_tolerance
from ._misc import as_float, inv2, j2, mm, q_psi, rot_psi, safe_norm
from ._progress import as_meter, is_silent
from ._results import RESULTS, raise_if_failed
from ._rotation_lift import rotation_program, use_rotation_route
from ._saving import (
    SaveTimes,
    WrappedSolver,
    loop_kind,
    rows_with_final,
    save_times_valid,
)
from ._stored import stored_program
from ._surface import AbstractSurface
from ._types import Trajectory

__all__ = ["Trajectory", "lift", "lift_many", "rechart"]


# ------------------------------------------------------------ charts and frames


def _frame_angle(surface, q_old, c_old, q_new, c_new) -> Array:
    """Angle of the old chart's `x` axis in the new chart's Gaussian frame at the same
    point; `psi` changes by minus this angle when that body changes chart."""
    x_old = surface.frame(q_old, c_old).frame[:, 0]
    F = surface.frame(q_new, c_new).frame
    return jnp.arctan2(jnp.dot(x_old, F[:, 1]), jnp.dot(x_old, F[:, 0]))


def _point_status(surface: AbstractSurface, q: Array, chart) -> Array:
    """0 ok, 2 outside the chart's domain, 3 singular chart (as `pair.status`)."""
    scale = surface.frame(q, chart).normal_scale
    singular = ~(scale > singular_tolerance(q.dtype))
    inside = surface.edge_distance(q, chart) > 0
    return jnp.where(~inside, 2, jnp.where(singular, 3, 0)).astype(jnp.int32)


def rechart(pair: ContactPair, p, charts: ArrayLikeOrSequence) -> Config:
    """The configuration `p` expressed in the charts `charts = (chart1, chart2)`:
    transition maps for both contact points and `psi` re-expressed in the new frames
    (by the principal angle between the old and new `x` axes, so `psi` stays
    continuous). The same physical configuration: `pair.pose` is unchanged."""
    p = pair.config(p)
    charts = pair.config(Config(p.coords, charts)).charts
    psi = p.psi
    qs = []
    for i, (surf, q, c) in enumerate(
        ((pair.obj1, p.u1, p.chart1), (pair.obj2, p.u2, p.chart2))
    ):
        if surf.num_charts == 1:
            qs.append(q)
            continue
        qn = surf.transition(q, c, charts[i])
        qn = jnp.where(c == charts[i], q, qn)
        delta = jnp.where(c == charts[i], 0.0, _frame_angle(surf, q, c, qn, charts[i]))
        psi = psi - delta
        qs.append(qn)
    return Config(jnp.concatenate([qs[0], qs[1], psi[None]]), charts)


# ----------------------------------------------------------------- the problem


def _mv(a: Array, x: Array) -> Array:
    """`a @ x` for a (2, 2) matrix and a (2,) vector, unrolled (`jaxroll._misc.mm`)."""
    return mm(a, x[:, None])[:, 0]


def _bounded(surface: AbstractSurface) -> bool:
    """Whether some chart of the atlas has a finite domain bound (static)."""
    for i in range(surface.num_charts):
        lo, hi = surface.domain(i)
        if any(np.isfinite(lo)) or any(np.isfinite(hi)) or surface.num_charts > 1:
            return True
    return False


class _Problem(eqx.Module):
    """Everything the vector field needs; passed to diffrax as `args`."""

    pair: ContactPair
    curve: AbstractCurve
    c0: ChartIndex  # the chart the curve is given in
    cb: int = eqx.field(static=True)  # body the curve lies on (0: obj1, 1: obj2)
    margin: float = eqx.field(static=True)

    @property
    def ob(self) -> int:
        return 1 - self.cb

    @property
    def surf_c(self) -> AbstractSurface:
        return (self.pair.obj1, self.pair.obj2)[self.cb]

    @property
    def surf_o(self) -> AbstractSurface:
        return (self.pair.obj1, self.pair.obj2)[self.ob]

    def split(self, y):
        z, cf = y[:4], y[4:]
        d = jnp.round(cf).astype(jnp.int32)
        return z[:2], z[2], z[3], d[self.ob], d[self.cb]

    def curve_coords(self, t, d_c):
        """The curve's point in chart `d_c` of its surface (the curve is given in chart
        `c0`; other charts through its point in R^3)."""
        q0 = self.curve(t)
        surf = self.surf_c
        if surf.num_charts == 1:
            return q0

        def other(q0):
            qd = surf.inverse(self.curve.point(surf, self.c0, t), d_c)
            return jnp.where(d_c == self.c0, q0, qd)

        return jax.lax.cond(eqxi.unvmap_any(d_c != self.c0), other, lambda q: q, q0)

    def curve_velocity(self, t, d_c):
        return jax.jvp(lambda t: self.curve_coords(t, d_c), (t,), (jnp.ones_like(t),))

    def rates(self, t, y):
        """`(u_o', psi', s', w)` with `w = M_c u_c'` (frame components of the contact
        velocity on the curve's body)."""
        q_o, psi, _, d_o, d_c = self.split(y)
        q_c, dq_c = self.curve_velocity(t, d_c)
        g_c = self.surf_c.forms(q_c, d_c)
        g_o = self.surf_o.forms(q_o, d_o)
        Mc, Tc, Mo, To = g_c.metric, g_c.torsion, g_o.metric, g_o.torsion
        # 2x2 products unrolled (`_mv`): under `vmap` a batched `dot` of 2x2 blocks is
        # a kernel of its own, and this runs once per Runge-Kutta stage.
        w = _mv(Mc, dq_c)
        Rw = _mv(rot_psi(psi), w)
        dq_o = _mv(inv2(Mo), Rw)
        dpsi = Tc[0] * w[0] + Tc[1] * w[1] + To[0] * Rw[0] + To[1] * Rw[1]
        return dq_o, dpsi, safe_norm(w), w

    def vector_field(self, t, y, args):
        dq_o, dpsi, ds, _ = self.rates(t, _unpack(y))
        zero = jnp.zeros_like(ds)
        return (dq_o[0], dq_o[1], dpsi, ds, zero, zero)

    @property
    def can_switch(self) -> bool:
        return self.surf_o.num_charts > 1 or self.surf_c.num_charts > 1

    def edges(self, t, y):
        """Edge distances of both contact points in their current charts (`inf` on a
        surface whose single chart is unbounded, e.g. the plane)."""
        q_o, _, _, d_o, d_c = self.split(y)
        inf = jnp.full((), jnp.inf, q_o.dtype)
        e_o = self.surf_o.edge_distance(q_o, d_o) if _bounded(self.surf_o) else inf
        if _bounded(self.surf_c):
            e_c = self.surf_c.edge_distance(self.curve_coords(t, d_c), d_c)
        else:
            e_c = inf
        return e_o, e_c

    def switch(self, t, y, edges=None):
        """Move contact points near the edge of their chart to a better chart.
        Returns `(y, switched, outside)`."""
        z, cf = y[:4], y[4:]
        q_o, psi, s, d_o, d_c = self.split(y)
        e_o, e_c = self.edges(t, y) if edges is None else edges
        need_o = (e_o < self.margin) if self.surf_o.num_charts > 1 else False
        need_c = (e_c < self.margin) if self.surf_c.num_charts > 1 else False
        need = jnp.asarray(need_o | need_c)

        def better(surf, q, d, e, need):
            """`(q, chart, edge, frame angle, moved)` after moving the point to the
            chart of `surf` farthest from its edge, when it needs and gains it."""
            best, qb = surf.best_chart(q, d)
            eb = surf.edge_distance(qb, best)
            ok = need & (best != d) & (eb > e)
            delta = jnp.where(ok, _frame_angle(surf, q, d, qb, best), 0.0)
            pick = lambda new, old: jnp.where(ok, new, old)
            return pick(qb, q), pick(best, d), pick(eb, e), delta, ok

        def do(z, cf):
            dpsi = jnp.zeros_like(psi)
            qo_n, do_n, dc_n, eo_n, ec_n = q_o, d_o, d_c, e_o, e_c
            sw = jnp.zeros((), bool)
            if self.surf_o.num_charts > 1:
                qo_n, do_n, eo_n, delta, ok = better(self.surf_o, q_o, d_o, e_o, need_o)
                dpsi, sw = dpsi + delta, sw | ok
            if self.surf_c.num_charts > 1:
                q_c = self.curve_coords(t, d_c)
                _, dc_n, ec_n, delta, ok = better(self.surf_c, q_c, d_c, e_c, need_c)
                dpsi, sw = dpsi + delta, sw | ok
            z = jnp.concatenate([qo_n, (psi - dpsi)[None], s[None]])
            d = [None, None]
            d[self.ob], d[self.cb] = do_n, dc_n
            cf = jnp.stack(d).astype(cf.dtype)
            return z, cf, sw, eo_n, ec_n

        def skip(z, cf):
            return z, cf, jnp.zeros((), bool), e_o, e_c

        if self.can_switch:
            z, cf, switched, e_o, e_c = jax.lax.cond(
                eqxi.unvmap_any(need), do, skip, z, cf
            )
        else:
            switched = jnp.zeros((), bool)
        outside = (e_o < 0) | (e_c < 0)
        return jnp.concatenate([z, cf]), switched, outside

    def state5(self, t, y):
        """`(u1, v1, u2, v2, psi)`, the chart indices (int32) and the rolled length."""
        q_o, psi, s, d_o, d_c = self.split(y)
        q_c = self.curve_coords(t, d_c)
        q = [None, None]
        q[self.ob], q[self.cb] = q_o, q_c
        return (
            jnp.concatenate([q[0], q[1], psi[None]]),
            jnp.round(y[4:]).astype(jnp.int32),
            s,
        )

    def outputs(self, t, y):
        """One saved row: the state in charts away from their edges, the pose (as
        `pair.pose`) and the rolling inputs (docs/math.md section 5)."""
        finite = jnp.all(jnp.isfinite(y))
        # Accepted steps end inside the domain of their chart (`_ChartSwitching`), so
        # a saved row interpolated within a step is in its chart's domain too.
        y = jnp.where(finite, y, 0.0)
        state, charts, s = self.state5(t, y)
        p = Config(state, charts)
        f1 = self.pair.obj1.frame(p.u1, p.chart1)
        f2 = self.pair.obj2.frame(p.u2, p.chart2)
        R12 = f2.frame @ q_psi(p.psi).T @ f1.frame.T
        o12 = f2.point - R12 @ f1.point
        pose = jnp.concatenate(
            [
                jnp.concatenate([R12, o12[:, None]], axis=1),
                jnp.zeros((1, 4), R12.dtype).at[0, 3].set(1.0),
            ]
        )
        _, _, _, w = self.rates(t, y)
        R = rot_psi(p.psi)
        m1du1 = w if self.cb == 0 else R @ w
        K1 = self.pair.obj1.forms(p.u1, p.chart1).curvature
        K2 = self.pair.obj2.forms(p.u2, p.chart2).curvature
        krel = K1 + R @ K2 @ R
        omega = -j2(krel.dtype) @ (krel @ m1du1)
        bad = lambda x: jnp.where(finite, x, jnp.inf)
        return bad(state), charts, bad(pose), bad(omega), bad(s)


class _ChartSwitching(WrappedSolver):
    """Wraps a diffrax solver: after each step, moves contact points near a chart edge
    to a better chart (`_Problem.switch`) and resets the wrapped solver's state for
    those batch elements (an FSAL solver then re-evaluates its first stage). A point
    that leaves every chart ends the solve (`diffrax.RESULTS.breakdown`, reported as
    `jr.RESULTS.outside_domain`). Dense output within a step stays in the step's
    starting charts, consistently with the chart indices it carries."""

    solver: diffrax.AbstractSolver

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        y1, y_error, dense_info, solver_state, result = self.solver.step(
            terms, t0, t1, y0, args, solver_state, made_jump
        )
        problem: _Problem = args
        y1 = _unpack(y1)
        # A step must end inside the domain of the chart it was taken in: near a
        # chart's singular edge (a pole) the error estimate of a large step is not to
        # be trusted. Rejecting it makes the controller shorten the step; the next
        # accepted step end then switches chart.
        edges = problem.edges(t1, y1)
        unsafe = jnp.zeros((), bool)
        if problem.surf_o.num_charts > 1:
            unsafe = unsafe | ~(edges[0] >= 0)
        if problem.surf_c.num_charts > 1:
            unsafe = unsafe | ~(edges[1] >= 0)
        y_error = jax.tree_util.tree_map(
            lambda e: jnp.where(unsafe, jnp.inf, e), y_error
        )
        y1, switched, outside = problem.switch(t1, y1, edges)
        y1 = _pack(y1)
        if problem.can_switch:
            fresh = self.solver.init(terms, t1, t1, y1, args)
            solver_state = jax.tree_util.tree_map(
                lambda a, b: jnp.where(switched, a, b), fresh, solver_state
            )
        result = diffrax.RESULTS.where(outside, diffrax.RESULTS.breakdown, result)
        return y1, y_error, dense_info, solver_state, result


def _pack(y) -> tuple:
    """The ODE state as diffrax sees it: a tuple of six scalars `(u_o, v_o, psi, s,
    chart_o, chart_c)` rather than one (6,) array. Under `vmap` each leaf's stage
    buffer is then (batch, stages), which a Runge-Kutta step combines without the
    transposing copy that a (batch, stages, 6) buffer needs (half the cost of a
    vmapped Dopri8 step on small states: `bench/bench_lift_floor.py`). Any length:
    `jr.roll`'s state, through the same chart-switching solver, has 9 (8 for the
    disk)."""
    return tuple(y[i] for i in range(y.shape[0]))


def _unpack(y) -> Array:
    """Inverse of `_pack`: the (6,) state `(u_o, psi, s, charts)` of `_Problem`."""
    return jnp.stack(y)


def _state_norm(y) -> Array:
    # The chart indices carry no error; control the error of (u_o, psi, s) only.
    return optx.rms_norm(y[:4])


# ------------------------------------------------------------------------ lift


def _check_options(
    rtol, atol, curve_tol, chart_margin, max_steps, prefix: str = "lift"
) -> None:
    """Trace-time checks of the numeric options given as Python numbers (None and
    traced values are skipped)."""
    for name, value in (
        ("rtol", rtol),
        ("atol", atol),
        ("curve_tol", curve_tol),
        ("chart_margin", chart_margin),
    ):
        if value is None or isinstance(value, jax.core.Tracer) or np.ndim(value) != 0:
            continue
        if not (np.isfinite(float(value)) and float(value) >= 0):
            raise ValueError(
                f"{prefix}: `{name}` must be finite and >= 0, got {value!r}."
            )
    if max_steps is not None and not (
        isinstance(max_steps, (int, np.integer))
        and not isinstance(max_steps, bool)
        and max_steps >= 1
    ):
        raise ValueError(
            f"lift: `max_steps` must be a positive int (or None), got {max_steps!r}."
        )


def _default_tols(dtype) -> tuple[float, float]:
    return (1e-9, 1e-9) if dtype == jnp.float64 else (1e-5, 1e-5)


def _tolerances(rtol, atol, curve_tol, dtype) -> tuple:
    """`(rtol, atol, curve_tol)` with the defaults of `dtype` for those that are None:
    1e-9, 1e-9, 1e-8 in float64; 1e-5, 1e-5, 1e-4 in float32."""
    rtol_d, atol_d = _default_tols(dtype)
    curve_d = 1e-8 if dtype == jnp.float64 else 1e-4
    return (
        rtol_d if rtol is None else rtol,
        atol_d if atol is None else atol,
        curve_d if curve_tol is None else curve_tol,
    )


def _save_times(ts, who: str) -> tuple[np.ndarray, tuple[int, ...] | None]:
    """Concrete save times checked (1-d, non-empty, increasing, in [0, 1]) as a
    float64 array, and `ends`: for save times at the ends only, which rows are
    `t = 1` (then nothing is interpolated: much cheaper in a vmapped solve, where
    the saving loop would run on most steps of the batch), else None."""
    ts = np.asarray(ts, dtype=np.float64)
    if ts.ndim != 1 or ts.shape[0] < 1:
        raise ValueError(f"{who}: `ts` must be a non-empty 1-d array, got {ts.shape}.")
    if not np.all((ts >= 0) & (ts <= 1)) or np.any(np.diff(ts) < 0):
        raise ValueError(
            f"{who}: `ts` must be increasing and lie in [0, 1] (no NaN), got "
            f"{ts.tolist()}."
        )
    if np.all((ts == 0.0) | (ts == 1.0)):
        return ts, tuple(int(x) for x in (ts == 1.0))
    return ts, None


def _all_finite(tree) -> Array:
    leaves = [x for x in jax.tree_util.tree_leaves(tree) if eqx.is_inexact_array(x)]
    if not leaves:
        return jnp.asarray(True)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def lift(
    pair: ContactPair,
    p0: Config | ConfigCoords,
    curve: Any,
    on: Literal["obj1", "obj2"] = "obj2",
    *,
    solver: diffrax.AbstractSolver | None = None,
    rtol: float | ScalarLike | None = None,
    atol: float | ScalarLike | None = None,
    dt0: float | None = None,
    stepsize_controller: diffrax.AbstractStepSizeController | None = None,
    max_steps: int = 4096,
    ts: ArrayLikeOrSequence | None = None,
    n_save: int = 101,
    chart_margin: float = 0.5,
    adjoint: diffrax.AbstractAdjoint | None = None,
    curve_tol: float | ScalarLike | None = None,
    progress_meter: diffrax.AbstractProgressMeter | None = None,
    throw: bool = True,
    route: Literal["auto", "chart", "rotation"] = "auto",
) -> Trajectory:
    """Roll `pair.obj1` on `pair.obj2` so that the contact point follows `curve`
    (Proposition 4.1 / Corollary 4.1; docs/math.md section 5), no slip and no spin.

    **Arguments:**

    - `pair`: a `jr.ContactPair` of two surfaces, or `jr.Disk` on the plane (a
      curve on the plane, `on="obj2"`, p0 of shape (4,): the disk heads along the
      tangent and turns in place at the start and at corners; see
      `jaxroll._roll.disk_lift_program`).
    - `p0`: the start configuration, a `jr.Config` or a length-5 array (charts (0, 0)).
    - `curve`: a `jr.curves` curve, or any jit-able callable `t -> q(t)` on `[0, 1]`
      (shape (2,)). It is given in **the chart coordinates of the body it lies on, in
      the chart that `p0` uses for that body** (for `jr.Plane`, plain plane
      coordinates), and must start at `p0`'s contact point on that body (else
      `RESULTS.curve_mismatch`). The lift may re-express it in another chart of that
      surface (through its point in R^3) when it nears the chart's edge, so the curve
      only has to be smooth in its own chart; a `jr.curves.Geodesic` on a sphere may
      even pass through a pole of its chart.
    - `on`: `"obj2"` (default: the curve is the contact point's path on obj2, e.g. a
      plane path) or `"obj1"`.
    - `solver`: any diffrax ODE solver (default `diffrax.Dopri8()` in float64, the
      most efficient at tight tolerances, `diffrax.Tsit5()` in float32).
    - `rtol`, `atol`: tolerances of the default `diffrax.PIDController` (default 1e-9
      in float64, 1e-5 in float32); numbers or scalar arrays, values of the compiled
      program (a new value retraces nothing).
    - `dt0`: initial step (default 1/64 for adaptive controllers, which adapt it at
      once); required for fixed steps.
    - `stepsize_controller`: overrides the default PID controller (e.g.
      `diffrax.ConstantStepSize()` with `dt0`). The curve's `jump_ts` are added with
      `diffrax.ClipStepSizeController` for adaptive controllers.
    - `max_steps`: solver step budget (`RESULTS.max_steps` when exhausted).
    - `ts`: save times in `[0, 1]` (1-d, increasing); else `n_save` equally spaced.
      Interior save times are interpolated from the solver's dense output; when all
      save times are 0 or 1 (e.g. `n_save=2`) nothing is interpolated, which is
      markedly faster for large batches.
    - `chart_margin`: a contact point closer than this (in chart coordinates) to the
      edge of its chart moves to the best chart of its atlas (when there is a better
      one). The default 0.5 keeps sphere points at least 0.5 rad from a pole of their
      chart (every point of the sphere is at least pi/4 inside one of its charts).
    - `adjoint`: diffrax adjoint for autodiff (default
      `diffrax.RecursiveCheckpointAdjoint()`, reverse mode; pass
      `diffrax.ForwardMode()` for `jax.jvp`/`jax.jacfwd`, cheaper when a curve has
      few parameters).
    - `curve_tol`: tolerance of the start check (default 1e-8 float64, 1e-4 float32,
      relative to the size of the contact point in R^3).
    - `progress_meter`: a diffrax progress meter for the solve (default
      `diffrax.NoProgressMeter()`; under `vmap` it follows the slowest element).
    - `throw`: raise on failure (default). With `throw=False` the `result` field holds
      the code, per batch element under `vmap`; other elements are unaffected.
    - `route`: `"auto"` (default) lifts a sphere rolling on a plane or on a sphere
      (the surfaces' `sphere_radius` / `flat` capabilities) on SO(3), with the
      default adaptive step control: a `jr.curves.Polyline` on a flat obj2 in closed
      form (products of rotations), any other curve by integrating the orientation
      quaternion with diffrax (`solver`, `rtol`, `atol`, ... as above; no chart
      coordinates, so no poles and no chart switches), the same `Trajectory` with
      charts chosen by the `chart_margin` rule and `psi` continued along the saved
      rows and a fixed grid of intermediate ones. A smooth curve saved at its end
      points only (`n_save` 1 or 2, as `jr.holonomy` does) stays on the chart ODE
      under `"auto"`: the rotation route would know its final `psi` only modulo
      2 pi (`"rotation"` forces it, giving the value closest to `p0`'s);
      `"chart"` forces the general chart ODE; `"rotation"` forces the SO(3) route
      (ValueError naming why when the pair has none). `jaxroll._rotation_lift`.

    **Returns:** a `jr.Trajectory`.

    **Example:** the plane square of Lemma 4.1,

        pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
        h = jnp.pi / 2
        sq = jr.curves.Polyline(jnp.array([[0, 0], [h, 0], [h, h], [0, h], [0, 0.]]))
        traj = jr.lift(pair, jnp.zeros(5), sq)
    """
    if not isinstance(pair, ContactPair):
        raise TypeError(
            f"lift: `pair` must be a jr.ContactPair, got {type(pair).__name__}."
        )
    if on not in ("obj1", "obj2"):
        raise ValueError(f'lift: `on` must be "obj1" or "obj2", got {on!r}.')
    if pair.is_disk and on != "obj2":
        raise ValueError(
            "lift: jr.Disk pairs have no surface chart for obj1; a disk's lift follows "
            'a curve on the plane (on="obj2"), or command it with jr.roll.'
        )
    p0 = as_config(p0, pair.dim)
    # The curve's output shape is checked when the program is traced (`_lift_program`),
    # not here: tracing it on every call would cost more than the compiled lift.
    curve = as_curve(curve, check=False)
    dtype = p0.coords.dtype
    if ts is None:
        if not (isinstance(n_save, (int, np.integer)) and n_save >= 1):
            raise ValueError(f"lift: `n_save` must be a positive int, got {n_save!r}.")
        ts = np.linspace(0.0, 1.0, int(n_save))
    if isinstance(ts, jax.core.Tracer):
        ends = None
        if ts.ndim != 1:
            raise ValueError(f"lift: `ts` must be a 1-d array, got shape {ts.shape}.")
    else:
        ts, ends = _save_times(ts, "lift")
        ts = ts.astype(dtype)
    rtol, atol, curve_tol = _tolerances(rtol, atol, curve_tol, dtype)
    _check_options(rtol, atol, curve_tol, chart_margin, max_steps)
    progress_meter = as_meter(progress_meter, "lift")

    # Dispatch point: a pair with an exact route (e.g. a rotation formulation) is
    # sent to it here, before the general program; its program must return the same
    # `Trajectory`, and `raise_if_failed` below applies to it as well.
    if pair.is_disk:
        from ._roll import disk_lift_program

        tols = (_as_option(x, dtype) for x in (rtol, atol, curve_tol))
        traj = disk_lift_program(pair, p0, curve, ts, *tols, max_steps)
        return raise_if_failed(traj, traj.result, "lift: ", throw)
    cb = 0 if on == "obj1" else 1
    if use_rotation_route(pair, route, stepsize_controller, curve, cb, ends):
        program = rotation_program
    else:
        program = _lift_program
    traj = program(
        pair,
        p0,
        curve,
        ts,
        _as_option(rtol, dtype),
        _as_option(atol, dtype),
        _as_option(curve_tol, dtype),
        solver,
        stepsize_controller,
        adjoint,
        progress_meter,
        cb=0 if on == "obj1" else 1,
        margin=float(chart_margin),
        dt0=dt0,
        max_steps=max_steps,
        ends=ends,
    )
    return raise_if_failed(traj, traj.result, "lift: ", throw)


def _as_option(x, dtype):
    """A numeric option as an array, so that a new value does not retrace the program
    (a traced value passes through)."""
    if isinstance(x, jax.core.Tracer) or eqx.is_array(x):
        return x
    return np.asarray(x, dtype)


@stored_program
@eqx.filter_jit
def _lift_program(
    pair: ContactPair,
    p0: Config,
    curve: AbstractCurve,
    ts: Array,
    rtol,
    atol,
    curve_tol,
    solver,
    stepsize_controller,
    adjoint,
    progress_meter,
    *,
    cb: int,
    margin: float,
    dt0,
    max_steps,
    ends: tuple[int, ...] | None,
) -> Trajectory:
    """The whole general lift as one compiled program: start checks, the diffrax
    solve, the saved rows and the result code (no host callback: `lift` raises
    after it returns). `ends` (static) are the rows of `t = 1` when every save time
    is 0 or 1 (then nothing is interpolated), else None."""
    _check_user_curve(curve)
    dtype = p0.coords.dtype
    ts = jnp.asarray(ts, dtype)

    # Non-finite inputs: integrate a harmless stand-in (all inexact inputs set to 1),
    # report `nonfinite_input`, and return NaN.
    finite = _all_finite((p0.coords, curve, pair))
    stand_in = lambda tree: jax.tree_util.tree_map(
        lambda x: (
            jnp.where(finite, x, jnp.ones_like(x)) if eqx.is_inexact_array(x) else x
        ),
        tree,
    )
    p0 = Config(stand_in(p0.coords), p0.charts)
    curve, pair = stand_in(curve), stand_in(pair)

    problem = _Problem(pair, curve, p0.charts[cb], cb, margin)
    t0 = jnp.zeros((), dtype)
    t1 = jnp.ones((), dtype)

    # The curve must start at p0's contact point on its body.
    surf_c = problem.surf_c
    x_curve = curve.point(surf_c, problem.c0, t0)
    x_p0 = surf_c.embed((p0.u1, p0.u2)[cb], problem.c0)
    mismatch = ~(safe_norm(x_curve - x_p0) <= curve_tol * (1.0 + safe_norm(x_p0)))

    y0, outside0 = _start_state(problem, p0)
    state0, charts0, _ = problem.state5(t0, y0)
    p_start = Config(state0, charts0)
    start_status = jnp.maximum(
        _point_status(pair.obj1, p_start.u1, p_start.chart1),
        _point_status(pair.obj2, p_start.u2, p_start.chart2),
    )

    wrapped, controller, adaptive = _chart_solver(
        curve, dtype, solver, stepsize_controller, adjoint, rtol, atol
    )
    own_saves = ends is None and loop_kind(adjoint) is not None
    if ends is not None:
        saveat = diffrax.SaveAt(t0=True, t1=True)
    elif own_saves:
        # Interior rows saved by the solver itself, not by `SaveAt(ts=...)`, whose
        # checks of `ts` would be host callbacks in this program (`_saving.py`).
        wrapped = SaveTimes(wrapped, ts, kind=loop_kind(adjoint))
        saveat = diffrax.SaveAt(t1=True, solver_state=True)
    else:
        saveat = diffrax.SaveAt(ts=ts, t1=True)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(problem.vector_field),
        wrapped,
        # Python numbers (static): diffrax's check of `(t1 - t0) * dt0 >= 0` is then
        # decided at trace time instead of becoming a host callback in the program.
        t0=0.0,
        t1=1.0,
        dt0=dt0 if dt0 is not None or not adaptive else 1.0 / 64,
        y0=_pack(y0),
        args=problem,
        saveat=saveat,
        stepsize_controller=controller,
        max_steps=max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        progress_meter=progress_meter,
        throw=False,
    )
    ys = rows_with_final(sol, _pack(y0)) if own_saves else sol.ys
    ys = jnp.stack(ys, axis=-1)
    if ends is not None:
        rows = np.asarray(list(ends) + [1], np.int64)
        ys = ys[rows]
    ts_all = jnp.concatenate([ts, t1[None]])
    states, charts, poses, omega, length = jax.vmap(problem.outputs)(ts_all, ys)
    fstate, fcharts, flength = states[-1], charts[-1], length[-1]
    states, charts, poses, omega, length = (
        x[:-1] for x in (states, charts, poses, omega, length)
    )

    # Result codes: each `where` overrides those above it. diffrax's codes are
    # promoted and keep their meaning, except the two with a jaxroll reading (see
    # `jr.RESULTS`): the step budget, and `breakdown`, by which `_ChartSwitching`
    # says "left every chart".
    res = RESULTS.promote(sol.result)
    res = RESULTS.where(res == RESULTS.max_steps_reached, RESULTS.max_steps, res)
    res = RESULTS.where(res == RESULTS.breakdown, RESULTS.outside_domain, res)
    nonfinite_out = ~(
        jnp.all(jnp.isfinite(states))
        & jnp.all(jnp.isfinite(poses))
        & jnp.all(jnp.isfinite(omega))
        & jnp.all(jnp.isfinite(fstate))
    )
    res = RESULTS.where(
        (res == RESULTS.successful) & nonfinite_out, RESULTS.chart_singular, res
    )
    res = RESULTS.where(start_status == 3, RESULTS.chart_singular, res)
    # p0 itself must lie in its charts: the chart formula continued outside its
    # domain can flip the frame, and re-expressing psi from there would be wrong.
    outside_p0 = (pair.obj1.edge_distance(p0.u1, p0.chart1) < 0) | (
        pair.obj2.edge_distance(p0.u2, p0.chart2) < 0
    )
    res = RESULTS.where(
        (start_status == 2) | outside0 | outside_p0, RESULTS.outside_domain, res
    )
    res = RESULTS.where(mismatch, RESULTS.curve_mismatch, res)
    res = RESULTS.where(~save_times_valid(ts, 1.0), RESULTS.save_times_invalid, res)
    res = RESULTS.where(~finite, RESULTS.nonfinite_input, res)

    nan = lambda x: jnp.where(finite, x, jnp.nan)
    return Trajectory(
        ts=ts,
        states=nan(states),
        charts=charts,
        poses=nan(poses),
        omega=nan(omega),
        length=nan(length),
        final_state=nan(fstate),
        final_charts=fcharts,
        final_length=nan(flength),
        result=res,
        num_steps=sol.stats["num_steps"],
    )


def _start_state(problem: "_Problem", p0: Config) -> tuple[Array, Array]:
    """The ODE state at t = 0 (the other body's point, psi, rolled length 0, both
    charts) after the chart rule's first move, and whether the start left every
    chart."""
    dtype = p0.coords.dtype
    z0 = jnp.concatenate(
        [(p0.u1, p0.u2)[problem.ob], p0.psi[None], jnp.zeros((1,), dtype)]
    )
    y0 = jnp.concatenate([z0, p0.charts.astype(dtype)])
    y0, _, outside0 = problem.switch(jnp.zeros((), dtype), y0)
    return y0, outside0


def _chart_solver(curve, dtype, solver, stepsize_controller, adjoint, rtol, atol):
    """`(solver, controller, adaptive)` of the chart ODE: `solver` (default `Dopri8`
    in float64, `Tsit5` in float32) inside `_ChartSwitching`, and the step-size
    controller (default `PIDController(rtol, atol)`) with the curve's `jump_ts` as
    clipped steps."""
    if solver is None:
        inner = diffrax.Dopri8() if dtype == jnp.float64 else diffrax.Tsit5()
    else:
        inner = solver
    if isinstance(inner, _ChartSwitching):
        inner = inner.solver
    if (
        isinstance(adjoint, diffrax.ForwardMode)
        and isinstance(inner, diffrax.AbstractRungeKutta)
        and inner.scan_kind is None
    ):
        # What `diffrax.ForwardMode` does itself for a bare Runge-Kutta solver (its
        # stages must be a plain `lax` scan to be forward-differentiable); it cannot
        # see through the chart-switching wrapper.
        inner = eqx.tree_at(
            lambda s: s.scan_kind, inner, "lax", is_leaf=lambda x: x is None
        )
    controller, adaptive = step_controller(
        curve, dtype, stepsize_controller, rtol, atol, _state_norm
    )
    return _ChartSwitching(inner), controller, adaptive


def chart_end_config(
    pair: ContactPair,
    p0: Config,
    curve: AbstractCurve,
    *,
    rtol,
    atol,
    max_steps: int,
    adjoint: diffrax.AbstractAdjoint | None = None,
    on: str = "obj2",
    margin: float = 0.5,
) -> tuple[Config, Array]:
    """The end of the general lift (the chart ODE with chart switching) as a
    `Config`, and whether the solve succeeded: the same diffrax solve as `jr.lift`
    with `n_save=2` and nothing else (no rows, poses, omega or start checks). For
    residuals that read the end alone (the planners' refinement: their polylines
    start at p0's contact point by construction); tested against `jr.lift`'s
    `final`. `margin`: `jr.lift`'s `chart_margin`."""
    cb = 0 if on == "obj1" else 1
    dtype = p0.coords.dtype
    problem = _Problem(pair, curve, p0.charts[cb], cb, margin)
    y0, outside0 = _start_state(problem, p0)
    wrapped, controller, _ = _chart_solver(
        curve, dtype, None, None, adjoint, rtol, atol
    )
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(problem.vector_field),
        wrapped,
        t0=0.0,
        t1=1.0,
        dt0=1.0 / 64,
        y0=_pack(y0),
        args=problem,
        saveat=diffrax.SaveAt(t1=True),
        stepsize_controller=controller,
        max_steps=max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        throw=False,
    )
    y1 = jnp.stack([y[-1] for y in sol.ys])
    state, charts, _ = problem.state5(jnp.ones((), dtype), y1)
    ok = (sol.result == diffrax.RESULTS.successful) & ~outside0
    ok = ok & jnp.all(jnp.isfinite(state))
    return Config(state, charts), ok


# ------------------------------------------------------------------- batches


def _batch_size(tree) -> int:
    sizes = {
        x.shape[0]
        for x in jax.tree_util.tree_leaves(tree)
        if eqx.is_array(x) and x.ndim > 0
    }
    if len(sizes) != 1:
        raise ValueError(
            "lift_many: every array of the batched curves must have the same leading "
            f"(batch) axis, found sizes {sorted(sizes)}. Build a batch with "
            "eqx.filter_vmap(jr.curves.Polyline)(vertices) or pass a list of curves."
        )
    return sizes.pop()


def _stack(curves):
    if isinstance(curves, (list, tuple)):
        curves = [as_curve(c) for c in curves]
        if not curves:
            raise ValueError("lift_many: got an empty list of curves.")
        arrays = [eqx.filter(c, eqx.is_array) for c in curves]
        static = eqx.filter(curves[0], eqx.is_array, inverse=True)
        stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *arrays)
        return eqx.combine(stacked, static)
    if isinstance(curves, AbstractCurve):
        return curves
    raise TypeError(
        "lift_many: `curves` must be a batched jr.curves curve (leading batch axis on "
        f"its arrays) or a list of curves, got {type(curves).__name__}."
    )


def _chart_lengths(curves):
    """Cheap work estimate per curve: length of a 33-point polygon through it."""

    def one(c):
        ts = jnp.linspace(0.0, 1.0, 33, dtype=jnp.result_type(float))
        q = jax.vmap(c)(ts)
        return jnp.sum(safe_norm(jnp.diff(q, axis=0)))

    return eqx.filter_vmap(one)(curves)


def _lift_chunked(pair, p0s, curves, ts, on, options, mesh, meter):
    """`lax.map` over chunks of `vmap(lift)`, one independent loop per device; with
    a progress meter, a `lax.scan` that steps it after each chunk."""

    def run(p0s, curves, in_mesh=False):
        # Local shapes: (1, n_chunks, chunk, ...) -> map over chunks.
        def chunk(args):
            p, c = args
            return eqx.filter_vmap(
                lambda p, c: lift(pair, p, c, on, ts=ts, throw=False, **options)
            )(p, c)

        squeeze = lambda x: x[0] if eqx.is_array(x) else x
        p0s, curves = jax.tree_util.tree_map(squeeze, (p0s, curves))
        if is_silent(meter):
            out = jax.lax.map(chunk, (p0s, curves))
        else:
            n_chunks = p0s.coords.shape[0]

            # Every device runs the same number of chunks: only the first reports.
            lead = jax.lax.axis_index("devices") == 0 if in_mesh else True
            blank = jax.tree_util.tree_map(
                lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(meter.init)
            )

            def body(state, args):
                i, args = args
                out = chunk(args)
                done = jnp.asarray((i + 1) / n_chunks, p0s.coords.dtype)
                state = jax.lax.cond(lead, meter.step, lambda s, d: s, state, done)
                return state, out

            index = jnp.arange(n_chunks)
            state0 = jax.lax.cond(lead, meter.init, lambda: blank)
            state, out = jax.lax.scan(body, state0, (index, (p0s, curves)))
            jax.lax.cond(lead, meter.close, lambda s: None, state)
        return jax.tree_util.tree_map(lambda x: x[None] if eqx.is_array(x) else x, out)

    if mesh is None:
        return run(p0s, curves)
    arrays, static = eqx.partition((p0s, curves), eqx.is_array)
    spec = jax.sharding.PartitionSpec("devices")

    def sharded(arrays):
        out = run(*eqx.combine(arrays, static), in_mesh=True)
        return eqx.filter(out, eqx.is_array)

    out_struct = eqx.filter_eval_shape(run, p0s, curves)
    is_struct = lambda x: isinstance(x, jax.ShapeDtypeStruct)
    out_static = eqx.filter(out_struct, is_struct, inverse=True)
    out = jax.shard_map(
        sharded,
        mesh=mesh,
        in_specs=(jax.tree_util.tree_map(lambda _: spec, arrays),),
        out_specs=jax.tree_util.tree_map(
            lambda _: spec, eqx.filter(out_struct, is_struct)
        ),
        check_vma=False,
    )(arrays)
    return eqx.combine(out, out_static)


@stored_program
@eqx.filter_jit
def _lift_many_jit(
    pair, p0s, curves, ts, on, options, mesh, n_dev, chunk, balance, B, meter
):
    """Order by work estimate, pad, chunk, lift, restore the order: one program."""
    if p0s.coords.ndim == 1:
        p0s = Config(
            jnp.broadcast_to(p0s.coords, (B,) + p0s.coords.shape),
            jnp.broadcast_to(p0s.charts, (B, 2)),
        )
    per = n_dev * chunk
    Bp = -(-B // per) * per
    if balance:
        order = jnp.argsort(jax.lax.stop_gradient(_chart_lengths(curves)), stable=True)
    else:
        order = jnp.arange(B)
    order = jnp.concatenate([order, jnp.full((Bp - B,), order[0], order.dtype)])

    def arrange(x):
        if not eqx.is_array(x):
            return x
        x = jnp.take(x, order, axis=0)
        return x.reshape((n_dev, Bp // per, chunk) + x.shape[1:])

    p0s, curves = jax.tree_util.tree_map(arrange, (p0s, curves))
    out = _lift_chunked(pair, p0s, curves, ts, on, options, mesh, meter)
    inverse = jnp.argsort(order[:B])

    def restore(x):
        if not eqx.is_array(x):
            return x
        return jnp.take(x.reshape((Bp,) + x.shape[3:]), inverse, axis=0)

    return jax.tree_util.tree_map(restore, out)


def lift_many(
    pair: ContactPair,
    p0: Config | BatchConfigCoords,
    curves: Any,
    on: Literal["obj1", "obj2"] = "obj2",
    *,
    chunk_size: int = 256,
    balance: bool = True,
    devices: Any = None,
    ts: ArrayLikeOrSequence | None = None,
    n_save: int = 2,
    progress_meter: Any = None,
    throw: bool = True,
    **options,
) -> Trajectory:
    """Lift a large batch of curves: `jax.vmap(jr.lift)` over chunks of `chunk_size`
    curves (`jax.lax.map`, so memory stays bounded by one chunk per device), run
    data-parallel over `devices` (default: all JAX devices) with `jax.shard_map`.

    **Arguments:**

    - `pair`: one `jr.ContactPair` for the whole batch.
    - `p0`: one configuration for all curves, or a batch: `Config` with `coords`
      (B, 5) and `charts` (B, 2), or an array (B, 5) ((B, 4) for the disk).
    - `curves`: a batched curve (every array field with a leading axis B, e.g.
      `eqx.filter_vmap(jr.curves.Polyline)(vertices)` for vertices (B, V, 2)) or a
      list of curves of one kind and shape.
    - `balance`: sort the curves by a cheap work estimate (the length of a 33-point
      polygon through each curve) before chunking, so that the curves of one chunk
      take similar numbers of solver steps (a vmapped solve runs until its slowest
      element is done); results are returned in the input order.
    - `ts`, `n_save`: save times, as in `lift` (default: only `t = 0` and `t = 1`).
    - `progress_meter`: a diffrax progress meter, stepped after each chunk (default
      `diffrax.NoProgressMeter()`).
    - `throw`: raise after the whole batch has run if any lift failed, naming how
      many and the first index; with `throw=False` read `result` per element. (Under
      `jax.jit` nothing is raised: read `result`.)
    - `**options`: any other keyword argument of `jr.lift` (solver, tolerances, ...).

    **Returns:** a `jr.Trajectory` whose fields have a leading batch axis B. The
    results do not depend on the number of devices (the chunks are the same).
    `lift_many` can itself be traced: `jax.grad` of a loss of the end states with
    respect to the curves' parameters goes through diffrax's adjoint.
    """
    if not isinstance(pair, ContactPair):
        raise TypeError(
            f"lift_many: `pair` must be a jr.ContactPair, got {type(pair).__name__}."
        )
    for bad in ("throw", "ts", "n_save", "progress_meter"):
        options.pop(bad, None)
    meter = as_meter(progress_meter, "lift_many")
    curves = _stack(curves)
    B = _batch_size(curves)
    if isinstance(p0, Config):
        coords, charts = p0.coords, p0.charts
    else:
        coords = as_float(p0)
        charts = jnp.zeros(coords.shape[:-1] + (2,), jnp.int32)
    n, dtype = pair.dim, coords.dtype  # dim 5, or 4 for the disk
    if coords.ndim == 1 and coords.shape == (n,) and charts.shape == (2,):
        pass  # broadcast inside the jitted program
    elif coords.shape != (B, n) or charts.shape != (B, 2):
        raise ValueError(
            f"lift_many: p0 must be one configuration or a batch of {B}, got coords "
            f"{coords.shape} and charts {charts.shape}; expected coords ({n},) or "
            f"coords ({B}, {n}) with charts ({B}, 2)."
        )
    if ts is None:
        ts = np.linspace(0.0, 1.0, int(n_save))
    if not isinstance(ts, jax.core.Tracer):
        ts, ends = _save_times(np.reshape(ts, -1), "lift_many")
        # Save times at the ends only stay static, so that each `lift` of the batch
        # sees them and interpolates nothing; others are an array of the program
        # (other times of the same count retrace nothing).
        ts = tuple(float(x) for x in ts) if ends is not None else ts.astype(dtype)
    # The tolerances (defaults filled in: one structure) as arrays of the program,
    # as `jr.lift` passes them; checked here, as inside the program they are traced.
    names = ("rtol", "atol", "curve_tol")
    tols = _tolerances(*(options.get(k) for k in names), dtype)
    _check_options(*tols, options.get("chart_margin"), None, "lift_many")
    options.update({k: _as_option(v, dtype) for k, v in zip(names, tols, strict=True)})

    devices = tuple(jax.devices() if devices is None else devices)
    n_dev = len(devices)
    chunk_size = int(max(1, min(chunk_size, -(-B // n_dev))))
    mesh = jax.sharding.Mesh(np.asarray(devices), ("devices",)) if n_dev > 1 else None
    traj = _lift_many_jit(
        pair,
        Config(coords, charts),
        curves,
        ts,
        on,
        options,
        mesh,
        n_dev,
        chunk_size,
        bool(balance and B > chunk_size),
        B,
        meter,
    )
    return raise_if_failed(traj, traj.result, "lift_many: ", throw)
