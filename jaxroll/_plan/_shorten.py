"""Shorter plans and contact-region limits: gradient-based post-optimisation of a
plan's path (`jr.shorten`, `jr.plan(..., objective="length", region1=, region2=)`).

A plan's path is one polyline on obj2 (in p0's chart of obj2) from u2^0 to u2^f; its
lift from p0 ends at the target. `shorten` moves the interior vertices to lower

    length(v) + mu * (|r(v)|^2 + sum_samples relu(delta - margin)^2)

with optax's Adam while the penalty weight `mu` grows geometrically, where `r` is the
smooth chart-free end residual of the search (`pose_residual`: obj1's contact point
and the relative rotation against the target's) and `margin` the regions' signed
margins at samples of the path. Then the end is re-converged exactly by
Levenberg-Marquardt (optimistix) on `r` (and the region terms, zero inside) over the
same vertices, and the path is lifted at the planner's tolerances (`jr.lift`, timed
by its rolled length as every plan is). The result is kept only if it reaches the
target to `tol`, is not longer than the input (unless a region forced a detour)
and, with regions, every sample of the trajectory is inside them; else the input
plan is returned (marked `RESULTS.region_unreachable` when it leaves a region).

The end of a path is found through `jr.lift` for any pair; a round ball on the plane
(`obj1.sphere_radius`, `obj2.flat`) uses the closed form of its rolls (each straight
plane segment is a rotation, docs/math.md section 7), which the final lift checks.
"""

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

from .._contact import Config, ContactPair
from .._curves import Polyline
from .._lift import lift
from .._misc import check_real_scalar, cosine_adam, rotation_residual
from .._results import RESULTS, raise_if_failed
from .._stored import stored_program
from .._types import Plan, Segment, segment_lengths
from . import _ball as B
from ._plan import _lifted_plan, _tols
from ._region import check_region
from ._search import REFINE_MAX_STEPS, pose_residual

# Sub-samples per segment at which the regions are enforced during the search.
REGION_SUBSAMPLES = 8


def plan_vertices(plan: Plan):
    """The plan's whole path as one polyline (..., V, 2) on obj2 (segments share
    their end vertices)."""
    segs = plan.segments
    if not segs:
        raise ValueError("shorten: the plan has no segments (an unreachable plan).")
    if any(s.on != "obj2" for s in segs):
        raise ValueError("shorten: needs a plan whose segments lie on obj2.")
    parts = [segs[0].curve.vertices] + [s.curve.vertices[..., 1:, :] for s in segs[1:]]
    return jnp.concatenate(parts, axis=-2)


def _is_ball_plane(pair):
    return pair.obj2.flat and pair.obj1.sphere_radius is not None


def _subdivide(v, m):
    """Each segment of `v` (V, 2) cut into `m` pieces: ((V - 1) m + 1, 2)."""
    s = jnp.arange(m, dtype=v.dtype) / m
    inner = v[:-1, None, :] + s[None, :, None] * (v[1:] - v[:-1])[:, None, :]
    return jnp.concatenate([inner.reshape(-1, 2), v[-1:]], axis=0)


class _Problem(eqx.Module):
    """The end residual and the region margins of a path (one plan)."""

    pair: ContactPair
    p0: Config
    pf: Config
    region1: Any
    region2: Any
    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)
    n_region: int = eqx.field(static=True)

    def _targets(self):
        _, pf_point, _, _ = self.pair.contact_frames(self.pf)
        return pf_point, self.pair.pose(self.pf, check=False)[:3, :3]

    def end_and_samples(self, v, want_samples):
        """(end residual (7,), obj1 sample points (S, 2) and charts (S,) or None)."""
        pair, p0 = self.pair, self.p0
        pf_point, pf_rot = self._targets()
        if _is_ball_plane(pair):
            radius = jnp.asarray(pair.obj1.sphere_radius, v.dtype)
            R0 = pair.pose(p0, check=False)[:3, :3]
            w = _subdivide(v, REGION_SUBSAMPLES) if want_samples else v

            def body(R, ab):
                R = B.roll_segment(R, ab[0], ab[1], radius)
                return R, R

            R, Rs = jax.lax.scan(body, R0, jnp.stack([w[:-1], w[1:]], axis=1))
            c1 = radius * B.contact_body_point(R)
            r = jnp.concatenate([c1 - pf_point, rotation_residual(R, pf_rot)])
            if not want_samples:
                return r, None
            Rs = jnp.concatenate([R0[None], Rs])
            obj1 = pair.obj1

            def chart_point(Ri):
                x = radius * B.contact_body_point(Ri)
                c, q = obj1.best_chart(obj1.inverse(x, 0), 0)
                return q, c

            q1, c1s = jax.vmap(chart_point)(Rs)
            return r, (q1, c1s)
        ts = np.linspace(0.0, 1.0, self.n_region if want_samples else 2)
        traj = lift(
            pair,
            p0,
            Polyline(v),
            on="obj2",
            rtol=self.rtol,
            atol=self.atol,
            ts=ts,
            max_steps=REFINE_MAX_STEPS,
            throw=False,
        )
        r = pose_residual(pair, traj.final, pf_point, pf_rot)
        r = jnp.where(traj.result == RESULTS.successful, r, 1e3)
        if not want_samples:
            return r, None
        return r, (traj.states[:, :2], traj.charts[:, 0])

    def region_terms(self, v, samples, delta):
        """relu(delta - margin) at the samples of obj1 and obj2 (zero inside)."""
        terms = [jnp.zeros((0,), v.dtype)]
        if self.region1 is not None:
            q1, c1 = samples
            m1 = jax.vmap(lambda q, c: self.region1.margin(self.pair.obj1, q, c))(
                q1, c1
            )
            terms.append(jax.nn.relu(delta - m1))
        if self.region2 is not None:
            w = _subdivide(v, REGION_SUBSAMPLES)
            c2 = self.p0.chart2
            m2 = jax.vmap(lambda q: self.region2.margin(self.pair.obj2, q, c2))(w)
            terms.append(jax.nn.relu(delta - m2))
        return jnp.concatenate(terms)

    @property
    def has_regions(self):
        return self.region1 is not None or self.region2 is not None


def _length(pair, p0, v):
    return jnp.sum(segment_lengths(pair.obj2, v, p0.chart2))


def _optimise(problem: _Problem, v0, steps, lr, mu0, mu1, delta, lm_steps):
    """Adam on the penalised length, then Levenberg-Marquardt on the end (and the
    region terms). Returns the new vertices (V, 2)."""
    pair, p0 = problem.pair, problem.p0
    regions = problem.has_regions
    x0 = v0[1:-1]
    a, b = v0[:1], v0[-1:]

    def verts(x):
        return jnp.concatenate([a, x, b], axis=0)

    def loss(x, mu):
        v = verts(x)
        r, samples = problem.end_and_samples(v, regions)
        pen = jnp.sum(r**2)
        if regions:
            pen = pen + jnp.sum(problem.region_terms(v, samples, delta) ** 2)
        return _length(pair, p0, v) + mu * pen

    # `steps` and `lr` are traced (`cosine_adam`, and the weights of
    # `jnp.geomspace(mu0, mu1, steps)` one per step of a `fori_loop`), so that one
    # program serves every schedule.
    horizon = steps.astype(v0.dtype)
    opt = cosine_adam(lr, horizon, alpha=0.02)
    log_ratio = jnp.log(jnp.asarray(mu1 / mu0, v0.dtype))

    def step(i, carry):
        x, state = carry
        mu = mu0 * jnp.exp(log_ratio * i / jnp.maximum(horizon - 1, 1))
        g = jax.grad(loss)(x, mu)
        g = jnp.where(jnp.isfinite(g), g, 0.0)
        upd, state = opt.update(g, state, x)
        return optax.apply_updates(x, upd), state

    x, _ = jax.lax.fori_loop(0, steps, step, (x0, opt.init(x0)))

    def residual(x, args):
        v = verts(x)
        r, samples = problem.end_and_samples(v, regions)
        if regions:
            r = jnp.concatenate([r, problem.region_terms(v, samples, delta)])
        return r

    sol = optx.least_squares(
        residual,
        optx.LevenbergMarquardt(rtol=1e-13, atol=1e-14),
        x,
        # Reverse mode through the lift (its adjoint checkpoints); forward mode
        # for the ball's closed form.
        options=dict(jac="fwd" if _is_ball_plane(pair) else "bwd"),
        max_steps=lm_steps,
        throw=False,
    )
    x = jnp.where(jnp.all(jnp.isfinite(sol.value)), sol.value, x)
    return verts(x)


def _inside(problem: _Problem, traj):
    """True if every sample of `traj` is inside the regions (margin > 0)."""
    ok = jnp.asarray(True)
    pair = problem.pair
    if problem.region1 is not None:
        m = jax.vmap(lambda q, c: problem.region1.margin(pair.obj1, q, c))(
            traj.states[:, :2], traj.charts[:, 0]
        )
        ok = ok & jnp.all(m > 0)
    if problem.region2 is not None:
        m = jax.vmap(lambda q, c: problem.region2.margin(pair.obj2, q, c))(
            traj.states[:, 2:4], traj.charts[:, 1]
        )
        ok = ok & jnp.all(m > 0)
    return ok


@stored_program
@eqx.filter_jit
def _already_inside(pair, plan, region1, region2, batched: bool):
    """() bool (B,) for a batch): the plan converged and every sample of its
    trajectory is inside the regions (`_inside`)."""

    def one(p):
        problem = _Problem(pair, p.p0, p.pf, region1, region2, 0.0, 0.0, 1)
        return (p.result == RESULTS.successful) & _inside(problem, p.trajectory)

    return eqx.filter_vmap(one)(plan) if batched else one(plan)


def _select(flag, a, b):
    """Leafwise `where(flag, a, b)` for two plans of the same structure."""
    return jax.tree_util.tree_map(
        lambda x, y: jnp.where(flag, x, y) if eqx.is_array(x) else x, a, b
    )


@stored_program
@eqx.filter_jit
def _shorten_one(pair, plan, region1, region2, settings, steps, lr):
    """`(new, kept, take)` for one plan: the optimised plan, the input (its result
    `region_unreachable` where it leaves a region that the new one cannot keep)
    and whether the new one is taken. `steps` (int32) and `lr` are arrays, so
    another schedule compiles nothing new."""
    (mu0, mu1, delta, lm_steps, shorten_length, options) = settings
    rtol, atol, tol, n_save, max_steps = options
    p0, pf = plan.p0, plan.pf
    v0 = plan_vertices(plan)
    problem = _Problem(
        pair, p0, pf, region1, region2, rtol * 100, atol * 100, max(n_save // 4, 33)
    )
    dtype = v0.dtype
    scale = _length(pair, p0, v0) / (v0.shape[0] - 1)
    lr = jnp.asarray(lr, dtype) * jnp.maximum(scale, 1e-3)
    v = _optimise(problem, v0, steps, lr, mu0, mu1, delta, lm_steps)
    layout = (("shortened", v.shape[0]),)
    new = _lifted_plan(pair, p0, pf, v, layout, None, options)
    # The input re-lifted on the same time axis (length-timed), for a fair choice.
    old_in = _inside(problem, plan.trajectory)
    new_in = _inside(problem, new.trajectory)
    new_ok = (new.result == RESULTS.successful) & new_in
    if shorten_length:
        new_ok = new_ok & ((new.length <= plan.length) | ~old_in)
    if shorten_length:
        take = new_ok
    else:  # regions only: re-plan only an input that fails or leaves a region
        take = new_ok & ~((plan.result == RESULTS.successful) & old_in)
    failed_region = ~take & ~old_in
    result = RESULTS.where(
        failed_region & (plan.result == RESULTS.successful),
        RESULTS.region_unreachable,
        plan.result,
    )
    kept = eqx.tree_at(lambda p: p.result, plan, result)
    return new, kept, take


def _settings(plan, steps, learning_rate, tol, rtol, atol, n_save, max_steps, ball):
    dtype = plan.trajectory.states.dtype
    t = _tols(dtype)
    n = plan.trajectory.ts.shape[-1] if n_save is None else int(n_save)
    options = (
        t["rtol"] if rtol is None else float(rtol),
        t["atol"] if atol is None else float(atol),
        t["tol"] if tol is None else float(tol),
        n,
        int(max_steps),
    )
    if steps is None:
        steps = 1500 if ball else 150
    if not (isinstance(steps, (int, np.integer)) and steps >= 1):
        raise ValueError(f"shorten: `steps` must be an int >= 1, got {steps!r}.")
    if learning_rate is not None:
        check_real_scalar("shorten", "learning_rate", learning_rate, True)
    lr = 0.05 if learning_rate is None else float(learning_rate)
    return int(steps), lr, options


def shorten(
    pair: ContactPair,
    plan: Plan,
    *,
    region1: Any = None,
    region2: Any = None,
    steps: int | None = None,
    learning_rate: float | None = None,
    tol: float | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    n_save: int | None = None,
    max_steps: int = 16384,
    throw: bool = False,
) -> Plan:
    """A shorter rolling path with the same ends as `plan` (and, with regions, one
    whose contact points stay inside them), by gradient-based post-optimisation of
    the plan's obj2 polyline (see the module docstring for the objective).

    **Arguments:**

    - `pair`, `plan`: the pair and a `jr.Plan` for it (from `jr.plan`, or a batch
      from `jr.plan_many`: each plan is shortened, one vmapped program).
    - `region1`, `region2`: regions (`jr.ChartBox`, `jr.SurfaceBall`) of obj1 and
      obj2 that every contact point of the path must stay in (None: no limit).
    - `steps`: Adam steps (default 1500 for a ball on the plane, whose rolls are in
      closed form, 150 through the lift for other pairs); `learning_rate`: Adam's
      initial step, relative to the mean segment length (default 0.05). Both are
      arrays of the compiled program: another schedule compiles nothing new.
    - `tol`, `rtol`, `atol`, `n_save`, `max_steps`: as for `jr.plan` (the end is
      re-converged to `tol`, default 1e-9 in float64; `n_save` defaults to the
      input's number of samples).
    - `throw`: raise `jr.JaxrollError` if the result is not converged.

    **Returns:** a `jr.Plan` with one segment of role "shortened", when it reaches
    the target to `tol`, is not longer than `plan` and (with regions) stays inside
    them at every sample; otherwise `plan` itself, with `RESULTS.region_unreachable`
    (status "region_unreachable") if it leaves a region.

    **Example:**

        pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
        p = jr.plan(pair, jnp.zeros(5), jnp.array([0.5, 1.0, 2.0, -1.0, 0.3]))
        short = jr.shorten(pair, p)  # short.length < p.length, short.error <= 1e-9
    """
    if not isinstance(pair, ContactPair):
        raise TypeError(
            f"shorten: `pair` must be a jr.ContactPair, got {type(pair).__name__}."
        )
    if not isinstance(plan, Plan):
        raise TypeError(
            f"shorten: `plan` must be a jr.Plan, got {type(plan).__name__}."
        )
    return _post(
        pair, plan, region1, region2, True, steps, learning_rate, tol, rtol, atol,
        n_save, max_steps, throw,
    )  # fmt: skip


def _post(
    pair, plan, region1, region2, shorten_length, steps, learning_rate, tol, rtol,
    atol, n_save, max_steps, throw,
):  # fmt: skip
    """`shorten` (`shorten_length=True`) or region enforcement alone (False: the
    plan is re-optimised only where it leaves a region)."""
    region1 = check_region(region1, "region1")
    region2 = check_region(region2, "region2")
    if pair.is_disk:
        raise ValueError(
            "shorten: regions and shortening are for pairs of surfaces; jr.Disk "
            "plans are already short (turn, roll straight, one circle, turn)."
        )
    if not plan.segments:
        return plan
    batched = plan.trajectory.states.ndim == 3
    if not shorten_length and bool(
        np.all(np.asarray(_already_inside(pair, plan, region1, region2, batched)))
    ):
        # Regions only, and every plan converged inside them: nothing to re-plan
        # (and the optimisation's large program is neither traced nor compiled).
        return plan
    steps, lr, options = _settings(
        plan, steps, learning_rate, tol, rtol, atol, n_save, max_steps,
        _is_ball_plane(pair),
    )  # fmt: skip
    settings = (1.0, 1e5, 0.01, 60, bool(shorten_length), options)
    steps = jnp.asarray(steps, jnp.int32)
    lr = jnp.asarray(lr, plan.trajectory.states.dtype)
    if batched:
        new, kept, take = eqx.filter_vmap(
            lambda p: _shorten_one(pair, p, region1, region2, settings, steps, lr)
        )(plan)
    else:
        new, kept, take = _shorten_one(
            pair, plan, region1, region2, settings, steps, lr
        )
    take_np = np.asarray(take)
    if not batched:
        out = new if bool(take_np) else kept
        return raise_if_failed(out, out.result, "shorten: ", throw)
    if not take_np.any():
        return raise_if_failed(kept, kept.result, "shorten: ", throw)
    # One structure per batch: the path as one "shortened" segment (the same
    # vertex count as the input's), arrays chosen per element.
    kept = eqx.tree_at(
        lambda p: p.segments,
        kept,
        (Segment("shortened", eqx.filter_vmap(Polyline)(plan_vertices(kept)), "obj2"),),
    )
    flag = jnp.asarray(take_np)

    def choose(x, y):
        if not eqx.is_array(x):
            return x
        return jnp.where(flag.reshape(flag.shape + (1,) * (x.ndim - 1)), x, y)

    out = jax.tree_util.tree_map(choose, new, kept)
    return raise_if_failed(out, out.result, "shorten: ", throw)
