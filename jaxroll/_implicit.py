"""Surfaces given implicitly, `F(x) <= 0` inside the body, with an atlas built by the
library: `ImplicitSurface` (any jit-able `F`) and `Superquadric` (the grasping
literature's standard shape, with its inside-outside function).

The atlas is six central-projection charts, one per axis direction `+x, -x, +y, -y,
+z, -z` (a cube-sphere). Chart `i` with rotation `R_i = [a_i b_i n_i]` (`a_i x b_i =
n_i`, the axis direction) sends `q = (u, v)` to the ray direction

    d(q) = R_i (tan u, tan v, 1),    -U < u, v < U,  U = 1.4,

and the surface point is where that ray from the body's centre `c` crosses `F = 0`:

    f_i(q) = c + s(q) d(q),    F(c + s(q) d(q)) = 0.

So the body must be star-shaped about `c` (every ray from `c` leaves it once and
transversally): true of every convex body with `c` inside, of superquadrics and of most
fingertip shapes. `u` and `v` are angles (the angle of `d` to `n_i` in the planes
`(a_i, n_i)` and `(b_i, n_i)`), so domains do not depend on the size of the body. A
point whose largest coordinate about `c` is along `n_i` has `|u|, |v| <= pi/4` in
chart `i`, hence is at least `U - pi/4 = 0.61 > 0.5` inside it (the lift's default
`chart_margin`). Every `R_i` is a proper rotation, so `f_u x f_v` points out of the
body in every chart (`orientation = +1`); the outward normal is `grad F / |grad F|`.

Derivatives of the chart come from the implicit function theorem (docs/math.md
section 1's forms need only `f`, `J`, `H`): with `g = grad F(f)`, `A = Hess F(f)`,

    s_a = -s (g . d_a) / (g . d),
    s_ab = -(f_a^T A f_b + g . (s_a d_b + s_b d_a + s d_ab)) / (g . d),

`f_a = s_a d + s d_a`, `f_ab = s_ab d + s_a d_b + s_b d_a + s d_ab`. The root `s`
itself is an `optimistix.root_find` (bisection for a bracket, then Newton), which is
differentiable by the implicit function theorem; a `Superquadric` has it in closed
form (its inside-outside function is homogeneous). Transition maps go through R^3:
`inverse(point, i)` is `(atan2(y_a, y_n), atan2(y_b, y_n))`, `y = R_i^T (point - c)`.
"""

import abc
import math
from collections.abc import Callable, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike

from ._custom_types import Point
from ._forms import frame_from_jacobian, jet_from_columns
from ._misc import as_float, eps, safe_norm
from ._results import RESULTS, raise_if_failed
from ._stored import eager_program, stored_program
from ._surface import (
    AbstractSurface,
    _chart_constant,
    _chart_switch,
    _check_point,
    _is_concrete,
    _param,
    _positive_param,
)

# Half-width of every chart's domain (angles, radians); see the module docstring.
_U = 1.4
_DOMAIN = ((-_U, -_U), (_U, _U))

# Columns (a_i, b_i, n_i) of chart i's rotation, a_i x b_i = n_i: +x, -x, +y, -y, +z,
# -z.
_EX, _EY, _EZ = np.eye(3)
_AXES = (
    (_EY, _EZ, _EX),
    (_EZ, _EY, -_EX),
    (_EZ, _EX, _EY),
    (_EX, _EZ, -_EY),
    (_EX, _EY, _EZ),
    (_EY, _EX, -_EZ),
)
_ROTATIONS = tuple(np.stack(cols, axis=1) for cols in _AXES)
_CHART_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")


def _rotation(i, dtype) -> Array:
    """`R_i` (3, 3) of chart `i`, a Python int or a traced index: the chart enters
    only through this constant, so the hooks take a traced chart without a
    `lax.switch` over six copies of the ray root (`branch_free_charts`)."""
    return _chart_constant(_ROTATIONS, i, dtype)


def _direction(q, i):
    """`d(q)` of chart `i` and its derivatives `d_u, d_v, d_uu, d_vv` (`d_uv = 0`)."""
    R = _rotation(i, q.dtype)
    tu, tv = jnp.tan(q[0]), jnp.tan(q[1])
    su, sv = 1 + tu**2, 1 + tv**2
    d = R @ jnp.stack([tu, tv, jnp.ones_like(tu)])
    return (
        d,
        R[:, 0] * su,
        R[:, 1] * sv,
        R[:, 0] * (2 * tu * su),
        R[:, 1] * (2 * tv * sv),
    )


def _gradient_hessian(F: Callable, x: Point) -> tuple[Array, Array]:
    """`grad F(x)` (3,) and `Hess F(x)` (3, 3) from one forward pass over `grad F`."""
    basis = jnp.eye(3, dtype=x.dtype)
    return jax.vmap(lambda e: jax.jvp(jax.grad(F), (x,), (e,)), out_axes=(None, 0))(
        basis
    )


class _AbstractImplicit(AbstractSurface):
    """A star-shaped body `F(x) <= 0` in the six central-projection charts of this
    module's docstring. Subclasses give `_value(x)` (F, a scalar), `_center(dtype)`
    and `_ray(w)`: the distance from the centre to the surface along the unit
    direction `w` (NaN where it cannot be found, which the status functions report
    as a singular chart)."""

    @abc.abstractmethod
    def _value(self, x: Point) -> Array:
        """`F(x)`, a scalar: negative inside the body, zero on its surface."""

    @abc.abstractmethod
    def _center(self, dtype) -> Point:
        """The point `c` the body is star-shaped about (3,)."""

    @abc.abstractmethod
    def _ray(self, w: Point) -> Array:
        """Distance `t` with `F(c + t w) = 0` for a unit direction `w` (3,)."""

    @property
    def branch_free_charts(self) -> bool:
        return True

    @property
    def num_charts(self) -> int:
        return 6

    def domain(self, i):
        return _DOMAIN

    def orientation(self, i):
        return 1

    @eager_program(arrays=("point",))
    def value(self, point: Point) -> Array:
        """The implicit function `F(point)`: negative inside, zero on the surface,
        positive outside. `point` (3,), in the body's frame; batch with `vmap`."""
        return self._value(_check_point(point))

    @eager_program(arrays=("point",))
    def project(self, point: Point) -> Point:
        """The point of the surface on the ray from the centre through `point` (3,)
        (its radial projection; `point` must differ from the centre). Batch with
        `jax.vmap`."""
        y = _check_point(point) - self._center(point.dtype)
        w = y / safe_norm(y)
        return self._center(point.dtype) + self._ray(w) * w

    def _point(self, q, i):
        d, du, dv, duu, dvv = _direction(q, i)
        nd = safe_norm(d)
        s = self._ray(d / nd) / nd
        return self._center(q.dtype) + s * d, s, (d, du, dv, duu, dvv)

    def _embed(self, q, i):
        return self._point(q, i)[0]

    def _first(self, q, i, g_fn):
        x, s, (d, du, dv, duu, dvv) = self._point(q, i)
        g, extra = g_fn(x)
        den = jnp.dot(g, d)
        s_u = -s * jnp.dot(g, du) / den
        s_v = -s * jnp.dot(g, dv) / den
        fu = s_u * d + s * du
        fv = s_v * d + s * dv
        return x, s, (d, du, dv, duu, dvv), g, extra, den, (s_u, s_v, fu, fv)

    def _frame(self, q, i):
        x, _, _, _, _, _, (_, _, fu, fv) = self._first(
            q, i, lambda x: (jax.grad(self._value)(x), None)
        )
        return frame_from_jacobian(x, jnp.stack([fu, fv], axis=1), 1.0)

    def _jet(self, q, i):
        x, s, (d, du, dv, duu, dvv), g, A, den, (s_u, s_v, fu, fv) = self._first(
            q, i, lambda x: _gradient_hessian(self._value, x)
        )
        r_uu = 2 * s_u * du + s * duu
        r_uv = s_u * dv + s_v * du
        r_vv = 2 * s_v * dv + s * dvv
        s_uu = -(fu @ A @ fu + jnp.dot(g, r_uu)) / den
        s_uv = -(fu @ A @ fv + jnp.dot(g, r_uv)) / den
        s_vv = -(fv @ A @ fv + jnp.dot(g, r_vv)) / den
        return jet_from_columns(
            x, fu, fv, s_uu * d + r_uu, s_uv * d + r_uv, s_vv * d + r_vv
        )

    @eager_program(arrays=("point",))
    def inverse(self, point, chart=0):
        """Chart coordinates of the point where the ray from the centre through
        `point` meets the surface (exact for a point on the surface): `(atan2(y_a,
        y_n), atan2(y_b, y_n))`, `y = R_i^T (point - c)`. A point behind the chart's
        axis gets `|u| or |v| > pi/2`, outside the domain."""
        point = _check_point(point)

        def inv(x, i):
            y = _rotation(i, x.dtype).T @ (x - self._center(x.dtype))
            return jnp.stack([jnp.arctan2(y[0], y[2]), jnp.arctan2(y[1], y[2])])

        return _chart_switch(self, chart, inv, point)

    def locate(
        self, point: Point, *, tol: float | None = None, throw: bool = True
    ) -> tuple[Array, Array]:
        """The chart farthest from its edge at a point of the surface given in R^3,
        and the point's coordinates there: `(chart, q)` (int32 scalar, (2,)).

        `point` must lie on the surface: its first-order distance `|F(x)| / |grad
        F(x)|` must be at most `tol` times its distance from the centre (default
        `1e-8` in float64, `1e-4` in float32), else `RESULTS.not_on_surface`
        (raised as `jr.JaxrollError` with `throw=True`; with `throw=False` use
        `surface.locate_result`). Batch with `jax.vmap`.

        **Example:** `jr.Superquadric(1, 1, 1, 0.5, 0.5).locate(jnp.array([0.0,
        0.0, 1.0]))` is chart 4 (`+z`) at `q = (0, 0)`.
        """
        chart, q, result = _locate(self, _check_point(point), tol)
        return raise_if_failed((chart, q), result, f"{type(self).__name__}: ", throw)

    def locate_result(self, point: Point, *, tol: float | None = None) -> RESULTS:
        """The `RESULTS` item of `locate` for `point` (`successful` or
        `not_on_surface`), for use with `throw=False`."""
        return _locate(self, _check_point(point), tol)[2]


@stored_program
@eqx.filter_jit
def _locate(surface: _AbstractImplicit, point, tol):
    dtype = point.dtype
    if tol is None:
        tol = 1e-8 if dtype == jnp.float64 else 1e-4
    y = point - surface._center(dtype)
    axis = jnp.argmax(jnp.abs(y))
    chart = (2 * axis + (y[axis] < 0)).astype(jnp.int32)
    q = surface.inverse(point, chart)
    value, grad = jax.value_and_grad(surface._value)(point)
    distance = jnp.abs(value) / safe_norm(grad)
    ok = jnp.isfinite(distance) & (distance <= tol * safe_norm(y))
    result = RESULTS.where(ok, RESULTS.successful, RESULTS.not_on_surface)
    return chart, q, result


# ------------------------------------------------------------------- user bodies


def _ray_residual(t, args):
    surface, c, w = args
    return surface._value(c + t * w)


def _ray_root(surface: "ImplicitSurface", w: Point) -> Array:
    """Distance `t` in `(0, bound)` with `F(c + t w) = 0`: bisection to a bracket of
    width `bound * 2^-20`, then Newton clipped to it (`optimistix`, differentiable by
    the implicit function theorem in `w` and the surface's parameters). NaN when
    `F(c) >= 0` or `F(c + bound w) <= 0` (no sign change on the ray) or Newton fails.
    """
    dtype = w.dtype
    bound = jnp.asarray(surface.bound, dtype)
    zero = jnp.zeros((), dtype)
    # The surface travels in `args` (a pytree), not in a closure: the residual is one
    # module-level function, so optimistix sees the same `fn` for every surface.
    args = (surface, surface._center(dtype), w)
    coarse = optx.root_find(
        _ray_residual,
        optx.Bisection(rtol=0.0, atol=0.0, flip=False),
        bound / 2,
        jax.lax.stop_gradient(args),
        options=dict(lower=zero, upper=bound),
        max_steps=20,
        throw=False,
    )
    t0 = jax.lax.stop_gradient(coarse.value)
    tol = 100 * eps(dtype)
    sol = optx.root_find(
        _ray_residual,
        optx.Newton(rtol=tol, atol=tol),
        t0,
        args,
        options=dict(lower=zero, upper=bound),
        max_steps=32,
        throw=False,
    )
    bracketed = (_ray_residual(zero, args) < 0) & (_ray_residual(bound, args) > 0)
    ok = bracketed & (sol.result == optx.RESULTS.successful)
    return jnp.where(ok, sol.value, jnp.nan)


class ImplicitSurface(_AbstractImplicit):
    """The surface `F(x) = 0` of the body `F(x) <= 0`, with the six-chart atlas of
    central projections built by the library (see `jaxroll._implicit`'s docstring):
    lifts, brackets, holonomy and planning work on it with no chart written by hand.

    **Arguments:**
    - `F`: a jit-able function `R^3 -> R` (`F(x)` or `F(x, params)`), negative inside
      the body, zero on its surface, with a non-zero gradient there and continuous
      second derivatives (the curvature needs them): an algebraic surface, a
      superquadric's inside-outside function, a smooth signed distance function.
    - `params`: a pytree of arrays passed to `F` (differentiable, vmappable).
    - `center`: a point (3,) that the body is star-shaped about (every ray from it
      crosses the surface once, transversally); `F(center) < 0`. Default the origin.
    - `bound`: a radius such that the body lies inside the ball of radius `bound`
      about `center` (the root search looks for the surface on `(0, bound)`).
    - `strictly_convex`: declare that the body is closed and strictly convex
      (planners may then use the convex-on-plane route).

    Chart `i` (0..5 for `+x, -x, +y, -y, +z, -z`) has domain `(-1.4, 1.4)^2` (angles);
    every point is at least 0.61 inside some chart. A ray on which the surface
    cannot be found gives NaN, which `jr.geometry`, `pair.status` and the lifts report
    as `RESULTS.chart_singular`.

    **Example:** the ellipsoid `x^2 + y^2/4 + z^2/9 <= 1`:

        jr.ImplicitSurface(lambda x: x[0]**2 + x[1]**2/4 + x[2]**2/9 - 1, bound=4.0)
    """

    fn: Callable = eqx.field(static=True)
    params: Any
    center: Array
    bound: float = eqx.field(static=True)
    is_strictly_convex: bool = eqx.field(static=True)

    def __init__(
        self,
        F: Callable,
        params: Any = None,
        *,
        center: Sequence[float] | ArrayLike = (0.0, 0.0, 0.0),
        bound: float = 10.0,
        strictly_convex: bool = False,
    ):
        if not callable(F):
            raise TypeError(f"ImplicitSurface: `F` must be callable, got {F!r}.")
        self.fn = F
        self.params = jax.tree_util.tree_map(_param, params)
        self.center = as_float(center)
        if self.center.shape != (3,):
            raise ValueError(
                "ImplicitSurface: `center` must be a point of shape (3,), got shape "
                f"{self.center.shape}."
            )
        bound = float(bound)
        if not (math.isfinite(bound) and bound > 0):
            raise ValueError(
                f"ImplicitSurface: `bound` must be a positive finite radius, got "
                f"{bound!r}."
            )
        self.bound = bound
        self.is_strictly_convex = bool(strictly_convex)
        self._check_fn()

    def _check_fn(self) -> None:
        x = jnp.zeros(3)
        try:
            out = jax.eval_shape(self._value, x)
        except Exception as e:  # noqa: BLE001 - re-raised with context
            raise TypeError(
                "ImplicitSurface: `F` could not be traced by JAX with x of shape "
                f"(3,): {type(e).__name__}: {e}. Write it with jax.numpy operations "
                "only (no Python `if` on values, no numpy/math calls on x)."
            ) from e
        if not hasattr(out, "shape") or out.shape != ():
            shape = getattr(out, "shape", type(out).__name__)
            raise ValueError(
                "ImplicitSurface: `F` must return a scalar (shape ()), got shape "
                f"{shape}. Return e.g. jnp.sum(x**2) - 1, not x**2 - 1."
            )
        if not jnp.issubdtype(out.dtype, jnp.floating):
            raise TypeError(
                f"ImplicitSurface: `F` must return a real float, got dtype {out.dtype}."
            )
        leaves = jax.tree_util.tree_leaves((self.params, self.center))
        if not all(_is_concrete(x) for x in leaves):
            return
        c = self.center
        inside = float(self._value(c))
        if not inside < 0:
            raise ValueError(
                f"ImplicitSurface: the centre {np.asarray(c).tolist()} must be inside "
                f"the body (F(center) < 0), got F(center) = {inside}. Pass "
                "`center=` a point the body is star-shaped about."
            )
        probes = np.concatenate([np.eye(3), -np.eye(3)]) * self.bound
        outside = np.asarray(
            jax.vmap(self._value)(c[None, :] + jnp.asarray(probes, c.dtype))
        )
        if not np.all(outside > 0):
            raise ValueError(
                "ImplicitSurface: the body must lie inside the ball of radius "
                f"`bound` = {self.bound} about the centre, but F <= 0 at "
                f"{probes[~(outside > 0)].tolist()} from it. Increase `bound`."
            )

    @property
    def strictly_convex(self) -> bool:
        return self.is_strictly_convex

    def _value(self, x):
        out = self.fn(x) if self.params is None else self.fn(x, self.params)
        return jnp.asarray(out, x.dtype)

    def _center(self, dtype):
        return self.center.astype(dtype)

    def _ray(self, w):
        return _ray_root(self, w)


# ------------------------------------------------------------------ superquadric


def _even_power(e: float) -> int | None:
    """`2 / e` when it is an even integer (then `|x|^(2/e)` is the polynomial
    `x^(2/e)`), else None."""
    p = 2.0 / e
    n = round(p)
    return n if abs(p - n) < 1e-12 and n % 2 == 0 else None


def _safe_pow(x: Array, p: float) -> Array:
    """`x^p` for `x >= 0`, `p > 0`, with value and every derivative 0 at `x = 0`
    (the double-where trick: no `0 * inf` under autodiff). Exact for the derivatives
    of order below `p` that `|x|^p` has at 0."""
    positive = x > 0
    return jnp.where(positive, jnp.where(positive, x, 1.0) ** p, 0.0)


def _abs_power(x: Array, e: float) -> Array:
    """`|x|^(2/e)`: a polynomial when `2/e` is an even integer, else `(x^2)^(1/e)`."""
    n = _even_power(e)
    return x**n if n is not None else _safe_pow(x * x, 1.0 / e)


class Superquadric(_AbstractImplicit):
    """The superquadric (superellipsoid) with semi-axes `a, b, c` and shape exponents
    `e1` (north-south) and `e2` (east-west), the body `F(x) <= 0` of its
    inside-outside function (Barr 1981)

        F(x, y, z) = (|x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1) - 1,

    in the six central-projection charts of `jr.ImplicitSurface` (centre the
    origin). `F + 1` is homogeneous of degree `2/e1`, so the chart's ray has the
    closed form `t(w) = (F(w) + 1)^(-e1/2)` (no root search).

    **Which exponents:** `F` is C^2 (so the surface has continuous curvature) and the
    body convex for `0 < e1 < 1, 0 < e2 <= 1`, and for `e1 = e2 = 1` (the ellipsoid
    `x^2/a^2 + y^2/b^2 + z^2/c^2 <= 1`). These are accepted (with `e >= 0.1`: smaller
    exponents make `2/e > 20` and curvatures that float32 cannot carry). Rejected
    with a `ValueError`: `e > 1` (pointed edges or corners on the axes: unbounded
    curvature there; `e > 2` is not even convex) and `e1 = 1` with `e2 != 1` (the
    curvature is discontinuous at the poles). For `e < 1` the body is convex but not
    strictly: one principal curvature vanishes on the sections by the planes `x = 0`,
    `y = 0` (if `e2 < 1`) and `z = 0` (if `e1 < 1`), so on a plane the relative
    curvature is singular there; roll a ball (a fingertip) on it instead. Only
    `e1 = e2 = 1` declares `strictly_convex`. The exponents are static (they choose
    the formula: `|x|^(2/e)` is the polynomial `x^(2/e)` when `2/e` is even, as for
    `e = 1, 1/2, 1/3`, the smoothest cases); `a, b, c` are array fields
    (differentiable, vmappable).

    **Example:** a rounded box fingertip object `jr.Superquadric(1.0, 0.8, 0.6, 0.5,
    0.5)`, i.e. `x^4 + (y/0.8)^4 + (z/0.6)^4 <= 1`.
    """

    a: Array
    b: Array
    c: Array
    e1: float = eqx.field(static=True)
    e2: float = eqx.field(static=True)

    def __init__(
        self,
        a: ArrayLike = 1.0,
        b: ArrayLike = 1.0,
        c: ArrayLike = 1.0,
        e1: float = 1.0,
        e2: float = 1.0,
    ):
        self.a, self.b, self.c = (
            _positive_param(name, val, "Superquadric")
            for name, val in (("a", a), ("b", b), ("c", c))
        )
        self.e1, self.e2 = _check_exponents(e1, e2)

    @property
    def strictly_convex(self) -> bool:
        return self.e1 == 1.0 and self.e2 == 1.0

    def _value(self, x):
        a, b, c = (p.astype(x.dtype) for p in (self.a, self.b, self.c))
        return self._homogeneous(x / jnp.stack([a, b, c])) - 1

    def _homogeneous(self, y):
        """`F + 1` at the scaled point `y = (x/a, y/b, z/c)`."""
        s = _abs_power(y[0], self.e2) + _abs_power(y[1], self.e2)
        ratio = self.e2 / self.e1
        k = round(ratio)
        if abs(ratio - k) < 1e-12:
            s = s**k
        else:
            s = _safe_pow(s, ratio)
        return s + _abs_power(y[2], self.e1)

    def _center(self, dtype):
        return jnp.zeros(3, dtype)

    def _ray(self, w):
        return (self._value(w) + 1) ** (-self.e1 / 2)


def _check_exponents(e1, e2) -> tuple[float, float]:
    out = []
    for name, e in (("e1", e1), ("e2", e2)):
        if isinstance(e, jax.core.Tracer) or (
            hasattr(e, "shape") and np.shape(e) != ()
        ):
            raise TypeError(
                f"Superquadric: `{name}` must be a Python number (the exponents are "
                f"static: they choose the formula), got {e!r}. Vmap over a, b, c "
                "only."
            )
        try:
            e = float(e)
        except (TypeError, ValueError):
            raise TypeError(
                f"Superquadric: `{name}` must be a number, got {e!r}."
            ) from None
        if not (math.isfinite(e) and 0.1 <= e <= 1.0):
            raise ValueError(
                f"Superquadric: `{name}` = {e!r} is not supported; need 0.1 <= "
                f"{name} <= 1. For e > 1 the surface has edges or corners on the axes "
                "with unbounded curvature (e > 2 is not even convex); e < 0.1 is too "
                "box-like for the curvatures to be carried accurately."
            )
        out.append(e)
    e1, e2 = out
    if e1 == 1.0 and e2 != 1.0:
        raise ValueError(
            f"Superquadric: e1 = 1 with e2 = {e2} has discontinuous curvature at the "
            "poles (0, 0, +-c); use e1 < 1, or e1 = e2 = 1 (the ellipsoid)."
        )
    return e1, e2
