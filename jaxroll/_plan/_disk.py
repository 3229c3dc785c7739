"""Plans for the disk on the plane (the paper's Example 2.5; Example 3.3 shows its
4-dimensional configuration space `(u1, x, y, psi)` is controllable).

The disk's two rolling inputs are the drive `u1'` (it rolls along its heading,
`(x, y)' = r u1' (cos psi, -sin psi)`) and the steering `psi'` (a spin about the
plane's normal). Four pieces with constant inputs reach any target:

1. turn in place to head at the target point (or away from it, rolling backwards,
   whichever turn is smaller);
2. roll straight to it;
3. roll once around a circle, forwards or backwards, with `psi` turning by 2 pi:
   back at the same point and heading, with the rim angle `u1` changed by the
   circle's length over `r` (chosen so that `u1` reaches its target mod 2 pi: a
   circle of length at most pi r);
4. turn in place to the target heading.

The pieces are a `jr.PiecewiseConstant` command `omega = (0, -u1', psi')` rolled out
by `jr.roll` (so the trajectory is integrated and checked like any commanded
motion), timed by their motion (rolled length plus `r` times the turned angle), so no
stretch of the time axis is without motion.

With a region of the plane (`jr.plan(..., region2=)`: the part of the table the
contact point must stay in), the planner searches twelve variants of the same four
pieces: the circle driven at the start, after the straight roll or at the very end;
forwards or backwards (the short circle, or the long one of rim change `du1 -+ 2 pi`
on the other side); steered left or right. Each variant's contact path (the straight
segment and the circle, in closed form) is checked against the region at 65 points,
the shortest variant inside is rolled out, and its rolled samples are checked again;
when no variant stays inside, the plan says `region_unreachable`.
"""

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from .._contact import ContactPair
from .._curves import Polyline
from .._results import RESULTS
from .._roll import PiecewiseConstant, roll
from .._stored import stored_program
from .._types import Plan, Segment
from ._plan import AbstractPlanner, _finish, _validate
from ._region import check_region


def _wrap(a):
    """`a` in (-pi, pi]."""
    return jnp.pi - jnp.mod(jnp.pi - a, 2 * jnp.pi)


def disk_pieces(radius, p0, pf):
    """The four pieces from `p0` to `pf` (coords (4,) each): `(deltas, turns,
    motion, centre, heading)` with `deltas` (4,) the change of `u1` and `turns` (4,)
    the change of `psi` of each piece, `motion` (4,) their motion (length rolled
    plus `radius` times the angle turned), and the circle's centre and the heading
    at its start (for the segment's plane path)."""
    r = radius
    u1, x, y, psi = p0
    d = pf[1:3] - jnp.stack([x, y])
    dist = jnp.sqrt(jnp.sum(d**2) + jnp.finfo(d.dtype).tiny)
    dist = jnp.where(jnp.sum(d**2) > 0, dist, 0.0)
    theta = jnp.arctan2(d[1], jnp.where(dist > 0, d[0], 1.0))
    turn_fwd = _wrap(-theta - psi)
    turn_bwd = _wrap(-theta + jnp.pi - psi)
    backward = jnp.abs(turn_bwd) < jnp.abs(turn_fwd)
    turn1 = jnp.where(dist > 0, jnp.where(backward, turn_bwd, turn_fwd), 0.0)
    sign = jnp.where(backward, -1.0, 1.0)
    drive2 = sign * dist / r
    psi2 = psi + turn1
    # The circle: its length L = r |du1| with du1 the remaining rim angle mod 2 pi
    # in (-pi, pi] (backwards when negative); psi turns by 2 pi.
    du1 = _wrap(pf[0] - (u1 + drive2))
    # Rounding must not ask for a full turn around a circle of no length.
    du1 = jnp.where(jnp.abs(du1) > 1e3 * jnp.finfo(du1.dtype).eps, du1, 0.0)
    turn3 = jnp.where(du1 != 0, 2 * jnp.pi, 0.0)
    turn4 = _wrap(pf[3] - (psi2 + turn3))
    deltas = jnp.stack([0.0 * r, drive2, du1, 0.0 * r])
    turns = jnp.stack([turn1, 0.0 * r, turn3, turn4])
    motion = r * jnp.abs(deltas) + r * jnp.abs(turns)
    return deltas, turns, motion, psi2


def _circle_path(radius, start, heading, du1, n: int = 33, steer=None):
    """Plane vertices (n, 2) of the circle driven with rim change `du1` and
    steering `steer` (default 2 pi) from `start` with heading `heading` (constant
    inputs: `(x, y)' = r a (cos psi, -sin psi)`, `psi' = b`)."""
    s = jnp.linspace(0.0, 1.0, n, dtype=start.dtype)
    a = du1
    b = 2 * jnp.pi if steer is None else steer
    rho = radius * a / b
    ph = heading + b * s
    return start[None, :] + rho * jnp.stack(
        [jnp.sin(ph) - jnp.sin(heading), jnp.cos(ph) - jnp.cos(heading)], -1
    )


# The circle's place among the pieces (turn1, drive, circle, turn4): after the
# straight roll (the default), at the start, or at the end.
_ORDERS = ((0, 1, 2, 3), (2, 0, 1, 3), (0, 1, 3, 2))
_N_CHECK = 33  # closed-form points per piece checked against a region


def _candidates(r, p0, pf):
    """The twelve variants of the four pieces: `(deltas, turns, motion)` (12, 4)
    each in driving order, and each variant's contact path on the plane (12, 65, 2):
    the straight segment then the circle. Variant 0 is the plan without a region."""
    deltas, turns, _, psi2 = disk_pieces(r, p0, pf)
    start, target = p0[1:3], pf[1:3]
    du1 = deltas[2]
    long = du1 - jnp.where(du1 > 0, 2 * jnp.pi, -2 * jnp.pi)
    long = jnp.where(du1 != 0, long, 0.0)
    headings = (psi2, p0[3], psi2 + turns[3])
    places = (target, start, target)
    line = (
        start[None, :]
        + jnp.linspace(0.0, 1.0, _N_CHECK, dtype=r.dtype)[:, None]
        * (target - start)[None, :]
    )
    rows_d, rows_t, paths = [], [], []
    for c_du1 in (du1, long):
        for steer in (2 * jnp.pi, -2 * jnp.pi):
            for order, heading, place in zip(_ORDERS, headings, places, strict=True):
                d = deltas.at[2].set(c_du1)
                t = turns.at[2].set(jnp.where(c_du1 != 0, steer, 0.0))
                rows_d.append(d[jnp.asarray(order)])
                rows_t.append(t[jnp.asarray(order)])
                circle = _circle_path(r, place, heading, c_du1, _N_CHECK, steer)
                paths.append(jnp.concatenate([line, circle]))
    deltas_c, turns_c = jnp.stack(rows_d), jnp.stack(rows_t)
    motion = r * jnp.abs(deltas_c) + r * jnp.abs(turns_c)
    return deltas_c, turns_c, motion, jnp.stack(paths)


def _region_ok(pair, region2, points):
    """Whether every contact point (N, 2) of the plane is inside `region2`."""
    m = jax.vmap(lambda q: region2.margin(pair.obj2, q, 0))(points)
    return jnp.all(m > 0)


@stored_program
@eqx.filter_jit
def _disk_plan_program(planner, pair, p0, pf, region2=None):
    rtol, atol, tol, n_save, max_steps = planner._options(p0.coords.dtype)
    r = pair.obj1.radius.astype(p0.coords.dtype)
    deltas_c, turns_c, motion_c, paths = _candidates(r, p0.coords, pf.coords)
    if region2 is None:
        pick = jnp.zeros((), jnp.int32)
        feasible = jnp.asarray(True)
    else:
        ok = jax.vmap(lambda pts: _region_ok(pair, region2, pts))(paths)
        cost = jnp.where(ok, jnp.sum(motion_c, axis=1), jnp.inf)
        # The shortest variant inside (the first, the default plan, on ties).
        pick = jnp.where(jnp.any(ok), jnp.argmin(cost), 0).astype(jnp.int32)
        feasible = jnp.any(ok)
    deltas, turns, motion = deltas_c[pick], turns_c[pick], motion_c[pick]
    total = jnp.sum(motion)
    moving = total > 0
    share = jnp.where(moving, motion / jnp.where(moving, total, 1.0), 0.25)
    knots = jnp.concatenate([jnp.zeros((1,), r.dtype), jnp.cumsum(share)])
    knots = knots.at[-1].set(1.0)
    width = jnp.where(share > 0, share, 1.0)
    rates = jnp.where(share > 0, 1.0, 0.0) / width
    # omega = (0, -u1', psi') on each piece; a piece of no motion takes no time.
    values = jnp.stack(
        [jnp.zeros_like(deltas), -deltas * rates, turns * rates], axis=-1
    )
    command = PiecewiseConstant(knots[:-1], values)
    traj = roll(
        pair,
        p0,
        command,
        t1=1.0,
        n_save=n_save,
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
        throw=False,
    )
    straight = jnp.stack([p0.coords[1:3], pf.coords[1:3]])
    circle = paths[pick, _N_CHECK:]
    length = r * jnp.sum(jnp.abs(deltas))
    plan = _finish(
        pair,
        p0,
        pf,
        traj,
        (
            Segment("step 1", Polyline(straight), "obj2"),
            Segment("bracket", Polyline(circle), "obj2"),
        ),
        length,
        tol,
    )
    if region2 is not None:
        # Every rolled sample inside too (the closed-form check is at 65 points).
        inside = feasible & _region_ok(pair, region2, traj.states[:, 1:3])
        result = RESULTS.where(
            (plan.result == RESULTS.successful) & ~inside,
            RESULTS.region_unreachable,
            plan.result,
        )
        plan = eqx.tree_at(lambda p: p.result, plan, result)
    return eqx.tree_at(lambda p: p.knots, plan, knots, is_leaf=lambda x: x is None)


class DiskPlanePlanner(AbstractPlanner):
    """Plans for `jr.Disk` on `jr.Plane()` (configuration `(u1, x, y, psi)`): turn
    to the target point, roll straight to it, roll once around a circle of length
    at most `pi r` to set the rim angle `u1`, turn to the target heading (see
    `jaxroll._plan._disk`). Exact pieces with constant inputs, rolled out by
    `jr.roll`; `u1` and `psi` are reached modulo 2 pi (the same pose). Options as
    for every planner (`rtol`, `atol`, `tol`, `n_save`, `max_steps`).

    **Example:**

        pair = jr.ContactPair(jr.Disk(1.0), jr.Plane())
        plan = jr.plan(pair, jnp.zeros(4), jnp.array([1.0, 2.0, -1.0, 0.5]))
    """

    def plan(
        self,
        pair: ContactPair,
        p0: Any,
        pf: Any,
        *,
        progress_meter: Any = None,
        region2: Any = None,
    ) -> Plan:
        """The plan from `p0` to `pf` (coords (4,) or `jr.Config`); `region2`: a
        region of the plane (`jr.ChartBox` of chart 0, `jr.SurfaceBall`) the
        contact point must stay in (status "region_unreachable" when none of the
        twelve variants stays inside)."""
        if not isinstance(pair, ContactPair) or not pair.is_disk:
            raise ValueError(
                "plan: DiskPlanePlanner plans for jr.ContactPair(jr.Disk(r), "
                "jr.Plane()) only; use jr.default_planner(pair) for other pairs."
            )
        region2 = check_region(region2, "region2")
        p0, pf = _validate(pair, p0, "p0"), _validate(pair, pf, "pf")
        return _disk_plan_program(self, pair, p0, pf, region2)
