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

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array

from .._checks import config_error
from .._contact import Config, ContactPair, as_config
from .._geometry import local_geometry
from .._misc import rotation_residual, safe_norm
from .._results import RESULTS
from .._surface import Plane, Sphere
from .._types import Plan, Segment
from ._ball_plan import ball_plan_polylines, split_vertices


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
        raise ValueError(
            f"plan: `{name}`: {msgs.get(status, 'invalid configuration')}."
        )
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
        Segment(role, curves.Polyline(v), "obj2")
        for role, v in split_vertices(vertices)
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
    if p0s.coords.ndim != 2 or p0s.coords.shape != pfs.coords.shape:
        raise ValueError(
            "plan_many: `p0s` and `pfs` must be batches of the same size, shape "
            f"(B, 5), got {p0s.coords.shape} and {pfs.coords.shape}."
        )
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
    """Smooth chart-free residual (7,): obj1's contact point minus the target's (in
    obj1's body frame), the skew part of the relative rotation `D = R R_f^T` and
    `(tr D - 3) / 2`. Zero exactly at the target (the skew part alone would also
    vanish at rotations by pi)."""
    _, c1, _, _ = pair.contact_frames(p)
    w = rotation_residual(pair.pose(p, check=False)[:3, :3], pf_rot)
    return jnp.concatenate([c1 - pf_point, w])


def _refine_polyline(
    pair, p0, pf, vertices, free, *, rtol, atol, max_steps, n_iter, forward=False
):
    """Levenberg-Marquardt (optimistix) over the free vertices of a plane-chart
    polyline on obj2, through `jr.lift`, so that the lift ends at `pf`. Returns the
    refined vertices and the final residual norm."""
    curves = _curves()
    _, pf_point, _, _ = pair.contact_frames(pf)
    pf_rot = pair.pose(pf, check=False)[:3, :3]

    def residual(x, args):
        v = vertices.at[free].set(x.reshape(-1, 2))
        traj = _lift(
            pair,
            p0,
            curves.Polyline(v),
            on="obj2",
            rtol=rtol,
            atol=atol,
            n_save=2,
            max_steps=max_steps,
            adjoint=diffrax.ForwardMode() if forward else None,
            throw=False,
        )
        r = _pose_residual(pair, traj.final, pf_point, pf_rot)
        # A failed lift (max steps, left every chart) is far from any solution.
        return jnp.where(traj.result == RESULTS.successful, r, 1e3)

    x0 = vertices[free].reshape(-1)
    sol = optx.least_squares(
        residual,
        optx.LevenbergMarquardt(rtol=1e-10, atol=1e-11),
        x0,
        # Forward-mode Jacobians for few parameters (shooting's 8, against 7
        # residuals: a little cheaper than 7 reverse passes through the lift and
        # no checkpointing), reverse mode for the flat planner's 38.
        options=dict(jac="fwd" if forward else "bwd"),
        max_steps=n_iter,
        throw=False,
    )
    v = vertices.at[free].set(sol.value.reshape(-1, 2))
    return v, safe_norm(residual(sol.value, None))


_REFINE_MAX_STEPS = 1024


def _refine_batch(opts, free, n_iter):
    """jit(vmap) of `_refine_polyline` over candidate polylines, cached per options."""
    key = (
        "refine",
        tuple(sorted(opts.items())),
        tuple(np.asarray(free).tolist()),
        n_iter,
    )
    if key not in _JIT:
        ref_opts = dict(
            rtol=opts["rtol"] * 100,
            atol=opts["atol"] * 100,
            # A candidate polyline needs tens of steps per segment; one that needs
            # thousands (grazing a chart's pole) is a bad candidate, and letting it
            # run to the final lift's budget made some plans take minutes.
            max_steps=min(opts["max_steps"], _REFINE_MAX_STEPS),
        )

        forward = 2 * len(free) <= 12

        @eqx.filter_jit
        def fn(pair, p0, pf, cands):
            return jax.vmap(
                lambda v: _refine_polyline(
                    pair,
                    p0,
                    pf,
                    v,
                    jnp.asarray(free),
                    n_iter=n_iter,
                    forward=forward,
                    **ref_opts,
                )
            )(cands)

        _JIT[key] = fn
    return _JIT[key]


def _search_rounds(pair, p0, pf, make_candidates, free, opts, rounds, n_iter):
    """Refine batches of candidates (one vmapped call per round) until one reaches
    the target: returns the best vertices and its residual."""
    fn = _refine_batch(opts, free, n_iter)
    best_v, best_r = None, np.inf
    for k in range(rounds):
        vs, res = fn(pair, p0, pf, make_candidates(k))
        res = np.where(np.isfinite(np.asarray(res)), np.asarray(res), np.inf)
        i = int(np.argmin(res))
        if res[i] < best_r:
            best_v, best_r = vs[i], float(res[i])
        if best_r <= opts["tol"] * 1e-2:
            break
    return best_v, best_r


@eqx.filter_jit
def _equivalent_ball_candidates(pair, p0, pf, radii):
    """Algorithm 4.1's polylines for balls of the given radii, with p0 and pf carried
    to each ball through the direction of obj1's outward normal. Module-level and
    jitted on its arguments, so it compiles once per pair structure."""
    obj1 = pair.obj1

    def candidate(radius):
        ball = ContactPair(Sphere(radius), Plane())

        def on_ball(p):
            g = local_geometry(obj1, p.u1, p.chart1)
            sph = ball.obj1
            c, q = sph.best_chart(sph.inverse(g.normal * radius, 0), 0)
            G1 = local_geometry(sph, q, c).frame
            # keep the angle between obj1's x axis and the plane's x axis
            ang = jnp.arctan2(jnp.dot(g.x, G1[:, 1]), jnp.dot(g.x, G1[:, 0]))
            coords = jnp.concatenate([q, p.u2, (p.psi - ang)[None]])
            return Config(coords, jnp.stack([c, p.charts[1]]))

        v, _ = ball_plan_polylines(ball, on_ball(p0), on_ball(pf))
        return v

    return jax.vmap(candidate)(radii)


def _flat_plan(pair, p0, pf, opts, seed, restarts):
    """Convex obj1 on the plane: Algorithm 4.1's three steps. Step 1 is the straight
    plane segment; Steps 2 and 3 (bracket loops and holonomy loop, closed in the
    plane) start from the ball's exact plan for spheres with radii around obj1's
    radii of curvature (the middle radius alone first, then `restarts` per vmapped
    call) and are refined together by Levenberg-Marquardt through `jr.lift` over
    their vertices."""
    obj1 = pair.obj1
    dtype = p0.coords.dtype
    k0 = local_geometry(obj1, p0.u1, p0.chart1).mean_curvature
    kf = local_geometry(obj1, pf.u1, pf.chart1).mean_curvature
    r_mid = float(2.0 / (abs(float(k0)) + abs(float(kf))))
    rng = np.random.default_rng(seed)

    def make(k):
        # Round 0 refines the middle radius alone: it usually converges, and a lone
        # candidate is ~4x cheaper than a vmapped batch (whose Levenberg-Marquardt
        # loop runs until its slowest member stops).
        if k == 0:
            scales = np.ones(1)
        elif k == 1:
            scales = np.exp(np.linspace(-0.3, 0.3, restarts))
        else:
            scales = np.exp(rng.normal(0.0, 0.4, restarts))
        return _equivalent_ball_candidates(
            pair, p0, pf, jnp.asarray(r_mid * scales, dtype)
        )

    n = 22
    free = np.arange(2, n - 1)
    v, _ = _search_rounds(pair, p0, pf, make, free, opts, rounds=5, n_iter=40)
    return _trajectory_plan(pair, p0, pf, v, opts)


def _trajectory_plan(pair, p0, pf, v, opts, roles=None):
    curves = _curves()
    if roles is None:
        pieces = split_vertices(v)
    else:
        pieces = roles
    segments = tuple(Segment(r, curves.Polyline(piece), "obj2") for r, piece in pieces)
    fn = _cached(
        "traj",
        tuple(sorted(opts.items())),
        lambda: eqx.filter_jit(
            lambda pair, p0, v: _lift(
                pair,
                p0,
                curves.Polyline(v),
                on="obj2",
                rtol=opts["rtol"],
                atol=opts["atol"],
                n_save=opts["n_save"],
                max_steps=opts["max_steps"],
                throw=False,
            )
        ),
    )
    traj = fn(pair, p0, v)
    return _finish(pair, p0, pf, traj, segments, traj.rolled_length, opts["tol"])


# ----------------------------------------------------------------- any pair


def _shooting_plan(pair, p0, pf, opts, seed, restarts, n_vertices):
    """Shooting for any pair: polylines in obj2's chart (p0's) from u2^0 to u2^f (so
    u2 ends exactly at the target) with `n_vertices` free interior vertices, started
    from random perturbations of the straight segment (one alone first, then
    `restarts` per vmapped call), refined by Levenberg-Marquardt through `jr.lift`;
    rounds until one converges."""
    dtype = p0.coords.dtype
    chart2 = int(p0.chart2)
    a = p0.u2
    if int(pf.chart2) == chart2:
        b = pf.u2
    else:
        b = pair.obj2.transition(pf.u2, int(pf.chart2), chart2)
    k = n_vertices
    ts = jnp.linspace(0.0, 1.0, k + 2, dtype=dtype)
    straight = a[None, :] + ts[:, None] * (b - a)[None, :]
    lo, hi = pair.obj2.domain(chart2)
    span = min(1.0, 0.2 * min(hi[0] - lo[0], hi[1] - lo[1]))
    lo_a, hi_a = jnp.asarray(lo, dtype) + 0.05, jnp.asarray(hi, dtype) - 0.05

    def make(r):
        # Round 0: one candidate alone (cheaper than a batch, see `_flat_plan`);
        # then batches of `restarts`.
        key = jax.random.fold_in(jax.random.PRNGKey(seed), r)
        size = 1 if r == 0 else restarts
        noise = span * jax.random.normal(key, (size, k + 2, 2), dtype)
        noise = noise.at[:, 0].set(0.0).at[:, -1].set(0.0)
        cands = jnp.clip(straight[None] + noise, lo_a[None, None], hi_a[None, None])
        return cands.at[:, 0].set(a).at[:, -1].set(b)

    free = np.arange(1, k + 1)
    v, _ = _search_rounds(pair, p0, pf, make, free, opts, rounds=7, n_iter=60)
    return _trajectory_plan(pair, p0, pf, v, opts, roles=[("shooting", v)])


def _unreachable_plan(pair, p0, pf, opts, detail):
    fn = _cached(
        "still",
        (),
        lambda: eqx.filter_jit(
            lambda pair, p0: _lift(
                pair, p0, lambda t: p0.u2 + 0 * t, on="obj2", n_save=2, throw=False
            )
        ),
    )
    traj = fn(pair, p0)
    return Plan(
        result=RESULTS.unreachable,
        error=config_error(pair, p0, pf),
        trajectory=traj,
        segments=(),
        length=jnp.zeros((), p0.coords.dtype),
        p0=p0,
        pf=pf,
        detail=detail,
    )


def plan(
    pair: ContactPair,
    p0: Any,
    pf: Any,
    *,
    seed: int = 0,
    restarts: int = 4,
    n_vertices: int = 4,
    **kwargs,
) -> Plan:
    """A rolling path from `p0` to `pf` (the paper's Problem 2, MATH.md section 7).

    **Arguments:**
    - `pair`: a `jr.ContactPair`.
    - `p0`, `pf`: configurations (`jr.Config`, or length-5 arrays meaning charts
      (0, 0)).
    - `seed`: seed of the random restarts (plans are deterministic for a seed).
    - `restarts`: candidates refined in parallel per round (non-ball planners; the
      first round refines a single candidate, which usually converges, and the
      batched rounds run only if it does not).
    - `n_vertices`: free vertices of the shooting polylines (any-pair planner).
    - `rtol`, `atol`: lift tolerances; `tol`: accepted final error (default 1e-9 in
      float64, 1e-3 in float32); `n_save`: trajectory samples (default 801);
      `max_steps`.

    **Returns:** a `jr.Plan`; `plan.status` is "converged", "unreachable" or
    "failed". Raises `ValueError` for a bad start or target (NaN, outside every
    chart, singular).

    **Example:**

        pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
        result = jr.plan(pair, jnp.zeros(5), jnp.array([0.5, 1.0, 2.0, -1.0, 0.3]))
        result.status, result.error
    """
    if not isinstance(pair, ContactPair):
        raise TypeError(
            f"plan: `pair` must be a jr.ContactPair, got {type(pair).__name__}."
        )
    if pair.is_disk:
        raise ValueError("plan: planning for jr.Disk is not supported; use jr.lift.")
    p0 = _validate(pair, p0, "p0")
    pf = _validate(pair, pf, "pf")
    opts = _options(p0.coords.dtype, kwargs)
    if isinstance(pair.obj2, Plane) and isinstance(pair.obj1, Sphere):
        return _jit_ball(opts)(pair, p0, pf)
    if isinstance(pair.obj2, Plane):
        return _flat_plan(pair, p0, pf, opts, seed, restarts)
    return _any_pair(pair, p0, pf, opts, seed, restarts, n_vertices)


_JIT = {}


def _cached(name, key, make):
    full = (name,) + tuple(key)
    if full not in _JIT:
        _JIT[full] = make()
    return _JIT[full]


def _jit_ball(opts):
    return _cached(
        "ball",
        tuple(sorted(opts.items())),
        lambda: eqx.filter_jit(lambda pair, a, b: _ball_plan(pair, a, b, **opts)),
    )


def _any_pair(pair, p0, pf, opts, seed, restarts, n_vertices):
    from .._reach import reachability

    report = reachability(pair, p0, pf)
    if not report.reachable:
        return _unreachable_plan(pair, p0, pf, opts, f"({report})")
    return _shooting_plan(pair, p0, pf, opts, seed, restarts, n_vertices)
