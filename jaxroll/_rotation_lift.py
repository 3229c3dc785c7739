"""Lifts of a sphere rolling on a plane or on a sphere, on SO(3) (the rotation route).

When obj1 is a round sphere of radius `r1` centred at its body origin
(`obj1.sphere_radius`) and obj2 is the plane `z = 0` (`obj2.flat`) or a round sphere
of radius `r2` (`obj2.sphere_radius`), the rolling equations (docs/math.md section 5)
are linear on SO(3). With `p2` the contact point and `n2` obj2's outward normal there
(obj2's frame), no slip and no spin give obj1's angular velocity relative to obj2,

    w = k n2 x p2',    k = 1/r1 + 1/r2   (1/r2 = 0 on the plane),

and the pose `(R12, o12)` of `pair.pose` follows from `R12' = [w]x R12`,
`o12 = p2 + r1 n2`. For a curve on obj1 (`p1(t)` in obj1's frame) the contact
velocity is `p2' = R12 p1'` and `w = R12 w_b` with the body rate
`w_b = -(k / r1) p1 x p1'` known from the curve alone. Two routes:

- `jr.curves.Polyline` on a flat obj2: every segment is a rotation about a fixed
  axis (`e_z x d`, angle `k |d|`), so the lift is a product of rotations, exact.
- any other curve (a `jr.curves` curve or a user function `t -> q(t)`): the unit
  quaternion of `R12` is integrated with diffrax along the curve's point in R^3
  (`curve.point`, its velocity by `jax.jvp`), so no chart coordinates enter: no
  `tan u`, no poles, no chart switches (a `jr.curves.Geodesic` may cross a pole).

Both return the `jr.Trajectory` of the general lift (`jaxroll._lift`): the contact
points in chart coordinates are recovered from the pose (`surface.inverse`), each
body's chart chosen along the saved rows by the general lift's rule (keep the chart
until the point is within `chart_margin` of its edge, then move to `best_chart`), and
`psi` from the contact frames (`pair.contact_frames`) as `pair.config_from_pose`
defines it. Charts and `psi` are continued along the saved rows and a fixed grid
of intermediate rows (each `psi` within pi of the row before), so `psi` is
continuous as in the general lift; with only end points saved (`n_save=2`) a smooth
curve has no intermediate rows and the final `psi` is known modulo 2 pi (the closest
value to `p0`'s). Polygons always use the grid (closed form, free).
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array

from . import _so3 as so3
from ._contact import Config, ContactPair
from ._curves import (
    AbstractCurve,
    Polyline,
    _check_user_curve,
    _segment,
    step_controller,
)
from ._custom_types import ChartIndex
from ._geometry import singular_tolerance
from ._misc import safe_norm, wrap_angle
from ._results import RESULTS
from ._saving import (
    SaveTimes,
    loop_kind,
    save_times_valid,
    saved_rows,
)
from ._stored import stored_program
from ._types import Trajectory

__all__ = [
    "rotation_end_pose",
    "rotation_program",
    "rotation_route_reason",
    "use_rotation_route",
]


# Rows along which charts and psi are continued: `_GRID` equal steps in t for a
# smooth curve, `_PER_SEGMENT` per segment of a polygon (psi moves by at most about
# 1.8 rad per unit of rolled length on a unit ball away from its chart poles).
_GRID = 32
_PER_SEGMENT = 8


def rotation_route_reason(pair: ContactPair) -> str | None:
    """Why `pair` has no rotation route (a message), or None when it has one: obj1
    must be a round sphere about its body origin (`sphere_radius`) and obj2 the
    plane (`flat`) or such a sphere. Decided from the surfaces' static capabilities,
    so a user surface declaring them gets the route too."""
    if pair.is_disk:
        return "obj1 is a jr.Disk (a curve body, not a sphere)"
    if pair.obj1.sphere_radius is None:
        return (
            f"obj1 ({type(pair.obj1).__name__}) is not a round sphere "
            "(its `sphere_radius` capability is None)"
        )
    if not pair.obj2.flat and pair.obj2.sphere_radius is None:
        return (
            f"obj2 ({type(pair.obj2).__name__}) is neither flat nor a round sphere "
            "(`flat` is False and `sphere_radius` is None)"
        )
    return None


# ------------------------------------------------------------------ kinematics


class _Rolling(eqx.Module):
    """The kinematics of a ball (obj1) on a plane or ball (obj2) along `curve`, which
    lies on body `cb` (0: obj1, 1: obj2) and is given in that body's chart `c0`."""

    pair: ContactPair
    curve: AbstractCurve
    c0: ChartIndex
    cb: int = eqx.field(static=True)

    @property
    def flat(self) -> bool:
        return self.pair.obj2.flat

    def r1(self, dtype) -> Array:
        return self.pair.obj1.sphere_radius.astype(dtype)

    def k(self, dtype) -> Array:
        """`1/r1 + 1/r2` (`1/r2 = 0` on the plane): the relative curvature."""
        k = 1.0 / self.r1(dtype)
        if not self.flat:
            k = k + 1.0 / self.pair.obj2.sphere_radius.astype(dtype)
        return k

    def normal2(self, p2: Array) -> Array:
        """obj2's outward unit normal at its point `p2` (obj2's frame)."""
        if self.flat:
            return jnp.zeros_like(p2).at[2].set(1.0)
        return p2 / self.pair.obj2.sphere_radius.astype(p2.dtype)

    def point(self, t: Array) -> Array:
        """The curve's point in R^3, in the frame of the body it lies on."""
        surf = (self.pair.obj1, self.pair.obj2)[self.cb]
        return self.curve.point(surf, self.c0, t)

    def point_velocity(self, t: Array) -> tuple[Array, Array]:
        return jax.jvp(self.point, (t,), (jnp.ones_like(t),))

    def body_rate(self, p1: Array, dp1: Array) -> Array:
        """`w_b = R12^T w` for a curve on obj1: `-(k / r1) p1 x p1'` (obj1's frame)."""
        return -(self.k(p1.dtype) / self.r1(p1.dtype)) * jnp.cross(p1, dp1)

    def vector_field(self, t, y, args):
        """The quaternion ODE: `q' = w q / 2` (space rate, curve on obj2) or
        `q' = q w_b / 2` (body rate, curve on obj1); on a flat obj2 with the curve on
        obj1 also the plane point, `p2' = R12 p1'`; last the rolled length."""
        q = jnp.stack(y[:4])
        p, dp = self.point_velocity(t)
        zero = jnp.zeros_like(t)
        if self.cb == 1:
            w = self.k(p.dtype) * jnp.cross(self.normal2(p), dp)
            dq = 0.5 * so3.mul(jnp.concatenate([zero[None], w]), q)
            rest = ()
        else:
            wb = self.body_rate(p, dp)
            dq = 0.5 * so3.mul(q, jnp.concatenate([zero[None], wb]))
            rest = ()
            if self.flat:
                dp2 = so3.rotate(q / jnp.sqrt(jnp.sum(q * q)), dp)
                rest = (dp2[0], dp2[1])
        return (dq[0], dq[1], dq[2], dq[3], *rest, safe_norm(dp))

    def row(self, t, y) -> tuple[Array, Array | None, Array, Array, Array]:
        """`(quaternion, p1, p2, w_b, s)` at `t` from the ODE state `y` (a tuple); `p1` is None when the curve lies on obj1."""
        q = jnp.stack(y[:4])
        q = q / jnp.sqrt(jnp.sum(q * q))
        p, dp = self.point_velocity(t)
        if self.cb == 1:
            w = self.k(p.dtype) * jnp.cross(self.normal2(p), dp)
            return q, None, p, so3.rotate(so3.conj(q), w), y[-1]
        wb = self.body_rate(p, dp)
        if self.flat:
            p2 = jnp.stack([y[4], y[5], jnp.zeros_like(y[4])])
        else:
            ratio = self.pair.obj2.sphere_radius.astype(p.dtype) / self.r1(p.dtype)
            p2 = -ratio * so3.rotate(q, p)
        return q, p, p2, wb, y[-1]


def _polygon_rows(rolling: _Rolling, q0: Array, ts: Array | np.ndarray):
    """The exact lift of a `Polyline` on a flat obj2 at the times `ts` (N,): segment
    `j` (plane displacement `d_j` over `[knot_j, knot_j+1]`) is the rotation
    `exp(k e_z x d_j)`; rows `(quaternion, None, p2, w_b, s)` as `_Rolling.row`."""
    curve: Polyline = rolling.curve
    dtype = q0.dtype
    v = curve.vertices.astype(dtype)
    d = jnp.diff(v, axis=0)  # (V-1, 2)
    k = rolling.k(dtype)
    axes = k * jnp.stack([-d[:, 1], d[:, 0], jnp.zeros_like(d[:, 0])], axis=1)
    seg_len = safe_norm(d)

    def step(carry, x):
        q, s = carry
        a, ell = x
        q1 = so3.mul(so3.exp(a), q)
        return (q1, s + ell), (q, s)

    _, (q_start, s_start) = jax.lax.scan(
        step, (q0, jnp.zeros((), dtype)), (axes, seg_len)
    )
    durations = jnp.diff(jnp.asarray(curve.knots, dtype))

    def one(t):
        j, frac = _segment(curve.knots, t)
        q = so3.mul(so3.exp(frac * axes[j]), q_start[j])
        q = q / jnp.sqrt(jnp.sum(q * q))
        p2 = jnp.concatenate([v[j] + frac * d[j], jnp.zeros((1,), dtype)])
        w = axes[j] / durations[j]
        return q, None, p2, so3.rotate(so3.conj(q), w), s_start[j] + frac * seg_len[j]

    return jax.vmap(one)(ts)


# ---------------------------------------------------------------- trajectories


def _point_status(surface, q, chart) -> Array:
    """0 ok, 2 outside the chart's domain, 3 singular chart (as `pair.status`)."""
    scale = surface.frame(q, chart).normal_scale
    singular = ~(scale > singular_tolerance(q.dtype))
    inside = surface.edge_distance(q, chart) > 0
    return jnp.where(~inside, 2, jnp.where(singular, 3, 0)).astype(jnp.int32)


def _keep_or_move(surface, point, chart, margin):
    """Chart coordinates of `point` (3,) in `chart`, or in the surface's best chart
    when the point is within `margin` of `chart`'s edge and that chart is better
    (the general lift's chart rule, `jaxroll._lift._Problem.switch`)."""
    if surface.num_charts == 1:
        return surface.inverse(point, 0), jnp.zeros((), jnp.int32)
    # The point in every chart once, from the point itself (`best_chart` would
    # first take it to chart coordinates and back).
    qs, dists = surface.every_chart(point)
    chart = jnp.asarray(chart, jnp.int32)
    valid = (chart >= 0) & (chart < surface.num_charts)
    i = jnp.clip(chart, 0, surface.num_charts - 1)
    # an index outside the atlas has an empty domain (as `edge_distance` says)
    e = jnp.where(valid, dists[i], -jnp.inf)
    best = jnp.argmax(dists).astype(jnp.int32)
    ok = (e < margin) & (best != chart) & (dists[best] > e)
    return jnp.where(ok, qs[best], qs[i]), jnp.where(ok, best, chart)


def _trajectory_rows(rolling: _Rolling, p0: Config, rows, margin: float):
    """Saved rows `(quaternion, p1, p2, w_b, s)` (leading axis N) -> states, charts,
    poses, omega, length (the general lift's outputs), charts and `psi` continued
    along the rows from `p0`'s."""
    pair = rolling.pair
    qs, p1s, p2s, wbs, ss = rows
    dtype = qs.dtype
    r1 = rolling.r1(dtype)
    Rs = jax.vmap(so3.to_matrix)(qs)
    n2s = jax.vmap(rolling.normal2)(p2s)
    o12s = p2s + r1 * n2s
    if p1s is None:
        p1s = -r1 * jnp.einsum("nji,nj->ni", Rs, n2s)

    def body(carry, x):
        c1, c2, psi_prev = carry
        R, p1, p2, wb = x
        q1, c1 = _keep_or_move(pair.obj1, p1, c1, margin)
        q2, c2 = _keep_or_move(pair.obj2, p2, c2, margin)
        charts = jnp.stack([c1, c2])
        F1, _, F2, _ = pair.contact_frames(
            Config(jnp.concatenate([q1, q2, jnp.zeros((1,), dtype)]), charts)
        )
        # [x2 y2 n2] = R12 [x1 y1 n1] Q(psi), as in `pair.config_from_pose`.
        Qm = (R @ F1).T @ F2
        psi = jnp.arctan2(-Qm[0, 1], Qm[0, 0])
        psi = psi_prev + wrap_angle(psi - psi_prev)
        omega = F1[:, :2].T @ wb
        state = jnp.concatenate([q1, q2, psi[None]])
        return (c1, c2, psi), (state, charts, omega)

    c1, c2 = (jnp.asarray(c, jnp.int32) for c in (p0.chart1, p0.chart2))
    carry = (c1, c2, p0.psi)
    _, (states, charts, omega) = jax.lax.scan(body, carry, (Rs, p1s, p2s, wbs))
    bottom = jnp.broadcast_to(
        jnp.asarray([0.0, 0.0, 0.0, 1.0], dtype), (Rs.shape[0], 1, 4)
    )
    poses = jnp.concatenate(
        [jnp.concatenate([Rs, o12s[:, :, None]], axis=2), bottom], axis=1
    )
    return states, charts, poses, omega, ss


def _initial_state(pair: ContactPair, q0: Array, g0: Array, cb: int) -> tuple:
    """The ODE state at t = 0: the quaternion `q0` of `R12`; for a curve on obj1 on a
    flat obj2 also obj2's contact point (`p2 = o12 - r1 e_z`, from the pose `g0`);
    last the rolled length."""
    y0 = [q0[0], q0[1], q0[2], q0[3]]
    if cb == 0 and pair.obj2.flat:
        y0 += [g0[0, 3], g0[1, 3]]
    return tuple(y0) + (jnp.zeros((), q0.dtype),)


def _solver_setup(curve, dtype, solver, stepsize_controller, rtol, atol):
    """`(solver, controller, adaptive)` of the quaternion ODE: default `Dopri8` in
    float64, `Tsit5` in float32, `PIDController(rtol, atol)` with the curve's
    `jump_ts` as clipped steps."""
    if solver is None:
        solver = diffrax.Dopri8() if dtype == jnp.float64 else diffrax.Tsit5()
    controller, adaptive = step_controller(
        curve, dtype, stepsize_controller, rtol, atol, _state_norm
    )
    return solver, controller, adaptive


def rotation_end_pose(
    pair: ContactPair,
    p0: Config,
    curve: AbstractCurve,
    *,
    rtol,
    atol,
    max_steps: int,
    adjoint: diffrax.AbstractAdjoint | None = None,
    cb: int = 1,
) -> tuple[Array, Array, Array]:
    """The end of the rotation route's lift as a pose, for a pair with the route
    (`rotation_route_reason(pair)` is None) and a curve that is not a polygon on a
    flat obj2 (those have `rotation_program`'s closed form): the quaternion ODE from
    p0 to t = 1 and nothing else (no saved rows, no charts, no psi).

    Returns `(R12, c1, ok)`: the rotation (3, 3) of `pair.pose` at the end, obj1's
    contact point (3,) in obj1's frame (`-r1 R12^T n2`, as `pair.contact_frames`
    gives it) and whether the solve succeeded. For residuals that read the end pose
    alone (the planners' refinement): `jr.lift`'s end config gives the same pose,
    tested to 1e-12."""
    dtype = p0.coords.dtype
    rolling = _Rolling(pair, curve, (p0.chart1, p0.chart2)[cb], cb)
    g0 = pair.pose(p0, check=False)
    q0 = so3.from_matrix(g0[:3, :3])
    y0 = _initial_state(pair, q0, g0, cb)
    solver, controller, _ = _solver_setup(curve, dtype, None, None, rtol, atol)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rolling.vector_field),
        solver,
        t0=0.0,
        t1=1.0,
        dt0=1.0 / 64,
        y0=y0,
        saveat=diffrax.SaveAt(t1=True),
        stepsize_controller=controller,
        max_steps=max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        throw=False,
    )
    q, p1, p2, _, _ = rolling.row(jnp.ones((), dtype), tuple(y[-1] for y in sol.ys))
    R = so3.to_matrix(q)
    if p1 is None:  # the curve on obj2: obj1's point from the normal there
        p1 = -rolling.r1(dtype) * (R.T @ rolling.normal2(p2))
    ok = sol.result == diffrax.RESULTS.successful
    return R, p1, ok


def _state_norm(y) -> Array:
    return optx.rms_norm(y)


def _all_finite(tree) -> Array:
    leaves = [x for x in jax.tree_util.tree_leaves(tree) if eqx.is_inexact_array(x)]
    if not leaves:
        return jnp.asarray(True)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


@stored_program
@eqx.filter_jit
def rotation_program(
    pair: ContactPair,
    p0: Config,
    curve: AbstractCurve,
    ts: Array,
    rtol: Array,
    atol: Array,
    curve_tol: Array,
    solver: diffrax.AbstractSolver | None,
    stepsize_controller: diffrax.AbstractStepSizeController | None,
    adjoint: diffrax.AbstractAdjoint | None,
    progress_meter: diffrax.AbstractProgressMeter,
    *,
    cb: int,
    margin: float,
    dt0: float | None,
    max_steps: int,
    ends: tuple[int, ...] | None,
) -> Trajectory:
    """The rotation route of `jr.lift` (`route="rotation"`, or `"auto"` where
    `use_rotation_route` says so), one compiled program with the arguments of the
    general program (`jaxroll._lift._lift_program`, already checked by `jr.lift`) and
    the same `jr.Trajectory`, result code included (raising is the caller's).

    A `jr.curves.Polyline` on a flat obj2 is lifted in closed form (`num_steps` 0);
    any other curve by integrating the orientation quaternion with diffrax (default
    `Dopri8` in float64, `Tsit5` in float32, `PIDController(rtol, atol)`, the
    curve's `jump_ts` as clipped steps)."""
    _check_user_curve(curve)
    ts = jnp.asarray(ts, p0.coords.dtype)
    dtype = p0.coords.dtype
    finite = _all_finite((p0.coords, curve, pair))
    stand_in = lambda tree: jax.tree_util.tree_map(
        lambda x: (
            jnp.where(finite, x, jnp.ones_like(x)) if eqx.is_inexact_array(x) else x
        ),
        tree,
    )
    p0 = Config(stand_in(p0.coords), p0.charts)
    curve, pair = stand_in(curve), stand_in(pair)
    rolling = _Rolling(pair, curve, (p0.chart1, p0.chart2)[cb], cb)
    t0, t1 = jnp.zeros((), dtype), jnp.ones((), dtype)

    # The curve must start at p0's contact point on its body.
    surf_c = (pair.obj1, pair.obj2)[cb]
    x_curve = rolling.point(t0)
    x_p0 = surf_c.embed((p0.u1, p0.u2)[cb], rolling.c0)
    mismatch = ~(safe_norm(x_curve - x_p0) <= curve_tol * (1.0 + safe_norm(x_p0)))

    g0 = pair.pose(p0, check=False)
    q0 = so3.from_matrix(g0[:3, :3])
    polygon = isinstance(curve, Polyline) and cb == 1 and pair.obj2.flat
    # Rows at the save times, at t = 1 (the final state) and on a fixed grid, in
    # increasing order: the charts and psi are continued along all of them (so psi
    # stays continuous with only end points saved), then the first n + 1 are kept.
    if polygon:
        knots = np.asarray(curve.knots)
        grid = np.unique(
            np.concatenate(
                [
                    np.linspace(a, b, _PER_SEGMENT + 1)
                    for a, b in zip(knots[:-1], knots[1:], strict=True)
                ]
            )
        )
    elif ends is None:
        grid = np.linspace(0.0, 1.0, _GRID + 1)
    else:
        # Only end points saved: no intermediate rows (diffrax's `SaveAt(ts=...)`
        # holds host callbacks that would make the program uncacheable), so psi is
        # continued from p0's directly (known modulo 2 pi).
        grid = np.zeros((0,))
    n_rows = ts.shape[0] + 1
    if ends is not None:
        # Save times known at trace time (0 or 1): the row times are constants, so
        # diffrax's checks of `SaveAt(ts=...)` resolve at trace time (no callback).
        t_np = np.concatenate([np.asarray(ends, np.float64), [1.0], grid])
        order = np.argsort(t_np, kind="stable")
        t_sorted = np.asarray(t_np[order], dtype)
    else:
        t_all = jnp.concatenate([ts, t1[None], jnp.asarray(grid, dtype)])
        order = jnp.argsort(t_all, stable=True)
        t_sorted = t_all[order]
    if polygon:
        rows = _polygon_rows(rolling, q0, t_sorted)
        num_steps = jnp.zeros((), jnp.int32)
        res = RESULTS.successful
    else:
        y0 = _initial_state(pair, q0, g0, cb)
        solver, controller, adaptive = _solver_setup(
            curve, dtype, solver, stepsize_controller, rtol, atol
        )
        stepper = solver
        own_saves = ends is None and loop_kind(adjoint) is not None
        if ends is not None:
            saveat = diffrax.SaveAt(t0=True, t1=True)
        elif own_saves:
            # Rows saved by the solver itself: `SaveAt(ts=...)`'s checks of the
            # (traced) row times would be host callbacks (`_saving.py`).
            stepper = SaveTimes(solver, t_sorted, kind=loop_kind(adjoint))
            saveat = diffrax.SaveAt(t1=True, solver_state=True)
        else:
            saveat = diffrax.SaveAt(ts=t_sorted)
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(rolling.vector_field),
            stepper,
            # Python numbers (static): diffrax's check of `(t1 - t0) * dt0 >= 0` is
            # then decided at trace time, not a host callback in the program.
            t0=0.0,
            t1=1.0,
            dt0=dt0 if dt0 is not None or not adaptive else 1.0 / 64,
            y0=y0,
            saveat=saveat,
            stepsize_controller=controller,
            max_steps=max_steps,
            adjoint=diffrax.RecursiveCheckpointAdjoint()
            if adjoint is None
            else adjoint,
            progress_meter=progress_meter,
            throw=False,
        )
        ys = saved_rows(sol, y0) if own_saves else sol.ys
        if ends is not None:  # rows (t0, t1) -> the sorted row times (0s, then 1s)
            ys = tuple(x[(np.asarray(t_sorted) == 1.0).astype(np.int64)] for x in ys)
        finite_ys = jnp.all(jnp.isfinite(jnp.stack(ys, axis=-1)), axis=-1)
        ys = tuple(jnp.where(finite_ys, x, 0.0) for x in ys)
        rows = jax.vmap(rolling.row)(t_sorted, ys)
        num_steps = sol.stats["num_steps"]
        res = RESULTS.promote(sol.result)
        res = RESULTS.where(res == RESULTS.max_steps_reached, RESULTS.max_steps, res)

    out = _trajectory_rows(rolling, p0, rows, margin)
    if not polygon:
        bad = lambda x: jnp.where(
            finite_ys.reshape(finite_ys.shape + (1,) * (x.ndim - 1)), x, jnp.inf
        )
        out = tuple(x if i == 1 else bad(x) for i, x in enumerate(out))
    inverse = (np if ends is not None else jnp).argsort(order)[:n_rows]
    states, charts, poses, omega, length = (x[inverse] for x in out)
    fstate, fcharts, flength = states[-1], charts[-1], length[-1]
    states, charts, poses, omega, length = (
        x[:-1] for x in (states, charts, poses, omega, length)
    )

    # Result codes, in the general lift's order (each `where` overrides the above).
    nonfinite_out = ~(
        jnp.all(jnp.isfinite(states))
        & jnp.all(jnp.isfinite(poses))
        & jnp.all(jnp.isfinite(omega))
        & jnp.all(jnp.isfinite(fstate))
    )
    res = RESULTS.where(
        (res == RESULTS.successful) & nonfinite_out, RESULTS.chart_singular, res
    )
    # The start in the charts the rows start from (p0's, or better ones near an edge).
    c_start = [
        _keep_or_move(surf, surf.embed(q, c), c, margin)
        for surf, q, c in ((pair.obj1, p0.u1, p0.chart1), (pair.obj2, p0.u2, p0.chart2))
    ]
    start_status = jnp.maximum(
        _point_status(pair.obj1, *c_start[0]), _point_status(pair.obj2, *c_start[1])
    )
    res = RESULTS.where(start_status == 3, RESULTS.chart_singular, res)
    outside_p0 = (pair.obj1.edge_distance(p0.u1, p0.chart1) < 0) | (
        pair.obj2.edge_distance(p0.u2, p0.chart2) < 0
    )
    res = RESULTS.where((start_status == 2) | outside_p0, RESULTS.outside_domain, res)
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
        num_steps=jnp.asarray(num_steps, jnp.int32),
    )


ROUTES = ("auto", "chart", "rotation")


def use_rotation_route(
    pair: ContactPair,
    route: str,
    stepsize_controller,
    curve=None,
    cb: int = 1,
    ends: tuple[int, ...] | None = None,
) -> bool:
    """The one dispatch point of `jr.lift`'s routes (trace time, static): whether
    `route` (`"auto"`, `"chart"`, `"rotation"`) sends this lift to
    `rotation_program`. `"auto"` takes the rotation route when the pair has one
    (`rotation_route_reason`), the step-size control is the default adaptive one
    (a given `stepsize_controller`, e.g. fixed steps, keeps the chart ODE) and psi
    can be continued exactly as the chart route continues it: always for a polygon
    on a flat obj2 (closed form on a grid), and for a smooth curve only when interior
    save times are given (with end points only, the rotation route knows psi modulo
    2 pi, which would change `jr.holonomy`'s reading of large loops, so `"auto"` keeps
    the chart ODE there; `route="rotation"` still takes it, with psi the value
    nearest p0's). `"rotation"` raises ValueError naming why when the pair has none."""
    if route not in ROUTES:
        raise ValueError(
            f'lift: `route` must be "auto", "chart" or "rotation", got {route!r}.'
        )
    if route == "chart" or pair.is_disk:
        if route == "rotation":
            raise ValueError(
                "lift: route='rotation' needs a sphere rolling on a plane or a "
                "sphere; obj1 is a jr.Disk."
            )
        return False
    reason = rotation_route_reason(pair)
    if route == "rotation":
        if reason is not None:
            raise ValueError(
                "lift: route='rotation' needs a sphere rolling on a plane or a sphere "
                f"(the rolling equations are then linear on SO(3)); {reason}. Use "
                "route='chart' (or 'auto') for this pair."
            )
        return True
    if reason is not None or stepsize_controller is not None:
        return False
    polygon = isinstance(curve, Polyline) and cb == 1 and pair.obj2.flat
    return polygon or ends is None
