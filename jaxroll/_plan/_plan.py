"""`jr.plan`: rolling paths between two contact configurations (docs/math.md section 7).

A planner is a strategy: an `equinox.Module` holding its options (all static), with
`plan(pair, p0, pf) -> Plan` (and `plan_many` where it batches). Three ship:

- `BallPlanePlanner`: Algorithm 4.1 exactly, for a round ball on the plane;
- `ConvexPlanePlanner`: any strictly convex obj1 on the plane: the same three steps,
  Steps 2 and 3 found together by batched search and Levenberg-Marquardt refinement
  over closed plane loops, started from the ball's plan for spheres of several radii;
- `ShootingPlanner`: any pair: shooting over plane-chart polylines on obj2 ending at
  u2^f, with rounds of restarts and Levenberg-Marquardt refinement, after
  the reachability report has said the target is on the reachable leaf.

`default_planner(pair)` picks one from what the surfaces declare (their `flat`,
`sphere_radius` and `strictly_convex` capabilities), never from their classes. Each
planner's programs are module-level `eqx.filter_jit` functions that take the
options as static arguments: one compiled program serves every call with the same
options and pair structure.
"""

import abc
import dataclasses
import operator
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._checks import config_error
from .._contact import Config, ContactPair, as_config
from .._curves import Polyline
from .._custom_types import ConfigCoords
from .._lift import lift
from .._misc import safe_norm
from .._progress import Progress, as_meter
from .._reach import reachability
from .._results import RESULTS, result_message, status_result
from .._stored import one_shot_program, stored_program
from .._types import (
    Plan,
    Segment,
    length_time_axis,
    segment_lengths,
    timed_by_length,
)
from ._ball_plan import LAYOUT, ball_plan_polylines, layout_vertices, split_vertices
from ._search import (
    equivalent_ball_candidates,
    middle_radius,
    refine_batch,
    search_rounds,
)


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
    bodies = (
        (pair.obj1, coords[:-3], charts[0]),
        (pair.obj2, coords[-3:-1], charts[1]),
    )
    for (obj, _, c), label in zip(bodies, ("obj1", "obj2"), strict=True):
        if not 0 <= c < obj.num_charts:
            raise ValueError(
                f"plan: `{name}` names chart {c} of {label}, which has charts "
                f"0..{obj.num_charts - 1}."
            )
    # One compiled status program (it reports a point outside its chart too); the
    # bodies' domains are looked at only to name the failure (eager ops, each
    # compiled on first use, that a valid start or target need not pay for).
    status = int(pair.status(p))
    if status == 0:
        return p
    for (obj, q, c), label in zip(bodies, ("obj1", "obj2"), strict=True):
        if not bool(obj.in_domain(q, int(c))):
            lo, hi = obj.domain(int(c))
            raise ValueError(
                f"plan: `{name}`'s contact point on {label} is outside its chart "
                f"{c} (domain {lo} < q < {hi}, got q = {q.tolist()}). "
                "Give a point inside a chart of the surface's atlas."
            )
    raise ValueError(f"plan: `{name}`: {result_message(status_result(status))}")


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


def _lifted_plan(pair, p0, pf, vertices, layout, length, options, meter=None) -> Plan:
    """Lift the plane polyline `vertices` on obj2 from p0 and check its end against
    pf: the `Plan` with its segments cut from the polyline by `layout` (`meter`: the
    lift's progress meter)."""
    rtol, atol, tol, n_save, max_steps = options
    segments = tuple(
        Segment(role, Polyline(v), "obj2")
        for role, v in split_vertices(vertices, layout)
    )
    # The plan's time axis: time proportional to the rolled length (no stretch
    # of time without motion), made here once for every planner.
    knots, s, rate = length_time_axis(
        segment_lengths(pair.obj2, vertices, p0.chart2), n_save
    )
    traj = lift(
        pair,
        p0,
        Polyline(vertices),
        on="obj2",
        rtol=rtol,
        atol=atol,
        ts=s,
        max_steps=max_steps,
        progress_meter=meter,
        throw=False,
    )
    traj = timed_by_length(traj, s, rate)
    if length is None:
        length = traj.rolled_length
    plan = _finish(pair, p0, pf, traj, segments, length, tol)
    return eqx.tree_at(lambda p: p.knots, plan, knots, is_leaf=lambda x: x is None)


def _searched_plan(
    pair, p0, pf, make, free, layout, options, meter, rounds, n_iter
) -> Plan:
    """`search_rounds` over the candidates `make(k)` (free vertices `free`), then the
    best polyline's plan; `meter` counts the rounds and the final lift."""
    rtol, atol, tol, _, max_steps = options
    free = tuple(int(i) for i in free)
    # The refinement and the final lift compile in the background while the first
    # candidates are built (`compile_ahead`): their arguments' structure is known
    # now: polylines of the layout's vertices.
    v = jnp.zeros((layout_vertices(layout), 2), p0.coords.dtype)
    refine_ready = refine_batch.prepare(
        pair, p0, pf, v[None], free, n_iter, rtol, atol, max_steps
    )
    final_ready = _polyline_plan.prepare(pair, p0, pf, v, layout, options)
    try:
        with Progress(meter, total=rounds + 1) as bar:
            v, _ = search_rounds(
                pair,
                p0,
                pf,
                make,
                free,
                rounds=rounds,
                n_iter=n_iter,
                rtol=rtol,
                atol=atol,
                max_steps=max_steps,
                tol=tol,
                bar=bar,
                ready=refine_ready,
            )
            final_ready()
            return _polyline_plan(pair, p0, pf, v, layout, options)
    finally:  # no background compile outlives the call (an error above included)
        refine_ready()
        final_ready()


@one_shot_program
def _polyline_plan(pair, p0, pf, vertices, layout, options) -> Plan:
    """`_lifted_plan` compiled; `layout` and `options` are static. Run once per plan
    (the final lift of the searched polylines), so compiled for a short compile
    (`ONE_SHOT_COMPILE`)."""
    return _lifted_plan(pair, p0, pf, vertices, layout, None, options)


# ------------------------------------------------------------------- planners


def _float_option(x):
    if x is None or isinstance(x, bool):
        return x
    try:
        return float(x)
    except (TypeError, ValueError):
        return x


def _int_option(x):
    if isinstance(x, bool):
        return x
    try:
        return operator.index(x)
    except TypeError:
        return x


def _check_int(planner, name: str, low: int | None) -> None:
    value = getattr(planner, name)
    if (
        not isinstance(value, int)
        or isinstance(value, bool)
        or (low is not None and value < low)
    ):
        bound = "" if low is None else f" >= {low}"
        raise ValueError(
            f"{type(planner).__name__}: `{name}` must be an int{bound}, got {value!r}."
        )


def _surface_names(pair: ContactPair) -> str:
    return f"{type(pair.obj1).__name__} on {type(pair.obj2).__name__}"


class AbstractPlanner(eqx.Module):
    """A planning strategy for `jr.plan`: an immutable Module holding its options.

    Options shared by every planner (all static, so a planner is hashable and one
    compiled program serves every call with the same options):

    - `rtol`, `atol`: tolerances of the plan's lift (None: 1e-12 in float64, 1e-6 in
      float32);
    - `tol`: accepted final `jr.config_error` (None: 1e-9 in float64, 1e-3 in
      float32);
    - `n_save`: trajectory samples (default 801); `max_steps`: the lift's step
      budget (default 16384).

    Subclasses implement `plan(pair, p0, pf) -> jr.Plan`, and `plan_many` if they
    plan batches in one program.
    """

    rtol: float | None = eqx.field(static=True, default=None, converter=_float_option)
    atol: float | None = eqx.field(static=True, default=None, converter=_float_option)
    tol: float | None = eqx.field(static=True, default=None, converter=_float_option)
    n_save: int = eqx.field(static=True, default=801, converter=_int_option)
    max_steps: int = eqx.field(static=True, default=16384, converter=_int_option)

    def __check_init__(self):
        for name in ("rtol", "atol", "tol"):
            value = getattr(self, name)
            if value is not None and not (
                isinstance(value, float) and np.isfinite(value) and value > 0
            ):
                raise ValueError(
                    f"{type(self).__name__}: `{name}` must be a positive number or "
                    f"None (the dtype's default), got {value!r}."
                )
        _check_int(self, "n_save", 1)
        _check_int(self, "max_steps", 1)

    def _options(self, dtype) -> tuple:
        """`(rtol, atol, tol, n_save, max_steps)` with the defaults of `dtype`."""
        t = _tols(dtype)
        return (
            t["rtol"] if self.rtol is None else self.rtol,
            t["atol"] if self.atol is None else self.atol,
            t["tol"] if self.tol is None else self.tol,
            self.n_save,
            self.max_steps,
        )

    @abc.abstractmethod
    def plan(
        self, pair: ContactPair, p0: Any, pf: Any, *, progress_meter: Any = None
    ) -> Plan:
        """A rolling path from `p0` to `pf` for `pair` (see `jr.plan`);
        `progress_meter` is a diffrax progress meter (None: silent)."""

    def plan_many(
        self, pair: ContactPair, p0s: Any, pfs: Any, *, progress_meter: Any = None
    ) -> Plan:
        """Plans for a batch of starts and targets in one program (see
        `jr.plan_many`); planners that do not batch raise `ValueError`."""
        raise ValueError(
            f"plan_many: batched planning is for a ball on a plane "
            f"(jr.BallPlanePlanner); {type(self).__name__} plans one target at a "
            f"time ({_surface_names(pair)}): call jr.plan for each target."
        )


def _check_pair(pair, who: str, disk_ok: bool = False) -> None:
    if not isinstance(pair, ContactPair):
        raise TypeError(
            f"{who}: `pair` must be a jr.ContactPair, got {type(pair).__name__}."
        )
    if pair.is_disk and not disk_ok:
        raise ValueError(
            f"{who}: this planner does not plan for jr.Disk; use jr.DiskPlanePlanner() "
            "(jr.default_planner's choice for the disk)."
        )


def _is_ball_on_plane(pair: ContactPair) -> bool:
    return pair.obj2.flat and pair.obj1.sphere_radius is not None


def _is_convex_on_plane(pair: ContactPair) -> bool:
    return pair.obj2.flat and pair.obj1.strictly_convex


class BallPlanePlanner(AbstractPlanner):
    """Algorithm 4.1 of Li & Canny (1990), section 4, exactly, for a round ball on
    the plane (docs/math.md section 7): Step 1 rolls straight along the plane from u2^0
    to u2^f; Step 2 moves the ball's contact point to u1^f by Lemma 4.1 squares and
    one Step 2B polygon; Step 3 matches the remaining angle psi^f - psi with one loop
    that is closed on the plane and on the ball (found by bisection on the loop
    family's closed-form holonomy, which increases with the loop's parameter). The
    ball's rolls are rotations in closed form, so the whole path is one fixed-size
    plane polyline (22 vertices)
    and a batch of plans is one vmapped program (`plan_many`); the path is then
    lifted with `jr.lift` and its end checked against the target.

    Needs `pair.obj2.flat` (the plane z = 0 in an isometric chart) and
    `pair.obj1.sphere_radius` (a round ball centred at obj1's origin in the
    paper's charts; a user's surface that declares it gets this planner). Options:
    those of `AbstractPlanner`.

    **Example:**

        pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
        planner = jr.BallPlanePlanner(n_save=201)
        result = planner.plan(pair, jnp.zeros(5), jnp.array([0.5, 1, 2, -1, 0.3]))
    """

    def _check(self, pair, who):
        _check_pair(pair, who)
        if not _is_ball_on_plane(pair):
            raise ValueError(
                f"{who}: BallPlanePlanner needs a round ball (`obj1.sphere_radius`) "
                f"on a flat obj2 (`obj2.flat`), got {_surface_names(pair)}. Use "
                "jr.default_planner(pair), or jr.ShootingPlanner() for any pair."
            )

    def plan(
        self, pair: ContactPair, p0: Any, pf: Any, *, progress_meter: Any = None
    ) -> Plan:
        self._check(pair, "plan")
        meter = as_meter(progress_meter, "plan")
        p0, pf = _validate(pair, p0, "p0"), _validate(pair, pf, "pf")
        return _ball_plan(self, pair, p0, pf, meter)

    def plan_many(
        self, pair: ContactPair, p0s: Any, pfs: Any, *, progress_meter: Any = None
    ) -> Plan:
        self._check(pair, "plan_many")
        meter = as_meter(progress_meter, "plan_many")
        p0s = p0s if isinstance(p0s, Config) else jax.vmap(Config)(jnp.asarray(p0s))
        pfs = pfs if isinstance(pfs, Config) else jax.vmap(Config)(jnp.asarray(pfs))
        if p0s.coords.ndim != 2 or p0s.coords.shape != pfs.coords.shape:
            raise ValueError(
                "plan_many: `p0s` and `pfs` must be batches of the same size, shape "
                f"(B, 5), got {p0s.coords.shape} and {pfs.coords.shape}."
            )
        return _ball_plan_many(self, pair, p0s, pfs, meter)


def _ball_plan_one(planner, pair, p0, pf, meter) -> Plan:
    vertices, _predicted = ball_plan_polylines(pair, p0, pf)
    options = planner._options(p0.coords.dtype)
    return _lifted_plan(
        pair, p0, pf, vertices, LAYOUT, _polyline_length(vertices), options, meter
    )


@one_shot_program
def _ball_plan(planner, pair, p0, pf, meter) -> Plan:
    # one plan per call: compiled for a short compile (`ONE_SHOT_COMPILE`); the
    # batched `_ball_plan_many` keeps XLA's default optimisation
    return _ball_plan_one(planner, pair, p0, pf, meter)


@stored_program
@eqx.filter_jit
def _ball_plan_many(planner, pair, p0s, pfs, meter) -> Plan:
    # The meter goes to the one vmapped lift, which reports its slowest element.
    return jax.vmap(lambda a, b: _ball_plan_one(planner, pair, a, b, meter))(p0s, pfs)


class ConvexPlanePlanner(AbstractPlanner):
    """Algorithm 4.1's three steps (Li & Canny 1990, section 4; docs/math.md section 7)
    for any strictly convex obj1 on the plane, where Steps 2 and 3 have no closed
    form. Step 1 is the straight plane segment from u2^0 to u2^f; Steps 2 and 3
    (bracket loops and the holonomy loop, closed in the plane) start from the ball's
    exact plan (`BallPlanePlanner`'s polylines) for spheres with radii around obj1's
    radii of curvature, with p0 and pf carried to each ball through obj1's Gauss
    map, and are refined together by Levenberg-Marquardt through `jr.lift` over
    their vertices: the middle radius alone first, then rounds of `restarts`
    candidates.

    Needs `pair.obj2.flat` and `pair.obj1.strictly_convex`. Options: those of
    `AbstractPlanner`, and `seed` (the restarts' random radii; plans are
    deterministic for a seed), `restarts` (candidates per batched round).
    """

    seed: int = eqx.field(static=True, default=0, converter=_int_option)
    restarts: int = eqx.field(static=True, default=4, converter=_int_option)

    def __check_init__(self):
        _check_int(self, "seed", 0)
        _check_int(self, "restarts", 1)

    def plan(
        self, pair: ContactPair, p0: Any, pf: Any, *, progress_meter: Any = None
    ) -> Plan:
        _check_pair(pair, "plan")
        meter = as_meter(progress_meter, "plan")
        if not _is_convex_on_plane(pair):
            raise ValueError(
                "plan: ConvexPlanePlanner needs a strictly convex obj1 "
                f"(`obj1.strictly_convex`) on a flat obj2 (`obj2.flat`), got "
                f"{_surface_names(pair)}. Use jr.default_planner(pair), or "
                "jr.ShootingPlanner() for any pair."
            )
        p0, pf = _validate(pair, p0, "p0"), _validate(pair, pf, "pf")
        options = self._options(p0.coords.dtype)
        dtype = p0.coords.dtype
        r_mid = float(middle_radius(pair, p0, pf))
        rng = np.random.default_rng(self.seed)

        def make(k):
            # Round 0 refines the middle radius alone: it usually converges, and a
            # lone candidate is much cheaper than a round of `restarts`.
            if k == 0:
                scales = np.ones(1)
            elif k == 1:
                scales = np.exp(np.linspace(-0.3, 0.3, self.restarts))
            else:
                scales = np.exp(rng.normal(0.0, 0.4, self.restarts))
            # One radius per call, so that rounds of one and of `restarts`
            # candidates share one compiled program.
            radii = jnp.asarray(r_mid * scales, dtype)
            return jnp.concatenate(
                [
                    equivalent_ball_candidates(pair, p0, pf, radii[i : i + 1])
                    for i in range(radii.shape[0])
                ]
            )

        n = layout_vertices(LAYOUT)
        return _searched_plan(
            pair, p0, pf, make, range(2, n - 1), LAYOUT, options, meter, 5, 40
        )


@stored_program(store=False)
@eqx.filter_jit
def _shooting_candidates(seed: int, r, size: int, straight, span, box):
    """`size` random perturbations (round `r`'s PRNG key from `seed`) of the
    interior vertices of `straight` (k + 2, 2), clipped to `box` = (lo, hi)."""
    key = jax.random.fold_in(jax.random.PRNGKey(seed), r)
    noise = span * jax.random.normal(key, (size,) + straight.shape, straight.dtype)
    cands = jnp.clip(straight[None] + noise, box[0][None, None], box[1][None, None])
    return cands.at[:, 0].set(straight[0]).at[:, -1].set(straight[-1])


class ShootingPlanner(AbstractPlanner):
    """Shooting for any pair (Li & Canny 1990, section 3's controllability makes a
    path exist; docs/math.md section 7 for the search): first `jr.reachability` decides
    whether the target is on the leaf reachable from the start (a `Plan` with
    `RESULTS.unreachable` if not); then polylines in obj2's chart (p0's) from u2^0
    to u2^f, so that u2 ends exactly at the target, with `n_vertices` free interior
    vertices, started from random perturbations of the straight segment (one alone
    first, then rounds of `restarts`), are refined by Levenberg-Marquardt
    through `jr.lift` until one ends at the target.

    Works for every pair of surfaces. Options: those of `AbstractPlanner`, `seed`
    (the perturbations' PRNG seed; plans are deterministic for a seed), `restarts`
    (candidates per batched round), `n_vertices` (free vertices per polyline).
    """

    seed: int = eqx.field(static=True, default=0, converter=_int_option)
    restarts: int = eqx.field(static=True, default=4, converter=_int_option)
    n_vertices: int = eqx.field(static=True, default=4, converter=_int_option)

    def __check_init__(self):
        _check_int(self, "seed", None)
        _check_int(self, "restarts", 1)
        _check_int(self, "n_vertices", 1)

    def plan(
        self, pair: ContactPair, p0: Any, pf: Any, *, progress_meter: Any = None
    ) -> Plan:
        _check_pair(pair, "plan")
        meter = as_meter(progress_meter, "plan")
        p0, pf = _validate(pair, p0, "p0"), _validate(pair, pf, "pf")
        report = reachability(pair, p0, pf)
        if not report.reachable:
            traj, error = _still(pair, p0, pf)
            return Plan(
                result=RESULTS.unreachable,
                error=error,
                trajectory=traj,
                segments=(),
                length=jnp.zeros((), p0.coords.dtype),
                p0=p0,
                pf=pf,
                detail=f"({report})",
            )
        options = self._options(p0.coords.dtype)
        dtype = p0.coords.dtype
        chart2 = int(p0.chart2)
        a = p0.u2
        if int(pf.chart2) == chart2:
            b = pf.u2
        else:
            b = pair.obj2.transition(pf.u2, int(pf.chart2), chart2)
        k = self.n_vertices
        # the straight segment and the box on the host, the perturbations in one
        # compiled program (eagerly, each of their dozen operations compiled alone)
        a, b = np.asarray(a, dtype), np.asarray(b, dtype)
        ts = np.linspace(0.0, 1.0, k + 2, dtype=dtype)
        straight = a[None, :] + ts[:, None] * (b - a)[None, :]
        straight[-1] = b  # exactly the target's u2
        lo, hi = pair.obj2.domain(chart2)
        span = np.asarray(min(1.0, 0.2 * min(hi[0] - lo[0], hi[1] - lo[1])), dtype)
        box = np.asarray([lo, hi], dtype) + np.asarray([[0.05], [-0.05]], dtype)

        def make(r):
            # Round 0: one candidate alone (cheaper than a batch, see
            # ConvexPlanePlanner); then batches of `restarts`.
            size = 1 if r == 0 else self.restarts
            return _shooting_candidates(
                self.seed, np.asarray(r, np.int32), size, straight, span, box
            )

        layout = (("shooting", k + 2),)
        return _searched_plan(
            pair, p0, pf, make, range(1, k + 1), layout, options, meter, 7, 60
        )


@stored_program
@eqx.filter_jit
def _still(pair, p0, pf):
    """The trajectory of an unreachable plan (rolling nowhere) and its error."""
    traj = lift(pair, p0, lambda t: p0.u2 + 0 * t, on="obj2", n_save=2, throw=False)
    return traj, config_error(pair, p0, pf)


# ----------------------------------------------------------------- public API

# jr.plan's keyword options, each a field of at least one built-in planner.
_OPTIONS = frozenset(
    ("seed", "restarts", "n_vertices", "rtol", "atol", "tol", "n_save", "max_steps")
)


def default_planner(pair: ContactPair, **options) -> AbstractPlanner:
    """The planner `jr.plan` uses for `pair`, chosen from what its surfaces declare
    (their capabilities, not their classes, so a user's surface that declares one
    gets the same planner as the built-in):

    - `jr.BallPlanePlanner` if `pair.obj2.flat` and `pair.obj1.sphere_radius` is
      not None (Algorithm 4.1 exactly);
    - `jr.ConvexPlanePlanner` if `pair.obj2.flat` and `pair.obj1.strictly_convex`;
    - `jr.ShootingPlanner` otherwise;
    - `jr.DiskPlanePlanner` for `jr.Disk` on the plane.

    `options` (`seed`, `restarts`, `n_vertices`, `rtol`, `atol`, `tol`, `n_save`,
    `max_steps`) set the planner's fields; those it has no field for (`seed` for
    the ball) are accepted and unused. An unknown name raises `TypeError`.

    **Example:**

        jr.default_planner(jr.ContactPair(jr.Ellipsoid(1, 0.8, 1.3), jr.Plane()))
        # ConvexPlanePlanner(rtol=None, ..., seed=0, restarts=4)
    """
    _check_pair(pair, "default_planner", disk_ok=True)
    unknown = sorted(set(options) - _OPTIONS)
    if unknown:
        raise TypeError(f"plan: unknown keyword arguments {unknown}.")
    if pair.is_disk:
        from ._disk import DiskPlanePlanner as cls
    elif _is_ball_on_plane(pair):
        cls = BallPlanePlanner
    elif _is_convex_on_plane(pair):
        cls = ConvexPlanePlanner
    else:
        cls = ShootingPlanner
    fields = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in options.items() if k in fields})


def _planner_for(pair, planner, options, who: str) -> AbstractPlanner:
    _check_pair(pair, who, disk_ok=True)
    if planner is None:
        return default_planner(pair, **options)
    if not isinstance(planner, AbstractPlanner):
        raise TypeError(
            f"{who}: `planner` must be a planner (e.g. jr.ShootingPlanner()), got "
            f"{type(planner).__name__}."
        )
    if options:
        raise TypeError(
            f"{who}: options {sorted(options)} go to the planner when one is given, "
            f"e.g. jr.{type(planner).__name__}(tol=...)."
        )
    return planner


def plan(
    pair: ContactPair,
    p0: Config | ConfigCoords,
    pf: Config | ConfigCoords,
    planner: AbstractPlanner | None = None,
    *,
    progress_meter: Any = None,
    region1: Any = None,
    region2: Any = None,
    objective: str | None = None,
    **options,
) -> Plan:
    """A rolling path from `p0` to `pf` (the paper's Problem 2, docs/math.md section 7).

    **Arguments:**
    - `pair`: a `jr.ContactPair`.
    - `p0`, `pf`: configurations (`jr.Config`, or length-5 arrays meaning charts
      (0, 0)).
    - `planner`: the strategy (`jr.BallPlanePlanner`, `jr.ConvexPlanePlanner`,
      `jr.ShootingPlanner`, ...); default `jr.default_planner(pair, **options)`,
      chosen from the surfaces' capabilities.
    - `options` (without `planner`), building the default planner:
      `seed`: seed of the random restarts (plans are deterministic for a seed);
      `restarts`: candidates refined per round, in one program (non-ball
      planners; the first round refines a single candidate, which usually
      converges, and the later rounds run only if it does not); `n_vertices`:
      free vertices of the shooting polylines (any-pair planner); `rtol`, `atol`: lift tolerances;
      `tol`: accepted final error (default 1e-9 in float64, 1e-3 in float32);
      `n_save`: trajectory samples (default 801); `max_steps`.
    - `progress_meter`: a diffrax progress meter (default none): the final lift's
      for the ball, the search rounds' for the other planners.
    - `region1`, `region2`: regions of obj1 and obj2 (`jr.ChartBox`,
      `jr.SurfaceBall`) the contact point must stay in: a planned path that leaves
      one is re-optimised with the region as a constraint (`jr.shorten`'s
      machinery), and every sample of the returned trajectory is inside, else the
      status is "region_unreachable" (`RESULTS.region_unreachable`). For
      `jr.Disk` on the plane, `region2` only (the disk's contact point runs round
      its rim): `jr.DiskPlanePlanner` searches its own variants (see its docs).
    - `objective`: None (the planner's path) or `"length"`: the path shortened by
      `jr.shorten` (same ends, shorter rolled length).

    **Returns:** a `jr.Plan`, timed by its rolled length (`plan.trajectory.ts`
    is the fraction of `plan.length` rolled); `plan.status` is "converged",
    "unreachable", "region_unreachable" or "failed". Raises `ValueError` for a bad start or target (NaN, outside every
    chart, singular), or for a planner that cannot plan for the pair.

    **Example:**

        pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
        result = jr.plan(pair, jnp.zeros(5), jnp.array([0.5, 1.0, 2.0, -1.0, 0.3]))
        result.status, result.error
        jr.plan(pair, jnp.zeros(5), result.pf, planner=jr.ShootingPlanner())
    """
    chosen = _planner_for(pair, planner, options, "plan")
    if pair.is_disk:
        return _disk_plan(
            chosen, pair, p0, pf, progress_meter, region1, region2, objective
        )
    out = chosen.plan(pair, p0, pf, progress_meter=progress_meter)
    return _post_step(pair, out, region1, region2, objective, options, "plan")


def _check_objective(objective, who: str) -> None:
    if objective not in (None, "length"):
        raise ValueError(
            f'{who}: `objective` must be None or "length", got {objective!r}.'
        )


def _disk_plan(planner, pair, p0, pf, meter, region1, region2, objective):
    """`jr.plan` for the disk: its planner searches its own variants for a region
    of the plane (`region2`); the disk's contact point runs round its rim, so it
    takes no `region1`, and its four pieces are not shortened further."""
    from ._disk import DiskPlanePlanner

    _check_objective(objective, "plan")
    if objective is not None:
        raise ValueError(
            'plan: objective="length" (jr.shorten) is for pairs of surfaces; a '
            "jr.Disk plan is already four constant pieces (turn, roll straight, "
            "one circle of length at most pi r, turn)."
        )
    if region1 is not None:
        raise ValueError(
            "plan: `region1` is a region of obj1's surface; the disk's contact "
            "point runs round its rim (one coordinate), so a disk takes no region1. "
            "Use region2 (a region of the plane)."
        )
    if region2 is None:
        return planner.plan(pair, p0, pf, progress_meter=meter)
    if not isinstance(planner, DiskPlanePlanner):
        raise ValueError(
            f"plan: region2 for the disk needs jr.DiskPlanePlanner, got "
            f"{type(planner).__name__}."
        )
    return planner.plan(pair, p0, pf, progress_meter=meter, region2=region2)


def _post_step(pair, out, region1, region2, objective, options, who):
    """The regions and the length objective, after the planner (`jr.shorten`)."""
    _check_objective(objective, who)
    if region1 is None and region2 is None and objective is None:
        return out
    from ._shorten import _post  # the post-step builds on this module's plans

    keep = {k: options[k] for k in ("tol", "rtol", "atol", "n_save") if k in options}
    return _post(
        pair, out, region1, region2, objective == "length", None, None,
        keep.get("tol"), keep.get("rtol"), keep.get("atol"), keep.get("n_save"),
        options.get("max_steps", 16384), False,
    )  # fmt: skip


def plan_many(
    pair: ContactPair,
    p0s: Any,
    pfs: Any,
    planner: AbstractPlanner | None = None,
    *,
    progress_meter: Any = None,
    region1: Any = None,
    region2: Any = None,
    objective: str | None = None,
    **options,
) -> Plan:
    """Batched `plan`: `p0s`, `pfs` of shape (B, 5) (or batched `Config`s). One
    jit-compiled, vmapped program; returns a `Plan` whose array fields have a
    leading batch axis (`result`, `error`, `length`, `trajectory`, ...). Batched
    planning is `jr.BallPlanePlanner`'s (a ball on a plane); other planners raise
    `ValueError`. `planner`, `progress_meter`, `region1`, `region2`, `objective`
    and `options` as for `jr.plan` (the meter follows the batch's slowest lift)."""
    out = _planner_for(pair, planner, options, "plan_many").plan_many(
        pair, p0s, pfs, progress_meter=progress_meter
    )
    return _post_step(pair, out, region1, region2, objective, options, "plan_many")
