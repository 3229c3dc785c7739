"""Contact curves: paths `t -> q(t)` on one body's surface, for `jr.lift`.

A curve is an `equinox.Module` evaluated at a scalar `t` in `[0, 1]`; it returns chart
coordinates `q(t)` of shape (2,) in one chart of the surface it lies on (for a plane,
plain plane coordinates). Its array fields (vertices, centres, radii, Fourier or spline
coefficients) can be differentiated and vmapped.

Curves that are only piecewise smooth list their break points in `jump_ts` (static
interior times). `jr.lift` steps exactly onto them (diffrax `jump_ts`), so corners are
never smoothed over by step-size control.

Any jit-able function `t -> q(t)` is a curve too: wrap it in `UserCurve` (`jr.lift`
also wraps a bare callable).
"""

import abc
from collections.abc import Callable
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._custom_types import ArrayLikeOrSequence, Coords, Point, Scalar
from ._geometry import geometry, parameters_finite
from ._misc import as_float, inv2, safe_norm
from ._surface import AbstractSurface

__all__ = [
    "AbstractCurve",
    "Arc",
    "Circle",
    "FourierLoop",
    "Geodesic",
    "GeodesicCircle",
    "Polyline",
    "Spline",
    "UserCurve",
    "as_curve",
]


class AbstractCurve(eqx.Module):
    """A curve `t -> q(t)`, `t` in `[0, 1]`, in chart coordinates of a surface.

    Subclasses implement `__call__(t) -> (2,)` and may override `jump_ts` (interior
    times where the derivative jumps) and `point` (the curve in R^3, when a closed form
    is better behaved than embedding the chart coordinates, e.g. a great circle through
    a pole of its chart).
    """

    @abc.abstractmethod
    def __call__(self, t: Scalar) -> Coords:
        """Chart coordinates at time `t` (a scalar). Shape (2,)."""

    @property
    def jump_ts(self) -> np.ndarray | None:
        """Sorted interior break points in (0, 1) (static), or None if smooth."""
        return None

    def derivative(self, t: Scalar) -> Coords:
        """`dq/dt` at `t` (the right derivative at a break point). Shape (2,)."""
        t = as_float(t)
        return jax.jvp(self, (t,), (jnp.ones_like(t),))[1]

    def point(self, surface: AbstractSurface, chart, t: Scalar) -> Point:
        """The curve's point in R^3 (body frame) at `t`: `surface.embed(q(t), chart)`.
        `jr.lift` uses it to re-express the curve in another chart of its surface."""
        return surface.embed(self(t), chart)


def _scalar_t(t) -> Array:
    t = as_float(t)
    if t.shape != ():
        raise ValueError(
            f"A curve is evaluated at a scalar time t, got shape {t.shape}. "
            "Use jax.vmap over t for many times."
        )
    return t


def _check_points(name: str, x, cls: str, min_len: int) -> Array:
    x = as_float(x)
    if x.ndim != 2 or x.shape[-1] != 2 or x.shape[0] < min_len:
        raise ValueError(
            f"{cls}: `{name}` must have shape (n, 2) with n >= {min_len} (points in "
            f"chart coordinates), got shape {x.shape}. Use jax.vmap for batches."
        )
    return x


def _check_vec2(name: str, x, cls: str) -> Array:
    x = as_float(x)
    if x.shape != (2,):
        raise ValueError(f"{cls}: `{name}` must have shape (2,), got {x.shape}.")
    return x


def _check_scalar(name: str, x, cls: str) -> Array:
    x = as_float(x)
    if x.shape != ():
        raise ValueError(f"{cls}: `{name}` must be a scalar, got shape {x.shape}.")
    return x


def _segment(knots, t: Array) -> tuple[Array, Array]:
    """Index `k` of the piece `[knots[k], knots[k+1])` holding `t` (the last piece
    includes t = 1) and the local parameter `s` in [0, 1]. Comparisons are against the
    same floats that `jump_ts` reports, so the solver's steps to just before / after a
    break point land on the correct side. (A sum of comparisons, not a search loop:
    cheaper inside a vmapped solver loop.)"""
    kn = jnp.asarray(knots, dtype=t.dtype)
    n = len(knots) - 1
    k = jnp.sum(t >= kn[1:-1]).astype(jnp.int32) if n > 1 else jnp.int32(0)
    s = (t - kn[k]) / (kn[k + 1] - kn[k])
    return k, s


class Polyline(AbstractCurve):
    """Straight segments between `vertices` (V, 2) in chart coordinates.

    Segment `k` is traversed at constant chart speed for `t` in `[k/(V-1), (k+1)/(V-1)]`
    (or between the given `knots`, a static increasing sequence from 0 to 1). The
    corners are `jump_ts`, so `jr.lift` integrates each segment exactly. On a plane the
    segments are straight lines.

    **Example:** the plane square of Lemma 4.1,
    `Polyline(jnp.array([[0, 0], [h, 0], [h, h], [0, h], [0, 0]]))`, `h = pi/2`.
    """

    vertices: Array
    knots: tuple[float, ...] = eqx.field(static=True)

    def __init__(
        self, vertices: ArrayLikeOrSequence, knots: ArrayLikeOrSequence | None = None
    ):
        self.vertices = _check_points("vertices", vertices, "Polyline", 2)
        n = self.vertices.shape[0]
        if knots is None:
            knots = np.linspace(0.0, 1.0, n)
        knots = np.asarray(knots, dtype=np.float64)
        if (
            knots.shape != (n,)
            or knots[0] != 0.0
            or knots[-1] != 1.0
            or np.any(np.diff(knots) <= 0)
        ):
            raise ValueError(
                f"Polyline: `knots` must be {n} increasing times from 0 to 1, got "
                f"{knots!r}."
            )
        self.knots = tuple(float(k) for k in knots)

    def __call__(self, t):
        t = _scalar_t(t)
        v = self.vertices.astype(t.dtype)
        k, s = _segment(self.knots, t)
        return v[k] + s * (v[k + 1] - v[k])

    @property
    def jump_ts(self):
        return np.asarray(self.knots[1:-1]) if len(self.knots) > 2 else None

    def chart_length(self) -> Scalar:
        """Total length of the segments in chart coordinates (the rolled length on a
        plane)."""
        return jnp.sum(safe_norm(jnp.diff(self.vertices, axis=0)))


class Arc(AbstractCurve):
    """Circular arc `q(t) = center + radius (cos a, sin a)` in chart coordinates, with
    `a` going linearly from `start` to `stop` (radians; `stop < start` runs clockwise).
    """

    center: Float[Array, "2"]
    radius: Array
    start: Array
    stop: Array

    def __init__(self, center: ArrayLikeOrSequence, radius, start, stop):
        self.center = _check_vec2("center", center, "Arc")
        self.radius = _check_scalar("radius", radius, "Arc")
        self.start = _check_scalar("start", start, "Arc")
        self.stop = _check_scalar("stop", stop, "Arc")

    def __call__(self, t):
        t = _scalar_t(t)
        a = self.start + (self.stop - self.start) * t
        return self.center + self.radius * jnp.stack([jnp.cos(a), jnp.sin(a)])


class Circle(AbstractCurve):
    """Closed circle in chart coordinates, starting at angle `phase` and traversed once
    counter-clockwise in the `(u, v)` plane (clockwise with `clockwise=True`)."""

    center: Float[Array, "2"]
    radius: Array
    phase: Array
    clockwise: bool = eqx.field(static=True)

    def __init__(
        self, center: ArrayLikeOrSequence, radius, phase=0.0, clockwise: bool = False
    ):
        self.center = _check_vec2("center", center, "Circle")
        self.radius = _check_scalar("radius", radius, "Circle")
        self.phase = _check_scalar("phase", phase, "Circle")
        self.clockwise = bool(clockwise)

    def __call__(self, t):
        t = _scalar_t(t)
        sign = -1.0 if self.clockwise else 1.0
        a = self.phase + sign * 2 * jnp.pi * t
        return self.center + self.radius * jnp.stack([jnp.cos(a), jnp.sin(a)])


class FourierLoop(AbstractCurve):
    """Closed loop through `start`:
    `q(t) = start + sum_k a[k] (cos(2 pi (k+1) t) - 1) + b[k] sin(2 pi (k+1) t)`.

    `a`, `b` have shape (K, 2). `q(0) = q(1) = start`, so a loop built at a
    configuration's contact point starts there whatever the coefficients (convenient
    for random or optimised loops).
    """

    start: Float[Array, "2"]
    a: Array
    b: Array

    def __init__(
        self, start: ArrayLikeOrSequence, a: ArrayLikeOrSequence, b: ArrayLikeOrSequence
    ):
        self.start = _check_vec2("start", start, "FourierLoop")
        self.a = _check_points("a", a, "FourierLoop", 1)
        self.b = _check_points("b", b, "FourierLoop", 1)
        if self.a.shape != self.b.shape:
            raise ValueError(
                f"FourierLoop: `a` and `b` must have the same shape, got {self.a.shape} "
                f"and {self.b.shape}."
            )

    def __call__(self, t):
        t = _scalar_t(t)
        # cos(2 pi k t), sin(2 pi k t) by the angle-addition recurrence: two
        # transcendental evaluations instead of 2K inside the solver's loop.
        c1, s1 = jnp.cos(2 * jnp.pi * t), jnp.sin(2 * jnp.pi * t)
        cs, ss = [c1], [s1]
        for _ in range(1, self.a.shape[0]):
            c, s = cs[-1], ss[-1]
            cs.append(c * c1 - s * s1)
            ss.append(s * c1 + c * s1)
        cos, sin = jnp.stack(cs), jnp.stack(ss)
        return (
            self.start
            + (cos - 1) @ self.a.astype(t.dtype)
            + sin @ self.b.astype(t.dtype)
        )


def _natural_second_derivatives(p: Array, h: float) -> Array:
    """Second derivatives at the knots of the natural cubic interpolating spline."""
    n = p.shape[0]
    m = n - 2
    if m <= 0:
        return jnp.zeros_like(p)
    rhs = 6.0 / h**2 * (p[2:] - 2 * p[1:-1] + p[:-2])  # (m, 2)
    dl = jnp.ones((m,), p.dtype).at[0].set(0.0)
    du = jnp.ones((m,), p.dtype).at[-1].set(0.0)
    d = 4.0 * jnp.ones((m,), p.dtype)
    inner = jax.lax.linalg.tridiagonal_solve(dl, d, du, rhs)
    z = jnp.zeros((1, 2), p.dtype)
    return jnp.concatenate([z, inner, z])


def _periodic_second_derivatives(p: Array, h: float) -> Array:
    """Second derivatives at the knots of the periodic cubic spline through
    `p[0], ..., p[n-1]` (with `p[n] = p[0]`); Sherman-Morrison on the cyclic system."""
    n = p.shape[0]
    rhs = 6.0 / h**2 * (jnp.roll(p, -1, 0) - 2 * p + jnp.roll(p, 1, 0))
    if n < 3:
        return jnp.zeros_like(p)
    # A = T + u v^T with T tridiagonal: corners handled by u = (g, 0.., 1), v = (1, 0..,
    # 1/g), g = -4.
    g = -4.0
    d = 4.0 * jnp.ones((n,), p.dtype)
    d = d.at[0].add(-g).at[-1].add(-1.0 / g)
    dl = jnp.ones((n,), p.dtype).at[0].set(0.0)
    du = jnp.ones((n,), p.dtype).at[-1].set(0.0)
    u = jnp.zeros((n, 1), p.dtype).at[0, 0].set(g).at[-1, 0].set(1.0)
    sol = jax.lax.linalg.tridiagonal_solve(dl, d, du, jnp.concatenate([rhs, u], 1))
    y, z = sol[:, :2], sol[:, 2]
    vy = y[0] + y[-1] / g
    vz = z[0] + z[-1] / g
    return y - jnp.outer(z, vy / (1.0 + vz))


class Spline(AbstractCurve):
    """C2 cubic spline interpolating `points` (P, 2) at the uniform times
    `t_i = i / (P - 1)`: natural end conditions, or periodic with `closed=True` (then
    `points[-1]` must equal `points[0]`; the loop is C2 there too). The knots are
    reported as `jump_ts` (the third derivative jumps there), so lifts keep their order.
    """

    points: Array
    closed: bool = eqx.field(static=True)

    def __init__(self, points: ArrayLikeOrSequence, closed: bool = False):
        self.points = _check_points("points", points, "Spline", 2)
        self.closed = bool(closed)
        if self.closed and self.points.shape[0] < 4:
            raise ValueError("Spline: a closed spline needs at least 4 points.")

    def _second(self, p: Array) -> Array:
        h = 1.0 / (p.shape[0] - 1)
        if self.closed:
            m = _periodic_second_derivatives(p[:-1], h)
            return jnp.concatenate([m, m[:1]])
        return _natural_second_derivatives(p, h)

    def __call__(self, t):
        t = _scalar_t(t)
        p = self.points.astype(t.dtype)
        n = p.shape[0]
        m = self._second(p)
        h = 1.0 / (n - 1)
        k, s = _segment(np.linspace(0.0, 1.0, n), t)
        a = 1.0 - s
        return (
            a * p[k]
            + s * p[k + 1]
            + h**2 / 6.0 * ((a**3 - a) * m[k] + (s**3 - s) * m[k + 1])
        )

    @property
    def jump_ts(self):
        n = self.points.shape[0]
        return np.linspace(0.0, 1.0, n)[1:-1] if n > 2 else None


class UserCurve(AbstractCurve):
    """Any jit-able function as a curve: `fn(t)` (or `fn(t, params)` when `params`, a
    pytree of arrays, is given; they are then differentiable and vmappable) returning
    chart coordinates of shape (2,). Optional static `jump_ts` lists break points.

    **Example:** `UserCurve(lambda t: jnp.stack([t, jnp.sin(3 * t)]))`.
    """

    fn: Callable = eqx.field(static=True)
    params: Any
    _jump_ts: tuple[float, ...] | None = eqx.field(static=True)

    def __init__(self, fn: Callable, params: Any = None, jump_ts=None):
        if not callable(fn):
            raise TypeError(f"UserCurve: `fn` must be callable, got {fn!r}.")
        self.fn = fn
        self.params = params
        if jump_ts is not None:
            jt = np.sort(np.asarray(jump_ts, dtype=np.float64).reshape(-1))
            if np.any((jt <= 0) | (jt >= 1)):
                raise ValueError(
                    "UserCurve: `jump_ts` must lie strictly inside (0, 1)."
                )
            jump_ts = tuple(float(x) for x in jt)
        self._jump_ts = jump_ts
        _check_user_curve(self)

    def __call__(self, t):
        t = _scalar_t(t)
        out = self.fn(t) if self.params is None else self.fn(t, self.params)
        return as_float(out)

    @property
    def jump_ts(self):
        return None if not self._jump_ts else np.asarray(self._jump_ts)


def _check_user_curve(curve: AbstractCurve) -> None:
    try:
        out = jax.eval_shape(curve, jnp.zeros(()))
    except Exception as e:  # noqa: BLE001 - re-raised with context
        raise TypeError(
            "The curve function could not be traced by JAX with a scalar t: "
            f"{type(e).__name__}: {e}. Write it with jax.numpy operations only "
            "(no Python `if` on values, no numpy/math calls on t)."
        ) from e
    shape = getattr(out, "shape", None)
    if shape != (2,):
        raise ValueError(
            "A curve must return chart coordinates of shape (2,), got "
            f"{shape if shape is not None else type(out).__name__}. "
            "Return jnp.stack([u, v])."
        )


def as_curve(curve: Any, check: bool = True) -> AbstractCurve:
    """A `jr.curves.AbstractCurve` as is; a bare callable wrapped in `UserCurve`.
    `check=False` skips tracing the curve to check its output shape (a compiled
    entry point checks it when its program is traced, once per structure)."""
    if isinstance(curve, AbstractCurve):
        if check:
            _check_user_curve(curve)
        return curve
    if callable(curve):
        return UserCurve(curve)
    raise TypeError(
        "Expected a curve: a jr.curves.AbstractCurve (Polyline, Circle, Arc, "
        f"FourierLoop, Spline, Geodesic, UserCurve) or a callable t -> q(t), got "
        f"{type(curve).__name__}."
    )


# ------------------------------------------------------------------------ geodesics


def _geodesic_rhs(t, y, args):
    """Geodesic equation in chart coordinates: the acceleration of f(q(t)) is normal,
    so `q'' = -(J^T J)^-1 J^T H[q', q']`."""
    surface, chart = args
    q, dq = y
    _, jac, hess = surface.jet(q, chart)
    acc = jnp.einsum("kij,i,j->k", hess, dq, dq)
    g = jac.T @ jac
    return dq, -inv2(g) @ (jac.T @ acc)


class Geodesic(AbstractCurve):
    """The geodesic of `surface` from `start` (chart coordinates in `chart`) with
    initial heading `heading` (radians, measured in the Gaussian frame at `start`
    from `x = f_u/|f_u|` towards `y`) and arc length `length`, at constant speed.

    Closed form on a `flat` surface such as `jr.Plane` (a straight line) and on a
    round sphere (`sphere_radius`, e.g. `jr.Sphere`: a great circle); otherwise the geodesic equation is integrated once at construction with diffrax
    (Dopri8, dense output), so build the curve inside the function you differentiate
    or vmap. `surface` must be the surface of the body the curve lies on.

    On the sphere, `point(t)` is the great circle itself, so `jr.lift` follows a
    geodesic through a pole of `chart` by re-expressing it in the other chart.
    """

    surface: AbstractSurface
    start: Float[Array, "2"]
    heading: Array
    length: Array
    chart: int = eqx.field(static=True)
    solution: diffrax.Solution | None

    def __init__(
        self,
        surface: AbstractSurface,
        start: ArrayLikeOrSequence,
        heading,
        length,
        chart: int = 0,
        *,
        rtol: float | None = None,
        atol: float | None = None,
    ):
        if not isinstance(surface, AbstractSurface):
            raise TypeError(
                f"Geodesic: expected a jaxroll surface, got {type(surface).__name__}."
            )
        if not (
            isinstance(chart, (int, np.integer)) and 0 <= chart < surface.num_charts
        ):
            raise ValueError(
                f"Geodesic: `chart` must be a Python int in 0..{surface.num_charts - 1}, "
                f"got {chart!r}."
            )
        self.surface = surface
        self.start = _check_vec2("start", start, "Geodesic")
        dtype = self.start.dtype
        self.heading = _check_scalar("heading", heading, "Geodesic").astype(dtype)
        self.length = _check_scalar("length", length, "Geodesic").astype(dtype)
        self.chart = int(chart)
        if surface.flat or surface.sphere_radius is not None:
            self.solution = None
        else:
            # The geodesic equation is integrated now: NaN here would only show up
            # as the solver's "maximum number of steps" error.
            finite = parameters_finite((surface, self.start, self.heading, self.length))
            self.start = eqx.error_if(
                self.start,
                ~finite,
                "Geodesic: `start`, `heading`, `length` and the surface's parameters "
                "must be finite, got NaN or inf.",
            )
            self.solution = self._integrate(rtol, atol)

    def _initial_velocity(self) -> Coords:
        g = self.surface.local_geometry(self.start, self.chart)
        e = jnp.stack([jnp.cos(self.heading), jnp.sin(self.heading)])
        return self.length * (inv2(g.metric) @ e)

    def _integrate(self, rtol, atol) -> diffrax.Solution:
        dtype = self.start.dtype
        tol = 1e-12 if dtype == jnp.float64 else 1e-6
        y0 = (self.start, self._initial_velocity())
        return diffrax.diffeqsolve(
            diffrax.ODETerm(_geodesic_rhs),
            diffrax.Dopri8(),
            t0=jnp.zeros((), dtype),
            t1=jnp.ones((), dtype),
            dt0=None,
            y0=y0,
            args=(self.surface, self.chart),
            saveat=diffrax.SaveAt(dense=True),
            stepsize_controller=diffrax.PIDController(
                rtol=tol if rtol is None else rtol, atol=tol if atol is None else atol
            ),
            max_steps=4096,
        )

    def _sphere_frame(self):
        first = self.surface.frame(self.start, self.chart)
        r = self.surface.sphere_radius.astype(self.start.dtype)
        p = first.point / r
        d = (
            jnp.cos(self.heading) * first.frame[:, 0]
            + jnp.sin(self.heading) * first.frame[:, 1]
        )
        return p, d, r

    def point(self, surface, chart, t):
        t = _scalar_t(t)
        if self.surface.sphere_radius is not None:
            p, d, r = self._sphere_frame()
            a = self.length * t / r
            return r * (jnp.cos(a) * p + jnp.sin(a) * d)
        return surface.embed(self(t), chart)

    def __call__(self, t):
        t = _scalar_t(t)
        if self.surface.flat:
            e = jnp.stack([jnp.cos(self.heading), jnp.sin(self.heading)])
            return self.start + self.length * t * e
        if self.surface.sphere_radius is not None:
            return self.surface.inverse(
                self.point(self.surface, self.chart, t), self.chart
            )
        return self.solution.evaluate(t)[0]

    def end_heading(self) -> Scalar:
        """Heading of the geodesic at its end, in the Gaussian frame there."""
        t1 = jnp.ones((), self.start.dtype)
        q1 = self(t1)
        g = self.surface.local_geometry(q1, self.chart)
        w = g.metric @ self.derivative(t1)
        return jnp.arctan2(w[1], w[0])


# ----------------------------------------------------------------- geodesic circles


class GeodesicCircle(AbstractCurve):
    """The circle of geodesic radius `radius` about `center` (chart coordinates in
    `chart` of `surface`), traversed once counter-clockwise seen from outside the
    body (clockwise with `clockwise=True`), starting in the direction `x = f_u/|f_u|`
    of the Gaussian frame at the centre: the loop of the paper's Proposition 4.2.

    On a round sphere (`surface.sphere_radius` is not None) the circle is exact, in
    closed form: `rho (cos(r/rho) c + sin(r/rho) (cos a x + sin a y))` with `c` the
    unit centre and `(x, y)` its Gaussian frame, and `point` is that circle in R^3
    (so `jr.lift` may follow it into the other chart). On any other surface it is the
    chart ellipse `center + radius M^-1 (cos a, sin a)` (`M` the metric at the
    centre, `a` running with the chart's orientation), a geodesic circle to first
    order in `radius` (exactly one on a flat surface). `closed_form` says which.

    **Example:** on the unit sphere rolling on a plane, `jr.holonomy` of
    `GeodesicCircle(jr.Sphere(1.0), jnp.zeros(2), 0.5)` (from its start point) is
    `-enclosed_curvature() = -2 pi (1 - cos 0.5) = -0.769171448`.
    """

    surface: AbstractSurface
    center: Float[Array, "2"]
    radius: Array
    chart: int = eqx.field(static=True)
    clockwise: bool = eqx.field(static=True)

    def __init__(
        self,
        surface: AbstractSurface,
        center: ArrayLikeOrSequence,
        radius,
        chart: int = 0,
        clockwise: bool = False,
    ):
        if not isinstance(surface, AbstractSurface):
            raise TypeError(
                "GeodesicCircle: expected a jaxroll surface, got "
                f"{type(surface).__name__}."
            )
        if not (
            isinstance(chart, (int, np.integer)) and 0 <= chart < surface.num_charts
        ):
            raise ValueError(
                "GeodesicCircle: `chart` must be a Python int in "
                f"0..{surface.num_charts - 1}, got {chart!r}."
            )
        self.surface = surface
        self.center = _check_vec2("center", center, "GeodesicCircle")
        self.radius = _check_scalar("radius", radius, "GeodesicCircle").astype(
            self.center.dtype
        )
        self.chart = int(chart)
        self.clockwise = bool(clockwise)

    @property
    def closed_form(self) -> bool:
        """Whether the curve is the exact circle of a round sphere (static); else it
        is the first-order chart ellipse."""
        return self.surface.sphere_radius is not None

    def _angle(self, t: Array) -> Array:
        return (-1.0 if self.clockwise else 1.0) * 2 * jnp.pi * t

    def point(self, surface, chart, t):
        t = _scalar_t(t)
        if not self.closed_form:
            return surface.embed(self(t), chart)
        g = geometry(self.surface, self.center, self.chart, check=False)
        rho = self.surface.sphere_radius.astype(self.center.dtype)
        a = self._angle(t)
        d = jnp.cos(a) * g.x + jnp.sin(a) * g.y
        s = self.radius / rho
        return jnp.cos(s) * g.point + rho * jnp.sin(s) * d

    def __call__(self, t):
        t = _scalar_t(t)
        if self.closed_form:
            return self.surface.inverse(
                self.point(self.surface, self.chart, t), self.chart
            )
        g = geometry(self.surface, self.center, self.chart, check=False)
        # counter-clockwise in (u, v) is counter-clockwise seen from outside in a
        # chart whose f_u x f_v points outward (orientation +1)
        a = self.surface.orientation(self.chart) * self._angle(t)
        return self.center + self.radius * (
            inv2(g.metric) @ jnp.stack([jnp.cos(a), jnp.sin(a)])
        )

    def enclosed_curvature(self) -> Array | None:
        """`int_R k dA` over the disk the circle bounds, in closed form:
        `2 pi (1 - cos(r / rho))` on a round sphere, negative for a clockwise circle
        (what `jr.curvature_integral(surface, circle, chart)` computes by
        quadrature); None where no closed form is known."""
        if not self.closed_form:
            return None
        rho = self.surface.sphere_radius.astype(self.center.dtype)
        value = 2 * jnp.pi * (1 - jnp.cos(self.radius / rho))
        return -value if self.clockwise else value


def step_controller(curve, dtype, stepsize_controller, rtol, atol, norm):
    """`(controller, adaptive)` for integrating along `curve`: `stepsize_controller`
    (default `diffrax.PIDController(rtol, atol, norm=norm)`), with the curve's
    `jump_ts` (corners) as clipped steps when it is adaptive, so that the solver
    steps exactly onto them. Shared by the chart lift and the rotation route."""
    controller = stepsize_controller
    if controller is None:
        controller = diffrax.PIDController(rtol=rtol, atol=atol, norm=norm)
    adaptive = isinstance(controller, diffrax.AbstractAdaptiveStepSizeController)
    jump_ts = curve.jump_ts
    if jump_ts is not None and adaptive:
        controller = diffrax.ClipStepSizeController(
            controller, jump_ts=jnp.asarray(jump_ts, dtype)
        )
    return controller, adaptive
