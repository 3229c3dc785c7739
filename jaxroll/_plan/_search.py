"""Polyline refinement through the lift: the search machinery of the convex-on-plane
and shooting planners (docs/math.md section 7, Step 3's "lift many candidates, keep the
best, refine").

A candidate is a plane-chart polyline on obj2; its free vertices are refined by
Levenberg-Marquardt (optimistix) through `jr.lift` until the lift ends at the target,
a batch of candidates per call. Every program here is a module-level
`eqx.filter_jit` whose options are static arguments, so it compiles once per pair
structure and options (a pair's array fields, e.g. an ellipsoid's axes, are traced).
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array

from .._contact import Config, ContactPair
from .._curves import Polyline
from .._lift import chart_end_config, lift
from .._lsq import final_residual, jacobian_jvp
from .._misc import rotation_residual, safe_norm
from .._results import RESULTS
from .._rotation_lift import rotation_end_pose, rotation_route_reason
from .._stored import one_shot_program, stored_program
from .._surface import Plane, Sphere
from ._ball_plan import ball_plan_polylines

# A candidate polyline needs tens of steps per segment; one that needs thousands
# (grazing a chart's pole) is a bad candidate, and letting it run to the final
# lift's budget made some plans take minutes.
REFINE_MAX_STEPS = 1024


def pose_residual(pair, p, pf_point, pf_rot):
    """Smooth chart-free residual (7,): obj1's contact point minus the target's (in
    obj1's body frame), the skew part of the relative rotation `D = R R_f^T` and
    `(tr D - 3) / 2`. Zero exactly at the target (the skew part alone would also
    vanish at rotations by pi)."""
    _, c1, _, _ = pair.contact_frames(p)
    w = rotation_residual(pair.pose(p, check=False)[:3, :3], pf_rot)
    return jnp.concatenate([c1 - pf_point, w])


def refine_polyline(pair, p0, pf, vertices, free, *, rtol, atol, max_steps, n_iter):
    """Levenberg-Marquardt (optimistix) over the free vertices of a plane-chart
    polyline on obj2 so that rolling along it from p0 ends at `pf`'s pose
    (`pose_residual`). Returns the refined vertices and the final residual norm.

    The residual reads the end pose alone (psi modulo 2 pi suffices), so each
    evaluation solves only what that end needs, with the solve of `jr.lift`:
    - a pair with the rotation route on a curved obj2 (a ball on a ball):
      `rotation_end_pose`, the quaternion ODE (no charts, poles or chart switches);
    - one on a flat obj2: `jr.lift(route="rotation")`, closed-form polygon lifts;
    - any other pair: `chart_end_config`, the chart ODE's end, without the rows,
      poses, omega and start checks of a `jr.Trajectory` (the polyline starts at
      p0's contact point by construction).
    A failed solve (max steps, left every chart) gives a residual of 1e3.

    Jacobians are forward-mode (`diffrax.ForwardMode` through the solve, LM's
    `jac="fwd"`): one batched tangent pass, no checkpointed reverse pass to trace,
    transpose and compile (see `refine_batch`). The pass is built once per LM step
    with the residual (`jacobian_jvp`) and the final residual is the solver's own
    (`final_residual`), so the program holds one copy of the solve, not four (the
    linear function of `jax.linearize` re-runs the solve's loop at each use)."""
    _, pf_point, _, _ = pair.contact_frames(pf)
    pf_rot = pair.pose(pf, check=False)[:3, :3]
    # Side by side on a 2-core CPU, fresh processes, first plans (later plans):
    # ball on a ball of radius 2 through `jr.lift`'s chart route 24.3 s (0.14 s),
    # its rotation route 17.6 s (0.06 s), `rotation_end_pose` 13.4 s (0.05 s);
    # ellipsoid (1, 0.8, 1.3) on the plane through `jr.lift` 21.9 s (0.46 s),
    # `chart_end_config` 18.8 s (0.41 s). 50 random pairs each converged every way.
    rotation = rotation_route_reason(pair) is None
    end_pose_only = rotation and not pair.obj2.flat
    chart_end_only = not rotation and not pair.is_disk

    opts = dict(
        rtol=rtol, atol=atol, max_steps=max_steps, adjoint=diffrax.ForwardMode()
    )

    def residual(x):
        curve = Polyline(vertices.at[free].set(x.reshape(-1, 2)))
        if end_pose_only:
            R, c1, ok = rotation_end_pose(pair, p0, curve, **opts)
            r = jnp.concatenate([c1 - pf_point, rotation_residual(R, pf_rot)])
        else:
            if chart_end_only:
                end, ok = chart_end_config(pair, p0, curve, **opts)
            else:
                traj = lift(
                    pair, p0, curve, on="obj2", n_save=2, throw=False,
                    route="rotation" if rotation else "auto", **opts,
                )  # fmt: skip
                end, ok = traj.final, traj.result == RESULTS.successful
            r = pose_residual(pair, end, pf_point, pf_rot)
        return jnp.where(ok, r, 1e3)

    x0 = vertices[free].reshape(-1)
    # Side by side on a 2-core CPU (fresh processes, no cache), the first plan of an
    # ellipsoid (1, 0.8, 1.3) on the plane 31.5 -> 22.2 s (this program's XLA
    # compile 12.9 -> 6.1 s; later plans 0.45 -> 0.33 s), of a ball on a ball of
    # radius 2 37.3 -> 25.5 s (0.43 -> 0.14 s).
    fn = jacobian_jvp(residual, x0)
    sol = optx.least_squares(
        lambda x, args: fn(x),
        optx.LevenbergMarquardt(rtol=1e-10, atol=1e-11),
        x0,
        options=dict(jac="fwd"),
        max_steps=n_iter,
        throw=False,
    )
    v = vertices.at[free].set(sol.value.reshape(-1, 2))
    return v, safe_norm(final_residual(sol, fn))


@stored_program
@eqx.filter_jit
def refine_batch(
    pair: ContactPair,
    p0: Config,
    pf: Config,
    candidates: Array,
    free: tuple[int, ...],
    n_iter: int,
    rtol: float,
    atol: float,
    max_steps: int,
):
    """`refine_polyline` over candidate polylines (C, V, 2), one after another in
    one program (`lax.map`); the Python scalars and `free` are static. Returns
    refined vertices (C, V, 2) and residual norms (C,)."""
    # `lax.map` over the candidates, not `vmap`, and forward-mode Jacobians: batching
    # Levenberg-Marquardt's loop around diffrax's loop, and transposing the
    # checkpointed solve of reverse mode, were most of this program's tracing and
    # compiling. Side by side on a 2-core CPU, fresh processes: the first plan of an
    # ellipsoid (1, 0.8, 1.3) on the plane 72.5 s -> 41.0 s (later plans 0.77 ->
    # 0.58 s), of a ball on a ball of radius 2 91 s -> 54 s (0.47 -> 0.26 s).
    refine_opts = dict(
        rtol=rtol * 100,
        atol=atol * 100,
        max_steps=min(max_steps, REFINE_MAX_STEPS),
        n_iter=n_iter,
    )
    free_idx = jnp.asarray(free)
    return jax.lax.map(
        lambda v: refine_polyline(pair, p0, pf, v, free_idx, **refine_opts),
        candidates,
    )


def search_rounds(
    pair,
    p0,
    pf,
    make_candidates,
    free,
    *,
    rounds,
    n_iter,
    rtol,
    atol,
    max_steps,
    tol,
    bar=None,
    ready=None,
):
    """Refine rounds of candidates (`make_candidates(k)` for round k, one
    `refine_batch` call per candidate) until one reaches the target to `tol / 100`:
    returns the best vertices refined so far and its residual norm (inf if every
    one was non-finite). `bar` (a `jr.Progress`) counts the rounds (all
    of them when the search stops early). `ready()`, if given, is called once,
    right before the first `refine_batch` call (`refine_batch.prepare`'s wait)."""
    free = tuple(int(i) for i in free)
    best_v, best_r = None, np.inf
    for k in range(rounds):
        candidates = make_candidates(k)
        # One candidate per call: `refine_batch` runs its candidates one after
        # another anyway (`lax.map`), rounds of different sizes (one candidate
        # first, then `restarts`) would compile the program once per size, and the
        # round stops at the first candidate that reaches the target.
        for i in range(candidates.shape[0]):
            if ready is not None:
                ready()
                ready = None
            v, r = refine_batch(
                pair, p0, pf, candidates[i : i + 1], free, n_iter, rtol, atol, max_steps
            )
            r = float(np.asarray(r)[0])
            if np.isfinite(r) and (best_v is None or r < best_r):
                best_v, best_r = v[0], r
            if best_r <= tol * 1e-2:
                break
        if best_v is None:  # every candidate so far non-finite: keep one
            best_v = v[0]
        if bar is not None:
            bar.update(1 if best_r > tol * 1e-2 else rounds - k)
        if best_r <= tol * 1e-2:
            break
    return best_v, best_r


@one_shot_program  # microseconds per run: compiled for a short compile
def equivalent_ball_candidates(pair, p0, pf, radii):
    """Algorithm 4.1's polylines for balls of the given radii, with p0 and pf carried
    to each ball through the direction of obj1's outward normal (a strictly convex
    obj1's Gauss map is one to one). Shape (R, 22, 2)."""
    obj1 = pair.obj1

    def candidate(radius):
        # The radius (r_mid times a positive scale) is put into a built ball:
        # `Sphere(radius)` would check a traced radius with `eqx.error_if`, a host
        # callback that kept this program out of JAX's persistent cache.
        ball = ContactPair(
            eqx.tree_at(lambda s: s.radius, Sphere(1.0), radius), Plane()
        )

        def on_ball(p):
            g = obj1.frame(p.u1, p.chart1)
            sph = ball.obj1
            c, q = sph.best_chart(sph.inverse(g.normal * radius, 0), 0)
            G1 = sph.frame(q, c).frame
            # keep the angle between obj1's x axis and the plane's x axis
            ang = jnp.arctan2(jnp.dot(g.x, G1[:, 1]), jnp.dot(g.x, G1[:, 0]))
            coords = jnp.concatenate([q, p.u2, (p.psi - ang)[None]])
            return Config(coords, jnp.stack([c, p.charts[1]]))

        v, _ = ball_plan_polylines(ball, on_ball(p0), on_ball(pf))
        return v

    return jax.vmap(candidate)(radii)


@one_shot_program  # once per plan
def middle_radius(pair, p0, pf):
    """`2 / (|H(p0)| + |H(pf)|)`, H obj1's mean curvature at the two contact points:
    the radius of the ball whose plan starts the convex planner's search."""
    obj1 = pair.obj1
    k0 = obj1.local_geometry(p0.u1, p0.chart1).mean_curvature
    kf = obj1.local_geometry(pf.u1, pf.chart1).mean_curvature
    return 2.0 / (jnp.abs(k0) + jnp.abs(kf))
