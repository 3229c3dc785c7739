"""`jr.plan`: rolling paths between two contact configurations (MATH.md section 7).

Three planners, chosen from the pair:

- ball on the plane: Algorithm 4.1 exactly (`_ball_plan.py`);
- any convex obj1 on the plane: the same three steps, Steps 2 and 3 found together
  by batched search and Levenberg-Marquardt refinement over closed plane loops,
  started from the ball's plan for spheres of several radii;
- any pair: shooting over plane-chart polylines on obj2 ending at u2^f, with many
  restarts in parallel (vmap) and Levenberg-Marquardt refinement, after the
  controllability report has said the target is on the reachable leaf.
"""

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array

from .._contact import Config, ContactPair, as_config
from .._misc import safe_norm
from .._results import RESULTS
from .._surface import Plane, Sphere
from ._ball_plan import ball_plan_polylines, split_vertices
from ._types import Plan, Segment, config_error


def _curves():
    from .. import curves

    return curves


def _lift(*args, **kwargs):
    from .._lift import lift

    return lift(*args, **kwargs)


def _tols(dtype):
    if dtype == jnp.float64:
        return dict(rtol=1e-12, atol=1e-12, tol=1e-9)
    return dict(rtol=1e-6, atol=1e-6, tol=1e-3)


def _validate(pair: ContactPair, p, name: str) -> Config:
    """Trace-time and value checks of a start or target (clear errors, not NaN)."""
    try:
        p = as_config(p, pair.dim)
    except ValueError as e:
        raise ValueError(f"plan: `{name}`: {e}") from None
    if isinstance(p.coords, jax.core.Tracer):
        return p
    coords = np.asarray(p.coords)
    if not np.all(np.isfinite(coords)):
        raise ValueError(f"plan: `{name}` contains NaN or inf: {coords.tolist()}.")
    if pair.is_disk:
        return p
    charts = np.asarray(p.charts)
    for obj, q, c, label in (
        (pair.obj1, p.u1, charts[0], "obj1"),
        (pair.obj2, p.u2, charts[1], "obj2"),
    ):
        if not 0 <= c < obj.num_charts:
            raise ValueError(
                f"plan: `{name}` names chart {c} of {label}, which has charts "
                f"0..{obj.num_charts - 1}."
            )
        if not bool(obj.in_domain(q, int(c))):
            lo, hi = obj.domain(int(c))
            raise ValueError(
                f"plan: `{name}`'s contact point on {label} is outside its chart "
                f"{c} (domain {lo} < q < {hi}, got q = {np.asarray(q).tolist()}). "
                "Give a point inside a chart of the surface's atlas."
            )
    status = int(pair.status(p))
    if status != 0:
        msgs = {
            3: "a chart is singular at its contact point; use another chart",
            4: "the relative curvature is singular there",
        }
        raise ValueError(f"plan: `{name}`: {msgs.get(status, 'invalid configuration')}.")
    return p


def _polyline_length(vertices: Array) -> Array:
    return jnp.sum(safe_norm(jnp.diff(vertices, axis=0)))


def _finish(pair, p0, pf, traj, segments, length, tol, detail="") -> Plan:
    err = config_error(pair, traj.final, pf)
    ok = (traj.result == RESULTS.successful) & (err <= tol)
    result = RESULTS.where(
        traj.result == RESULTS.successful,
        RESULTS.where(ok, RESULTS.successful, RESULTS.no_convergence),
        traj.result,
    )
    return Plan(
        result=result,
        error=err,
        trajectory=traj,
        segments=segments,
        length=length,
        p0=p0,
        pf=pf,
        detail=detail,
    )


# ------------------------------------------------------------- ball on plane


def _ball_plan(pair, p0, pf, *, rtol, atol, tol, n_save, max_steps, **_):
    vertices, _predicted = ball_plan_polylines(pair, p0, pf)
    curves = _curves()
    segments = tuple(
        Segment(role, curves.Polyline(v), "obj2") for role, v in split_vertices(vertices)
    )
    traj = _lift(
        pair,
        p0,
        curves.Polyline(vertices),
        on="obj2",
        rtol=rtol,
        atol=atol,
        n_save=n_save,
        max_steps=max_steps,
        throw=False,
    )
    return _finish(pair, p0, pf, traj, segments, _polyline_length(vertices), tol)


def plan_many(pair: ContactPair, p0s, pfs, **kwargs) -> Plan:
    """Batched `plan` for a ball on the plane: `p0s`, `pfs` of shape (B, 5) (or
    batched `Config`s). One jit-compiled, vmapped program; returns a `Plan` whose
    array fields have a leading batch axis (`result`, `error`, `length`,
    `trajectory`, ...)."""
    if not (isinstance(pair.obj1, Sphere) and isinstance(pair.obj2, Plane)):
        raise ValueError(
            "plan_many: batched planning is for a ball (jr.Sphere) on jr.Plane(); "
            "for other pairs call jr.plan for each target."
        )
    p0s = p0s if isinstance(p0s, Config) else jax.vmap(Config)(jnp.asarray(p0s))
    pfs = pfs if isinstance(pfs, Config) else jax.vmap(Config)(jnp.asarray(pfs))
    opts = _options(p0s.coords.dtype, kwargs)
    fn = _batched_ball(opts)
    return fn(pair, p0s, pfs)


_BATCHED = {}


def _batched_ball(opts):
    key = tuple(sorted(opts.items()))
    if key not in _BATCHED:

        @eqx.filter_jit
        def fn(pair, p0s, pfs):
            return jax.vmap(lambda a, b: _ball_plan(pair, a, b, **opts))(p0s, pfs)

        _BATCHED[key] = fn
    return _BATCHED[key]


def _options(dtype, kwargs):
    t = _tols(dtype)
    opts = dict(
        rtol=kwargs.pop("rtol", t["rtol"]),
        atol=kwargs.pop("atol", t["atol"]),
        tol=kwargs.pop("tol", t["tol"]),
        n_save=kwargs.pop("n_save", 801),
        max_steps=kwargs.pop("max_steps", 16384),
    )
    if kwargs:
        raise TypeError(f"plan: unknown keyword arguments {sorted(kwargs)}.")
    return opts


# ------------------------------------------------------ flat obj2, convex obj1


def _pose_residual(pair, p, pf_point, pf_rot):
    """Smooth chart-free residual (6,): obj1 contact point minus target's, and the
    skew part of the relative rotation (zero at the target; LM never sits at the
    spurious zero at angle pi since the final error is checked too)."""
    F1, c1, F2, c2 = pair.contact_frames(p)
    R = pair.pose(p, check=False)[:3, :3]
    D = R @ pf_rot.T
    w = 0.5 * jnp.stack([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]])
    return jnp.concatenate([c1 - pf_point, w])


def _refine_polyline(
    pair, p0, pf, vertices, free, *, rtol, atol, max_steps, restarts_key, n_iter
):
    """Levenberg-Marquardt over the free vertices of a plane-chart polyline on obj2
    (its first and last vertices fixed) so that the lift ends at pf."""
    curves = _curves()
    _, pf_point, _, _ = pair.contact_frames(pf)
    pf_rot = pair.pose(pf, check=False)[:3, :3]
    fixed = vertices

    def residual(x, args):
        v = fixed.at[free].set(x.reshape(-1, 2))
        traj = _lift(
            pair,
            p0,
            curves.Polyline(v),
            on="obj2",
            rtol=rtol,
            atol=atol,
            n_save=2,
            max_steps=max_steps,
            throw=False,
        )
        return _pose_residual(pair, traj.final, pf_point, pf_rot)

    x0 = vertices[free].reshape(-1)
    sol = optx.least_squares(
        residual,
        optx.LevenbergMarquardt(rtol=1e-13, atol=1e-13),
        x0,
        options=dict(jac="bwd"),
        max_steps=n_iter,
        throw=False,
    )
    v = fixed.at[free].set(sol.value.reshape(-1, 2))
    r = residual(sol.value, None)
    return v, safe_norm(r)


def _flat_plan(pair, p0, pf, *, rtol, atol, tol, n_save, max_steps, seed, restarts):
    """Convex obj1 on the plane: the ball's Algorithm 4.1 for spheres of several
    radii gives candidate polylines (Step 1, bracket loops, holonomy loop); all are
    refined at once (vmap) by Levenberg-Marquardt through `jr.lift` over the
    vertices of Steps 2 and 3 (Step 1's segment and the closing at u2^f fixed)."""
    obj1 = pair.obj1
    dtype = p0.coords.dtype
    # Radii of curvature at the two contact points set the candidate spheres.
    from .._geometry import local_geometry

    k0 = local_geometry(obj1, p0.u1, p0.chart1).mean_curvature
    kf = local_geometry(obj1, pf.u1, pf.chart1).mean_curvature
    r_mid = 2.0 / (jnp.abs(k0) + jnp.abs(kf))
    key = jax.random.PRNGKey(seed)
    scales = jnp.exp(jnp.linspace(-0.4, 0.4, restarts, dtype=dtype))
    scales = scales * jnp.exp(0.05 * jax.random.normal(key, (restarts,), dtype))
    radii = r_mid * scales

    def candidate(radius):
        ball = ContactPair(Sphere(radius), Plane())
        # Express p0, pf on the sphere through the direction of obj1's normal.
        def on_ball(p):
            n = local_geometry(obj1, p.u1, p.chart1).normal
            sph = ball.obj1
            q = sph.inverse(n * radius, 0)
            c, q = sph.best_chart(q, 0)
            F1 = local_geometry(obj1, p.u1, p.chart1).frame
            G1 = local_geometry(sph, q, c).frame
            # Same psi relative to the x axes: rotate by the frame angle.
            ang = jnp.arctan2(jnp.dot(F1[:, 0], G1[:, 1]), jnp.dot(F1[:, 0], G1[:, 0]))
            coords = jnp.concatenate([q, p.u2, (p.psi - ang)[None]])
            return Config(coords, jnp.stack([c, p.charts[1]]))

        v, _ = ball_plan_polylines(ball, on_ball(p0), on_ball(pf))
        return v

    cands = jax.vmap(candidate)(radii)
    n = cands.shape[1]
    free = jnp.arange(2, n - 1)

    def refine(v):
        return _refine_polyline(
            pair,
            p0,
            pf,
            v,
            free,
            rtol=rtol * 100,
            atol=atol * 100,
            max_steps=max_steps,
            restarts_key=None,
            n_iter=60,
        )

    vs, res = jax.vmap(refine)(cands)
    best = jnp.argmin(jnp.where(jnp.isfinite(res), res, jnp.inf))
    v = vs[best]
    return _trajectory_plan(pair, p0, pf, v, rtol, atol, tol, n_save, max_steps)


def _trajectory_plan(pair, p0, pf, v, rtol, atol, tol, n_save, max_steps, roles=None):
    curves = _curves()
    if roles is None:
        segments = tuple(
            Segment(role, curves.Polyline(piece), "obj2")
            for role, piece in split_vertices(v)
        )
    else:
        segments = tuple(Segment(r, curves.Polyline(piece), "obj2") for r, piece in roles)
    traj = _lift(
        pair,
        p0,
        curves.Polyline(v),
        on="obj2",
        rtol=rtol,
        atol=atol,
        n_save=n_save,
        max_steps=max_steps,
        throw=False,
    )
    return _finish(pair, p0, pf, traj, segments, _path_length(pair, traj))


def _path_length(pair, traj):
    return traj.rolled_length


# ----------------------------------------------------------------- any pair


def _shooting_plan(
    pair, p0, pf, *, rtol, atol, tol, n_save, max_steps, seed, restarts, n_vertices,
    chart2,
):
    """Shooting: polylines in obj2's chart from u2^0 to u2^f (u2 then ends exactly
    at the target) with `n_vertices` free interior vertices, started from random
    perturbations of the straight segment, all refined at once (vmap) by
    Levenberg-Marquardt through `jr.lift`; the best is kept."""
    dtype = p0.coords.dtype
    a = p0.u2
    b = jnp.where(
        p0.chart2 == pf.chart2,
        pf.u2,
        pair.obj2.transition(pf.u2, pf.chart2, p0.chart2),
    )
    k = n_vertices
    ts = jnp.linspace(0.0, 1.0, k + 2, dtype=dtype)
    straight = a + ts[:, None] * (b - a)
    key = jax.random.PRNGKey(seed)
    lo, hi = pair.obj2.domain(chart2)
    span = min(1.0, 0.25 * min(hi[0] - lo[0], hi[1] - lo[1]))
    noise = span * jax.random.normal(key, (restarts, k + 2, 2), dtype)
    noise = noise.at[:, 0].set(0.0).at[:, -1].set(0.0)
    cands = straight + noise
    lo_a, hi_a = jnp.asarray(lo, dtype), jnp.asarray(hi, dtype)
    margin = 0.05
    cands = jnp.clip(cands, lo_a + margin, hi_a - margin)
    free = jnp.arange(1, k + 1)
    pf_b = pf

    def refine(v):
        return _refine_polyline(
            pair,
            p0,
            pf_b,
            v,
            free,
            rtol=rtol * 100,
            atol=atol * 100,
            max_steps=max_steps,
            restarts_key=None,
            n_iter=80,
        )

    vs, res = jax.vmap(refine)(cands)
    best = jnp.argmin(jnp.where(jnp.isfinite(res), res, jnp.inf))
    v = vs[best]
    roles = [("shooting", v)]
    return _trajectory_plan(pair, p0, pf, v, rtol, atol, tol, n_save, max_steps, roles)


def plan(
    pair: ContactPair,
    p0: Any,
    pf: Any,
    *,
    seed: int = 0,
    restarts: int = 16,
    n_vertices: int = 4,
    **kwargs,
) -> Plan:
    """A rolling path from `p0` to `pf` (the paper's Problem 2, MATH.md section 7).

    **Arguments:**
    - `pair`: a `jr.ContactPair`.
    - `p0`, `pf`: configurations (`jr.Config`, or length-5 arrays meaning charts
      (0, 0)).
    - `seed`: seed of the random restarts (plans are deterministic for a seed).
    - `restarts`: number of candidates refined in parallel (non-ball planners).
    - `n_vertices`: free vertices of the shooting polylines (any-pair planner).
    - `rtol`, `atol`: lift tolerances; `tol`: accepted final error (default 1e-9 in
      float64, 1e-3 in float32); `n_save`: trajectory samples; `max_steps`.

    **Returns:** a `jr.Plan`; `plan.status` is "converged", "unreachable" or
    "failed". Raises `ValueError` for a bad start or target (NaN, outside every
    chart, singular).

    **Example:**

        pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
        result = jr.plan(pair, jnp.zeros(5), jnp.array([0.5, 1.0, 2.0, -1.0, 0.3]))
        result.status, result.error
    """
    if not isinstance(pair, ContactPair):
        raise TypeError(f"plan: `pair` must be a jr.ContactPair, got {type(pair).__name__}.")
    p0 = _validate(pair, p0, "p0")
    pf = _validate(pair, pf, "pf")
    opts = _options(p0.coords.dtype, kwargs)
    if pair.is_disk:
        raise ValueError("plan: planning for jr.Disk is not supported; use jr.lift.")
    if isinstance(pair.obj2, Plane) and isinstance(pair.obj1, Sphere):
        return _jit_ball(opts)(pair, p0, pf)
    if isinstance(pair.obj2, Plane):
        return _jit_flat(opts, seed, restarts)(pair, p0, pf)
    return _any_pair(pair, p0, pf, opts, seed, restarts, n_vertices)


_JIT = {}


def _cached(name, key, make):
    full = (name,) + key
    if full not in _JIT:
        _JIT[full] = make()
    return _JIT[full]


def _jit_ball(opts):
    key = tuple(sorted(opts.items()))
    return _cached(
        "ball", key, lambda: eqx.filter_jit(lambda pair, a, b: _ball_plan(pair, a, b, **opts))
    )


def _jit_flat(opts, seed, restarts):
    key = tuple(sorted(opts.items())) + (seed, restarts)
    return _cached(
        "flat",
        key,
        lambda: eqx.filter_jit(
            lambda pair, a, b: _flat_plan(pair, a, b, seed=seed, restarts=restarts, **opts)
        ),
    )


def _any_pair(pair, p0, pf, opts, seed, restarts, n_vertices):
    from .. import _lie

    reach = _lie.reachable(pair, p0, pf) if hasattr(_lie, "reachable") else None
    if reach is not None and not bool(reach.reachable):
        traj = _lift(
            pair, p0, lambda t: p0.u2 + 0 * t, on="obj2", n_save=2, throw=False
        )
        return Plan(
            result=RESULTS.unreachable,
            error=config_error(pair, p0, pf),
            trajectory=traj,
            segments=(),
            length=jnp.zeros((), p0.coords.dtype),
            p0=p0,
            pf=pf,
            detail=f"({reach.summary})",
        )
    chart2 = int(p0.chart2)
    key = tuple(sorted(opts.items())) + (seed, restarts, n_vertices, chart2)
    fn = _cached(
        "any",
        key,
        lambda: eqx.filter_jit(
            lambda pair, a, b: _shooting_plan(
                pair,
                a,
                b,
                seed=seed,
                restarts=restarts,
                n_vertices=n_vertices,
                chart2=chart2,
                **opts,
            )
        ),
    )
    return fn(pair, p0, pf)

