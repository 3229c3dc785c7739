"""Surfaces as atlases of jit-able charts.

A surface is an `equinox.Module` holding its shape parameters as array fields (so they
can be differentiated and vmapped) and a fixed number of charts `f_i: U_i -> R^3`, each
with a box domain `U_i = (lower, upper)` and an orientation sign chosen so that the
Gaussian frame's normal points *out* of the body (docs/math.md section 1).

Chart indices may be Python ints (static dispatch) or traced integer arrays
(`jax.lax.switch`), so lifts can change chart under `jit` and `vmap`.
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

from ._custom_types import ChartIndex, Coords, Point
from ._forms import (
    Forms,
    Geometry,
    PointFrame,
    autodiff_jacobian,
    autodiff_jet,
    forms_from_jet,
    frame_from_jacobian,
    jet_from_columns,
)
from ._misc import as_float, safe_norm, static_int
from ._stored import eager_program

_INF = math.inf


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _check_positive(name: str, value: Any, cls: str) -> None:
    """Trace-time check of a shape parameter (skipped for tracers)."""
    if not _is_concrete(value):
        return
    arr = np.asarray(value)
    if not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise TypeError(
            f"{cls}: `{name}` must be a number (real, not bool or complex), got "
            f"{value!r}."
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{cls}: `{name}` must be finite, got {value!r}.")
    if not np.all(arr > 0):
        raise ValueError(
            f"{cls}: `{name}` must be positive, got {value!r}. "
            "Radii and semi-axes are lengths > 0."
        )


def _param(x) -> Array:
    return as_float(x)


def _positive_param(name: str, value: Any, cls: str) -> Array:
    """A shape parameter as a float array, checked to be positive: at trace time when
    concrete, with `eqx.error_if` when traced (NaN passes, so that lifts report it as
    `RESULTS.nonfinite_input` per batch element)."""
    _check_positive(name, value, cls)
    x = _param(value)
    if _is_concrete(value):
        return x
    return eqx.error_if(
        x,
        jnp.isfinite(x) & ~(x > 0),
        f"{cls}: `{name}` must be positive, got a value <= 0. Radii and semi-axes "
        "are lengths > 0.",
    )


def _check_chart(surface: "AbstractSurface", chart: ChartIndex) -> None:
    if isinstance(chart, (int, np.integer)) and not isinstance(chart, bool):
        if not 0 <= int(chart) < surface.num_charts:
            raise ValueError(
                f"{type(surface).__name__} has charts 0..{surface.num_charts - 1}, "
                f"got chart={int(chart)}."
            )
    else:
        chart = jnp.asarray(chart)
        if chart.shape != () or not jnp.issubdtype(chart.dtype, jnp.integer):
            raise TypeError(
                "`chart` must be a Python int or a scalar integer array, got "
                f"shape {chart.shape} and dtype {chart.dtype}."
            )
        # A traced index out of range has an empty domain (see `_domain_arrays`).
        if _is_concrete(chart) and not 0 <= int(chart) < surface.num_charts:
            raise ValueError(
                f"{type(surface).__name__} has charts 0..{surface.num_charts - 1}, "
                f"got chart={int(chart)}."
            )


def _check_q(q) -> Array:
    q = as_float(q)
    if q.shape != (2,):
        raise ValueError(
            f"Chart coordinates `q` must have shape (2,), got shape {q.shape}. "
            "Use jax.vmap for batches."
        )
    return q


def _check_point(point) -> Array:
    point = as_float(point)
    if point.shape != (3,):
        raise ValueError(
            f"A point in R^3 must have shape (3,), got shape {point.shape}. "
            "Use jax.vmap for batches."
        )
    return point


class AbstractSurface(eqx.Module):
    """A surface given by an atlas of charts, and the owner of its local geometry.

    Subclasses implement `num_charts`, `domain(i)`, `orientation(i)` and
    `_embed(q, i)` for a static chart index `i`. They may override, for a static
    `i`, the hooks the library reads local geometry through (each has a generic
    default built from `_embed`):

    - `_jet(q, i)`: `(f, J, H)`, the chart and its first and second derivatives
      (default: nested forward-mode autodiff);
    - `_frame(q, i)`: a `jr.PointFrame`, the point, Gaussian frame and regularity
      from first derivatives only (default: two jvps of `_embed`);
    - `_geometry(q, i)`: a `jr.Geometry`, the frame and forms (default: the formulas
      of docs/math.md section 1 applied to `_jet`);
    - `_forms(q, i)`: a `jr.Forms`, the metric, curvature and torsion alone, what
      the rolling equations read (default: those of `_geometry`);
    - `inverse(point, chart)` with a closed form (default: Gauss-Newton).

    The public methods (`embed`, `jet`, `frame`, `local_geometry`, `forms`,
    `inverse`) take
    `(q, chart)` with a Python int chart (calls the hook for that chart) or a traced
    integer (`lax.switch` over the atlas), through one dispatch (`_chart_switch`).
    Lifts, brackets, poses and planners read geometry only through them, so a
    surface that overrides a hook gets its fast path everywhere.
    """

    @property
    @abc.abstractmethod
    def num_charts(self) -> int:
        """Number of charts in the atlas (static)."""

    @abc.abstractmethod
    def domain(self, i: int) -> tuple[tuple[float, float], tuple[float, float]]:
        """`((u_lo, v_lo), (u_hi, v_hi))` of chart `i`: the open box `lo < q < hi`."""

    def orientation(self, i: int) -> int:
        """+1 if `f_u x f_v` points out of the body in chart `i`, -1 if inward."""
        return 1

    @abc.abstractmethod
    def _embed(self, q: Coords, i: int) -> Point:
        """`f_i(q)` for a static chart index `i`."""

    # ------------------------------------------------------------ capabilities
    # Static facts about the whole surface that let planners and lifts pick a
    # better formulation. They describe the shape, not the class: a user's surface
    # that is a round sphere in the paper's charts may say so and gets the same
    # routes as `jr.Sphere`.

    @property
    def flat(self) -> bool:
        """Whether the surface is the plane `z = 0` of its body frame in one chart
        that is an isometry, `f(u, v) = (u, v, 0)` with normal `+z` (so `M = I`,
        `K = 0`, `T = 0` everywhere): what Algorithm 4.1 assumes of obj2."""
        return False

    @property
    def sphere_radius(self) -> Array | None:
        """The radius if the surface is a round sphere centred at the body origin in
        the paper's two charts (docs/math.md section 1), else None: the rolling equations
        of such a ball are linear on SO(3) (closed-form lifts, Algorithm 4.1)."""
        return None

    @property
    def branch_free_charts(self) -> bool:
        """Whether the chart hooks (`_embed`, `_jet`, and `_frame`, `_geometry` and
        `inverse` where overridden) take a traced chart index themselves, with the
        chart entering only as an index into constants (signs, permutations,
        shifts) and no Python branch on it. The one chart dispatch then calls the
        hook once instead of building a `lax.switch` over the atlas, whose every
        branch nested jvps (lifts, brackets, planners) would carry. False by
        default: a surface says so only when its hooks are written that way."""
        return False

    @property
    def strictly_convex(self) -> bool:
        """Whether the surface is closed and strictly convex (positive definite
        curvature form everywhere, outward normals), so that it rolls on a plane
        with an invertible relative curvature at every configuration."""
        return False

    # ------------------------------------------------------- local geometry hooks

    def _jet(self, q: Coords, i: int) -> tuple[Point, Array, Array]:
        """`(f, J, H)` of chart `i` at `q`: the point (3,), `J = [f_u f_v]` (3, 2)
        and `H[:, a, b] = d^2 f / dq_a dq_b` (3, 2, 2). Default: nested forward-mode
        autodiff of `_embed`; built-ins override it with explicit derivatives, which
        makes the Lie brackets (three more jvps on top) cheaper to compile and run.
        """
        return autodiff_jet(lambda q: self._embed(q, i), q)

    def _frame(self, q: Coords, i: int) -> PointFrame:
        """Point, Gaussian frame and `normal_scale` of chart `i` at `q` from first
        derivatives only (poses and contact solvers differentiate this once more,
        so it should not carry the second derivatives). Default: two jvps of
        `_embed`; the sphere and the plane override it with closed forms."""
        point, jac = autodiff_jacobian(lambda q: self._embed(q, i), q)
        return frame_from_jacobian(point, jac, float(self.orientation(i)))

    def _geometry(self, q: Coords, i: int) -> Geometry:
        """Frame and forms of chart `i` at `q` (docs/math.md section 1). Default: the
        generic formulas applied to `_jet`; the sphere and the plane override it
        with closed forms. An override must agree with the default (tests check
        every built-in)."""
        val, jac, hess = self._jet(q, i)
        return forms_from_jet(val, jac, hess, float(self.orientation(i)))

    def _forms(self, q: Coords, i: int) -> Forms:
        """Metric, curvature and torsion of chart `i` at `q`, the forms Montana's
        equations read. Default: those of `_geometry`. A closed form (the sphere, the
        plane) leaves out the frame and the point, which the rolling fields do not
        read but whose derivatives nested jvps (Lie brackets, lifts under
        differentiation) would otherwise trace. An override must agree with
        `_geometry` (tests check every built-in)."""
        g = self._geometry(q, i)
        return Forms(metric=g.metric, curvature=g.curvature, torsion=g.torsion)

    def _uses_default(self, hook: str) -> bool:
        """Whether `hook` (`"_frame"`, `"_geometry"` or `"_forms"`) is the generic default in
        every chart (static). The defaults' formulas do not depend on the chart, so
        with a traced chart only the chart's derivatives need the switch."""
        return getattr(type(self), hook) is getattr(AbstractSurface, hook)

    # ---------------------------------------------------------------- public API

    @eager_program(arrays=("q",))
    def embed(self, q: Coords, chart: ChartIndex = 0) -> Point:
        """The point `f_chart(q)` in R^3, in the body's own frame. Shape (3,)."""
        _check_chart(self, chart)
        return _chart_switch(self, chart, self._embed, _check_q(q))

    @eager_program(arrays=("q",))
    def jet(self, q: Coords, chart: ChartIndex = 0) -> tuple[Point, Array, Array]:
        """`(f, J, H)` of the chart at `q`: the point (3,), `J = [f_u f_v]` (3, 2)
        and `H[:, a, b] = d^2 f / dq_a dq_b` (3, 2, 2) (the surface's `_jet`)."""
        _check_chart(self, chart)
        return _chart_switch(self, chart, self._jet, _check_q(q))

    @eager_program(arrays=("q",))
    def frame(self, q: Coords, chart: ChartIndex = 0) -> PointFrame:
        """First-order local data at `q`: a `jr.PointFrame` (point (3,), Gaussian
        frame `[x y n]` (3, 3), `normal_scale`), the same frame as
        `local_geometry` at a lower cost. No value checks (see `jr.geometry`).

        **Example:** `jr.Sphere(2.0).frame(jnp.zeros(2)).frame[:, 2]` is the
        outward normal `(1, 0, 0)`."""
        _check_chart(self, chart)
        q = _check_q(q)
        if _static_chart(chart) is None and self._uses_default("_frame"):
            # A traced chart: the switch inside the jvps (over the embeddings only)
            # and the frame formula once, not once per branch.
            point, jac = autodiff_jacobian(lambda q: self.embed(q, chart), q)
            return frame_from_jacobian(
                point, jac, self.orientation_sign(chart, q.dtype)
            )
        return _chart_switch(self, chart, self._frame, q)

    @eager_program(arrays=("q",))
    def local_geometry(self, q: Coords, chart: ChartIndex = 0) -> Geometry:
        """The `jr.Geometry` (frame, metric, curvature, torsion, ...) at `q` in
        `chart` (docs/math.md section 1), without value checks: for code that reports
        singular points itself (lifts, result codes). `jr.geometry(surface, q,
        chart)` is the checked version."""
        _check_chart(self, chart)
        q = _check_q(q)
        if _static_chart(chart) is None and self._uses_default("_geometry"):
            # A traced chart: switch over the jets only and apply the forms once
            # (half the code under the derivatives that lifts and planners take).
            val, jac, hess = self.jet(q, chart)
            sign = self.orientation_sign(chart, q.dtype)
            return forms_from_jet(val, jac, hess, sign)
        return _chart_switch(self, chart, self._geometry, q)

    # Not a nested call inside traces: the sphere's closed form nested under the Lie
    # brackets' jvps compiled to a bracket frame that ran 6-20 % slower (fastest of
    # 30 runs, 3 alternating rounds; `eager_program`). The default route's
    # `local_geometry` is nested anyway.
    @eager_program(arrays=("q",), nested=False)
    def forms(self, q: Coords, chart: ChartIndex = 0) -> Forms:
        """The `jr.Forms` (metric, curvature, torsion; docs/math.md section 1) at `q`
        in `chart`: the fields of `local_geometry` that the rolling equations read,
        from the surface's `_forms` hook (closed form on the sphere and the plane).
        No value checks."""
        _check_chart(self, chart)
        q = _check_q(q)
        if self._uses_default("_forms"):
            g = self.local_geometry(q, chart)
            return Forms(metric=g.metric, curvature=g.curvature, torsion=g.torsion)
        return _chart_switch(self, chart, self._forms, q)

    def orientation_sign(self, chart: ChartIndex, dtype=None) -> Array:
        signs = [self.orientation(i) for i in range(self.num_charts)]
        if _static_chart(chart) is not None:
            return jnp.asarray(signs[_static_chart(chart)], dtype=dtype)
        return jnp.asarray(signs, dtype=dtype)[chart]

    def _domain_arrays(self, chart: ChartIndex, dtype) -> tuple[Array, Array]:
        if _static_chart(chart) is not None:
            lo, hi = self.domain(_static_chart(chart))
            return jnp.asarray(lo, dtype), jnp.asarray(hi, dtype)
        los = jnp.asarray([self.domain(i)[0] for i in range(self.num_charts)], dtype)
        his = jnp.asarray([self.domain(i)[1] for i in range(self.num_charts)], dtype)
        # An index out of range has an empty domain, so points "in" it are outside
        # (status 2) instead of silently read in a clamped chart.
        valid = (chart >= 0) & (chart < self.num_charts)
        inf = jnp.full((2,), jnp.inf, dtype)
        return (
            jnp.where(valid, los[chart], inf),
            jnp.where(valid, his[chart], -inf),
        )

    @eager_program(arrays=("q",))
    def edge_distance(self, q: Coords, chart: ChartIndex = 0) -> Array:
        """Signed distance (in chart coordinates) from `q` to the edge of the chart's
        domain: positive inside, negative outside, `inf` for an unbounded chart."""
        _check_chart(self, chart)
        q = _check_q(q)
        lo, hi = self._domain_arrays(chart, q.dtype)
        return jnp.min(jnp.minimum(q - lo, hi - q))

    @eager_program(arrays=("q",))
    def in_domain(self, q: Coords, chart: ChartIndex = 0) -> Array:
        return self.edge_distance(q, chart) > 0

    @eager_program(arrays=("point",))
    def inverse(self, point: Point, chart: ChartIndex = 0) -> Coords:
        """Chart coordinates `q` with `f_chart(q)` closest to `point` (exact for a point
        on the surface inside the chart). Default: grid start + Gauss-Newton
        (optimistix), for user atlases without a closed-form inverse."""
        _check_chart(self, chart)
        project = lambda x, i: _project_to_chart(self, x, i)
        return _chart_switch(self, chart, project, _check_point(point))

    @eager_program(arrays=("q",))
    def transition(self, q: Coords, src: ChartIndex, dst: ChartIndex) -> Coords:
        """The transition map: coordinates in chart `dst` of the point `f_src(q)`."""
        _check_chart(self, src)
        _check_chart(self, dst)
        return self.inverse(self.embed(q, src), dst)

    @eager_program(arrays=("q",))
    def best_chart(self, q: Coords, chart: ChartIndex) -> tuple[Array, Coords]:
        """The chart of the atlas in which the point `f_chart(q)` is farthest from the
        edge, and its coordinates there. Returns `(chart, q)` (int32 scalar, (2,))."""
        _check_chart(self, chart)
        q = _check_q(q)
        if self.num_charts == 1:
            return jnp.asarray(0, jnp.int32), q
        qs, dists = self.every_chart(self.embed(q, chart))
        best = jnp.argmax(dists).astype(jnp.int32)
        return best, qs[best]

    @eager_program(arrays=("point",))
    def every_chart(self, point: Point) -> tuple[Array, Array]:
        """The point's coordinates in every chart of the atlas and their signed
        distances to each chart's edge (`inverse`, `edge_distance`): `(qs, dists)`,
        shapes (num_charts, 2) and (num_charts,). What `best_chart` picks from; a
        caller that holds the point in R^3 starts here."""
        point = _check_point(point)
        qs = jnp.stack([self.inverse(point, i) for i in range(self.num_charts)])
        dists = jnp.stack(
            [self.edge_distance(qs[i], i) for i in range(self.num_charts)]
        )
        return qs, dists


def _static_chart(chart: ChartIndex) -> int | None:
    """`chart` as a Python int when it is known at trace time (a Python or NumPy
    integer, or a concrete 0-d integer array: eagerly, a switch would compile a
    program of every branch), else None."""
    return static_int(chart)


def _chart_switch(surface: AbstractSurface, chart: ChartIndex, fn: Callable, x):
    """`fn(x, i)` in the chart `chart`: the one chart dispatch of jaxroll.

    A chart known at trace time (see `_static_chart`), or a one-chart atlas, calls
    `fn` for that chart directly (nothing to switch over inside nested jvps); a
    traced index switches over the atlas with `lax.switch`, unless the surface's
    hooks take the traced index themselves (`branch_free_charts`: one call, no
    branches). An out-of-range traced index is clamped here; its domain is empty
    (`_domain_arrays`), so status functions report the point as outside."""
    i = _static_chart(chart)
    if i is not None:
        return fn(x, i)
    if surface.num_charts == 1:
        return fn(x, 0)
    if surface.branch_free_charts:
        return fn(x, jnp.clip(chart, 0, surface.num_charts - 1))
    branches = [lambda x, i=i: fn(x, i) for i in range(surface.num_charts)]
    return jax.lax.switch(jnp.clip(chart, 0, surface.num_charts - 1), branches, x)


def _chart_constant(table, i, dtype) -> Array:
    """Row `i` of a per-chart constant `table` (nested tuples, one row per chart) in
    `dtype`: a constant for a static chart, a gather for a traced one. How the
    hooks of a `branch_free_charts` surface see their chart."""
    k = _static_chart(i)
    if k is not None:
        return jnp.asarray(np.asarray(table[k]), dtype)
    return jnp.asarray(np.asarray(table), dtype)[i]


def _finite_box(surface: AbstractSurface, i: int, clip: float = 10.0):
    lo, hi = surface.domain(i)
    lo = tuple(max(x, -clip) for x in lo)
    hi = tuple(min(x, clip) for x in hi)
    return lo, hi


def _project_to_chart(surface: AbstractSurface, point: Point, i: int) -> Coords:
    """Closest point of chart `i` to `point`: best of a 9x9 grid, then Gauss-Newton."""
    point = as_float(point)
    dtype = point.dtype
    (ulo, vlo), (uhi, vhi) = _finite_box(surface, i)
    n = 9
    us = jnp.linspace(ulo, uhi, n + 2, dtype=dtype)[1:-1]
    vs = jnp.linspace(vlo, vhi, n + 2, dtype=dtype)[1:-1]
    grid = jnp.stack(jnp.meshgrid(us, vs, indexing="ij"), -1).reshape(-1, 2)
    pts = jax.vmap(lambda q: surface._embed(q, i))(grid)
    start = grid[jnp.argmin(jnp.sum((pts - point[None, :]) ** 2, -1))]

    def residual(q, args):
        return surface._embed(q, i) - point

    tol = 1e-12 if dtype == jnp.float64 else 1e-6
    sol = optx.least_squares(
        residual,
        optx.LevenbergMarquardt(rtol=tol, atol=tol),
        start,
        max_steps=64,
        throw=False,
    )
    return sol.value


# -------------------------------------------------------------------- built-ins


# The paper's two sphere charts are one map g(u, v) = (cos u cos v, cos u sin v, sin u)
# followed by a signed permutation: chart i's component k is
# _SPHERE_SIGN[i][k] * g[_SPHERE_PERM[i][k]] (chart 0: f = (g0, -g1, g2); chart 1:
# f-bar = (-g0, g2, g1)), scaled by the semi-axes. Written with the chart as an index
# into these constants, the formulas take a traced chart without a `lax.switch`
# (`AbstractSurface.branch_free_charts`): one evaluation instead of one per branch
# under the nested jvps of lifts and brackets.
_SPHERE_PERM = ((0, 1, 2), (0, 2, 1))
_SPHERE_SIGN = ((1.0, -1.0, 1.0), (-1.0, 1.0, 1.0))


def _sphere_map(i, dtype, a, b, c):
    """`x -> axes * sign * x[perm]` for `x` a sequence of 3 scalars: chart `i` of
    the sphere map `g`, scaled. A static chart indexes `x` in Python (no gather in
    the program); a traced one gathers with its index."""
    k = _static_chart(i)
    if k is not None:
        perm, sign = _SPHERE_PERM[k], _SPHERE_SIGN[k]
        scale = [s * ax for s, ax in zip(sign, (a, b, c), strict=True)]
        return lambda x: jnp.stack([scale[j] * x[perm[j]] for j in range(3)])
    perm = _chart_constant(_SPHERE_PERM, i, jnp.int32)
    scale = jnp.stack([a, b, c]) * _chart_constant(_SPHERE_SIGN, i, dtype)
    return lambda x: scale * jnp.stack(x)[perm]


def _sphere_chart(q, i, a, b, c):
    u, v = q[0], q[1]
    cu, su, cv, sv = jnp.cos(u), jnp.sin(u), jnp.cos(v), jnp.sin(v)
    return _sphere_map(i, q.dtype, a, b, c)((cu * cv, cu * sv, su))


def _sphere_jet(q, i, a, b, c):
    """Explicit `(f, J, H)` of `_sphere_chart` (checked against autodiff in tests)."""
    u, v = q[0], q[1]
    cu, su, cv, sv = jnp.cos(u), jnp.sin(u), jnp.cos(v), jnp.sin(v)
    z = jnp.zeros_like(u)
    m = _sphere_map(i, q.dtype, a, b, c)
    f = m((cu * cv, cu * sv, su))
    fu = m((-su * cv, -su * sv, cu))
    fv = m((-cu * sv, cu * cv, z))
    fuv = m((su * sv, -su * cv, z))
    fvv = m((-cu * cv, -cu * sv, z))
    # g_uu = -g, so f_uu = -f in both charts.
    return jet_from_columns(f, fu, fv, -f, fuv, fvv)


def _sphere_frame(q, i, r) -> PointFrame:
    """Closed-form first-order data of a sphere's chart `i`: both charts have
    `|f_u| = r`, the outward normal `n = f / r` and `x = f_u / r`, and
    `normal_scale = |cos u|`."""
    cu, su, cv, sv = jnp.cos(q[0]), jnp.sin(q[0]), jnp.cos(q[1]), jnp.sin(q[1])
    one = jnp.ones((), q.dtype)
    m = _sphere_map(i, q.dtype, one, one, one)
    n = m((cu * cv, cu * sv, su))
    x = m((-su * cv, -su * sv, cu))
    frame = jnp.stack([x, jnp.cross(n, x), n], axis=1)
    return PointFrame(point=r * n, frame=frame, normal_scale=jnp.abs(cu))


def _sphere_geometry(q, i, r) -> Geometry:
    """Closed-form geometry of a sphere's chart `i` (docs/math.md section 1): the frame
    of `_sphere_frame`, `K = I / r`, `M = diag(r, +-r cos u)` (+ in chart 0; - in
    chart 1, whose normal is flipped outward) and `T = (0, -tan(u) / r)` in both
    charts."""
    first = _sphere_frame(q, i, r)
    _, jac, _ = _sphere_jet(q, i, r, r, r)
    forms = _sphere_forms(q, i, r)
    return Geometry(
        point=first.point,
        frame=first.frame,
        metric=forms.metric,
        curvature=forms.curvature,
        torsion=forms.torsion,
        jacobian=jac,
        normal_scale=first.normal_scale,
    )


def _sphere_forms(q, i, r) -> Forms:
    """The forms of `_sphere_geometry` alone: `M = diag(r, +-r cos u)`, `K = I / r`,
    `T = (0, -tan(u) / r)`."""
    cu, su = jnp.cos(q[0]), jnp.sin(q[0])
    zero = jnp.zeros_like(cu)
    sign = _chart_constant((1.0, -1.0), i, q.dtype)
    metric = jnp.stack([jnp.stack([r + zero, zero]), jnp.stack([zero, sign * r * cu])])
    cu_safe = jnp.where(cu == 0, 1.0, cu)
    return Forms(
        metric=metric,
        curvature=jnp.eye(2, dtype=q.dtype) / r,
        torsion=jnp.stack([zero, -su / (r * cu_safe)]),
    )


def _sphere_inverse(point, i, a, b, c):
    x = point / jnp.stack([a, b, c])
    r = safe_norm(x)
    x = x / jnp.where(r == 0, 1.0, r)
    # Undo chart i's signed permutation; both are involutions, so g = sign * x[perm].
    one = jnp.ones((), point.dtype)
    g = _sphere_map(i, point.dtype, one, one, one)((x[0], x[1], x[2]))
    return jnp.stack([jnp.arcsin(jnp.clip(g[2], -1, 1)), jnp.arctan2(g[1], g[0])])


_SPHERE_DOMAIN = ((-math.pi / 2, -math.pi), (math.pi / 2, math.pi))


class _AbstractEllipsoidal(AbstractSurface):
    """An ellipsoid with semi-axes `_axes(dtype) = (a, b, c)` in the paper's two
    sphere charts (docs/math.md section 1), scaled per axis: chart 0
    `(a cos u cos v, -b cos u sin v, c sin u)`, chart 1
    `(-a cos u cos v, b sin u, c cos u sin v)`, both on `-pi/2 < u < pi/2`,
    `-pi < v < pi`; chart 1's `f_u x f_v` points inward, so its normal is flipped
    outward. Explicit jets and closed-form inverses."""

    @abc.abstractmethod
    def _axes(self, dtype) -> tuple[Array, Array, Array]:
        """The semi-axes `(a, b, c)` in `dtype`."""

    @property
    def strictly_convex(self) -> bool:
        return True

    @property
    def branch_free_charts(self) -> bool:
        return True

    @property
    def num_charts(self) -> int:
        return 2

    def domain(self, i):
        return _SPHERE_DOMAIN

    def orientation(self, i):
        return 1 if i == 0 else -1

    def _embed(self, q, i):
        return _sphere_chart(q, i, *self._axes(q.dtype))

    def _jet(self, q, i):
        return _sphere_jet(q, i, *self._axes(q.dtype))

    @eager_program(arrays=("point",))
    def inverse(self, point, chart=0):
        point = _check_point(point)
        axes = self._axes(point.dtype)
        return _chart_switch(
            self, chart, lambda x, i: _sphere_inverse(x, i, *axes), point
        )


class Sphere(_AbstractEllipsoidal):
    """Sphere of radius `radius` with the paper's two charts (docs/math.md section 1).

    Chart 0: `f(u, v) = (r cos u cos v, -r cos u sin v, r sin u)`.
    Chart 1: `f-bar(u, v) = (-r cos u cos v, r sin u, r cos u sin v)`.
    Both on `-pi/2 < u < pi/2`, `-pi < v < pi`. In chart 1 `f_u x f_v` points into
    the ball, so its Gaussian normal is `-(f_u x f_v)/|f_u x f_v|` (outward), which
    makes its metric `M = [[r, 0], [0, -r cos u]]`. Frames and forms in closed form.
    """

    radius: Array

    def __init__(self, radius: ArrayLike = 1.0):
        self.radius = _positive_param("radius", radius, "Sphere")

    @property
    def sphere_radius(self) -> Array:
        return self.radius

    def _axes(self, dtype):
        r = self.radius.astype(dtype)
        return r, r, r

    def _frame(self, q, i):
        return _sphere_frame(q, i, self.radius.astype(q.dtype))

    def _geometry(self, q, i):
        return _sphere_geometry(q, i, self.radius.astype(q.dtype))

    def _forms(self, q, i):
        return _sphere_forms(q, i, self.radius.astype(q.dtype))


class Ellipsoid(_AbstractEllipsoidal):
    """Ellipsoid `x^2/a^2 + y^2/b^2 + z^2/c^2 = 1` with two charts built like the
    sphere's: chart 0 `(a cos u cos v, -b cos u sin v, c sin u)`, chart 1
    `(-a cos u cos v, b sin u, c cos u sin v)` (normal flipped to point outward).
    The paper's football (Example 2.2) is `Ellipsoid(1, 1, c)`."""

    a: Array
    b: Array
    c: Array

    def __init__(self, a: ArrayLike = 1.0, b: ArrayLike = 1.0, c: ArrayLike = 1.0):
        self.a, self.b, self.c = (
            _positive_param(name, val, "Ellipsoid")
            for name, val in (("a", a), ("b", b), ("c", c))
        )

    def _axes(self, dtype):
        return self.a.astype(dtype), self.b.astype(dtype), self.c.astype(dtype)


class Plane(AbstractSurface):
    """The plane z = 0 with chart `(u, v) -> (u, v, 0)` on all of R^2, normal +z."""

    @property
    def flat(self) -> bool:
        return True

    @property
    def num_charts(self) -> int:
        return 1

    def domain(self, i):
        return ((-_INF, -_INF), (_INF, _INF))

    def _embed(self, q, i):
        return jnp.stack([q[0], q[1], jnp.zeros_like(q[0])])

    def _jet(self, q, i):
        eye = jnp.eye(3, 2, dtype=q.dtype)
        return self._embed(q, i), eye, jnp.zeros((3, 2, 2), q.dtype)

    def _frame(self, q, i):
        return PointFrame(
            point=self._embed(q, i),
            frame=jnp.eye(3, dtype=q.dtype),
            normal_scale=jnp.ones((), q.dtype),
        )

    def _geometry(self, q, i):
        dtype = q.dtype
        return Geometry(
            point=self._embed(q, i),
            frame=jnp.eye(3, dtype=dtype),
            metric=jnp.eye(2, dtype=dtype),
            curvature=jnp.zeros((2, 2), dtype),
            torsion=jnp.zeros((2,), dtype),
            jacobian=jnp.eye(3, 2, dtype=dtype),
            normal_scale=jnp.ones((), dtype),
        )

    def _forms(self, q, i):
        dtype = q.dtype
        return Forms(
            metric=jnp.eye(2, dtype=dtype),
            curvature=jnp.zeros((2, 2), dtype),
            torsion=jnp.zeros((2,), dtype),
        )

    @eager_program(arrays=("point",))
    def inverse(self, point, chart=0):
        return _check_point(point)[:2]


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


# Chart i of the torus is chart 0 with (u, v) shifted by _TORUS_SHIFTS[i]. Charts 0
# and 1 alone miss the two points (pi, 0) and (0, pi) of chart 0 (where a seam of
# each meets); chart 2 covers them, and every point is then at least pi/4 from the
# edge of some chart.
_TORUS_SHIFTS = ((0.0, 0.0), (math.pi, math.pi), (math.pi / 2, math.pi / 2))


def _torus_shift(i, dtype) -> tuple[Array, Array]:
    """`(du, dv)` of torus chart `i`, a Python int or a traced index."""
    shift = _chart_constant(_TORUS_SHIFTS, i, dtype)
    return shift[0], shift[1]


_CYLINDER_SHIFTS = (0.0, math.pi)  # chart i is chart 0 shifted by i * pi in u


class Torus(AbstractSurface):
    """Torus of tube radius `r` around a circle of radius `R` (R > r > 0) in the xy
    plane: chart 0 `((R + r cos v) cos u, (R + r cos v) sin u, r sin v)` on
    `(-pi, pi)^2`; chart 1 is chart 0 shifted by pi in u and v, chart 2 by pi/2 in
    u and v (charts 0 and 1 alone leave two points uncovered)."""

    R: Array
    r: Array

    def __init__(self, R: ArrayLike = 2.0, r: ArrayLike = 1.0):
        R_, r_ = _positive_param("R", R, "Torus"), _positive_param("r", r, "Torus")
        if _is_concrete(R) and _is_concrete(r):
            if not np.all(np.asarray(R) > np.asarray(r)):
                raise ValueError(
                    f"Torus: need R > r for a smooth torus, got R={R!r}, r={r!r}."
                )
        else:
            R_ = eqx.error_if(
                R_,
                jnp.isfinite(R_) & jnp.isfinite(r_) & ~(R_ > r_),
                "Torus: need R > r for a smooth torus, got R <= r.",
            )
        self.R, self.r = R_, r_

    @property
    def branch_free_charts(self) -> bool:
        return True

    @property
    def num_charts(self) -> int:
        return 3

    def domain(self, i):
        return ((-math.pi, -math.pi), (math.pi, math.pi))

    def _embed(self, q, i):
        R, r = self.R.astype(q.dtype), self.r.astype(q.dtype)
        du, dv = _torus_shift(i, q.dtype)
        u, v = q[0] + du, q[1] + dv
        w = R + r * jnp.cos(v)
        return jnp.stack([w * jnp.cos(u), w * jnp.sin(u), r * jnp.sin(v)])

    def _jet(self, q, i):
        R, r = self.R.astype(q.dtype), self.r.astype(q.dtype)
        du, dv = _torus_shift(i, q.dtype)
        u, v = q[0] + du, q[1] + dv
        cu, su, cv, sv = jnp.cos(u), jnp.sin(u), jnp.cos(v), jnp.sin(v)
        w = R + r * cv
        z = jnp.zeros_like(u)
        f = jnp.stack([w * cu, w * su, r * sv])
        fu = jnp.stack([-w * su, w * cu, z])
        fv = jnp.stack([-r * sv * cu, -r * sv * su, r * cv])
        fuu = jnp.stack([-w * cu, -w * su, z])
        fuv = jnp.stack([r * sv * su, -r * sv * cu, z])
        fvv = jnp.stack([-r * cv * cu, -r * cv * su, -r * sv])
        return jet_from_columns(f, fu, fv, fuu, fuv, fvv)

    @eager_program(arrays=("point",))
    def inverse(self, point, chart=0):
        point = _check_point(point)
        R = self.R.astype(point.dtype)

        def inv(x, i):
            rho = safe_norm(x[:2])
            u = jnp.arctan2(x[1], x[0])
            v = jnp.arctan2(x[2], rho - R)
            du, dv = _torus_shift(i, x.dtype)
            return jnp.stack([_wrap(u - du), _wrap(v - dv)])

        return _chart_switch(self, chart, inv, point)


class Cylinder(AbstractSurface):
    """Infinite circular cylinder of radius `radius` about the z axis: chart 0
    `(r cos u, r sin u, v)` on `-pi < u < pi`, `v` in R; chart 1 shifted by pi in u."""

    radius: Array

    def __init__(self, radius: ArrayLike = 1.0):
        self.radius = _positive_param("radius", radius, "Cylinder")

    @property
    def branch_free_charts(self) -> bool:
        return True

    @property
    def num_charts(self) -> int:
        return 2

    def domain(self, i):
        return ((-math.pi, -_INF), (math.pi, _INF))

    def _embed(self, q, i):
        r = self.radius.astype(q.dtype)
        u = q[0] + _chart_constant(_CYLINDER_SHIFTS, i, q.dtype)
        return jnp.stack([r * jnp.cos(u), r * jnp.sin(u), q[1]])

    def _jet(self, q, i):
        r = self.radius.astype(q.dtype)
        u = q[0] + _chart_constant(_CYLINDER_SHIFTS, i, q.dtype)
        cu, su = jnp.cos(u), jnp.sin(u)
        z = jnp.zeros_like(u)
        one = jnp.ones_like(u)
        f = jnp.stack([r * cu, r * su, q[1]])
        fu = jnp.stack([-r * su, r * cu, z])
        fv = jnp.stack([z, z, one])
        zero3 = jnp.stack([z, z, z])
        fuu = jnp.stack([-r * cu, -r * su, z])
        return jet_from_columns(f, fu, fv, fuu, zero3, zero3)

    @eager_program(arrays=("point",))
    def inverse(self, point, chart=0):
        def inv(x, i):
            return jnp.stack(
                [
                    _wrap(
                        jnp.arctan2(x[1], x[0])
                        - _chart_constant(_CYLINDER_SHIFTS, i, x.dtype)
                    ),
                    x[2],
                ]
            )

        return _chart_switch(self, chart, inv, _check_point(point))


# ---------------------------------------------------------------- user surfaces


def _check_bounds(lower, upper, cls):
    lo = tuple(float(x) for x in np.asarray(lower, dtype=float).reshape(-1))
    hi = tuple(float(x) for x in np.asarray(upper, dtype=float).reshape(-1))
    if len(lo) != 2 or len(hi) != 2:
        raise ValueError(f"{cls}: `lower` and `upper` must have 2 entries each.")
    if any(math.isnan(x) for x in lo + hi) or not all(
        a < b for a, b in zip(lo, hi, strict=True)
    ):
        raise ValueError(
            f"{cls}: need lower < upper in both coordinates, got lower={lo}, "
            f"upper={hi}."
        )
    return lo, hi


class ParametricSurface(AbstractSurface):
    """A one-chart surface from any jit-able user function.

    `fn(q)` (or `fn(q, params)` when `params` is given) maps `q` of shape (2,) to a
    point of shape (3,), on the open box `lower < q < upper`. `params` is a pytree of
    arrays (differentiable, vmappable). If `f_u x f_v` points into the body, pass
    `flip_normal=True`. An optional `inverse(point) -> q` gives a closed-form
    projection; otherwise `inverse`/transition maps use Gauss-Newton. Pass
    `flat=True` if `fn` is the isometric chart `(u, v) -> (u, v, 0)` of the plane
    (the `flat` capability: planners may then use Algorithm 4.1's routes).

    **Example:** a paraboloid cap
    `jr.ParametricSurface(lambda q: jnp.stack([q[0], q[1], q[0]**2 + q[1]**2/2]),
    (-1, -1), (1, 1))`.
    """

    fn: Callable = eqx.field(static=True)
    params: Any
    lower: tuple[float, float] = eqx.field(static=True)
    upper: tuple[float, float] = eqx.field(static=True)
    flip_normal: bool = eqx.field(static=True)
    inverse_fn: Callable | None = eqx.field(static=True)
    is_flat: bool = eqx.field(static=True)

    def __init__(
        self,
        fn: Callable,
        lower: Sequence[float] = (-_INF, -_INF),
        upper: Sequence[float] = (_INF, _INF),
        params: Any = None,
        *,
        flip_normal: bool = False,
        inverse: Callable | None = None,
        flat: bool = False,
    ):
        if not callable(fn):
            raise TypeError(f"ParametricSurface: `fn` must be callable, got {fn!r}.")
        self.fn = fn
        self.params = jax.tree_util.tree_map(_param, params)
        self.lower, self.upper = _check_bounds(lower, upper, "ParametricSurface")
        self.flip_normal = bool(flip_normal)
        self.inverse_fn = inverse
        self.is_flat = bool(flat)
        _check_user_fn(self)

    @property
    def flat(self) -> bool:
        return self.is_flat

    @property
    def num_charts(self) -> int:
        return 1

    def domain(self, i):
        return self.lower, self.upper

    def orientation(self, i):
        return -1 if self.flip_normal else 1

    def _embed(self, q, i):
        if self.params is None:
            return self.fn(q)
        return self.fn(q, self.params)

    @eager_program(arrays=("point",))
    def inverse(self, point, chart=0):
        if self.inverse_fn is not None:
            return as_float(self.inverse_fn(_check_point(point)))
        return super().inverse(point, chart)


def _check_user_fn(surf: ParametricSurface) -> None:
    q = jnp.zeros(2)
    try:
        out = jax.eval_shape(lambda q: surf._embed(q, 0), q)
    except Exception as e:  # noqa: BLE001 - re-raised with context
        raise TypeError(
            "ParametricSurface: the surface function could not be traced by JAX with "
            f"q of shape (2,): {type(e).__name__}: {e}. Write it with jax.numpy "
            "operations only (no Python `if` on values, no numpy/math calls on q)."
        ) from e
    if not hasattr(out, "shape") or out.shape != (3,):
        shape = getattr(out, "shape", type(out).__name__)
        raise ValueError(
            "ParametricSurface: the surface function must return a point of shape "
            f"(3,), got {shape}. Return jnp.stack([x, y, z])."
        )
    if not jnp.issubdtype(out.dtype, jnp.floating):
        raise TypeError(
            "ParametricSurface: the surface function must return real floating-point "
            f"coordinates, got dtype {out.dtype}. Compute them from q with jax.numpy."
        )


class Atlas(AbstractSurface):
    """A surface covered by several one-chart surfaces that parametrise the same body.

    Transition maps are computed by the library (the charts' `inverse`, Gauss-Newton
    on the embedding when no closed form is given). All charts must be oriented
    outward (pass `flip_normal=True` to those whose `f_u x f_v` points inward).

    The capabilities may be declared: `strictly_convex=True` for a closed, strictly
    convex body; `sphere_radius=r` for a round sphere of radius `r` centred at the
    body origin in the paper's two charts (docs/math.md section 1).
    """

    charts: tuple[AbstractSurface, ...]
    is_strictly_convex: bool = eqx.field(static=True)
    radius: Array | None

    def __init__(
        self,
        charts: Sequence[AbstractSurface],
        *,
        strictly_convex: bool = False,
        sphere_radius: ArrayLike | None = None,
    ):
        charts = tuple(charts)
        if not charts:
            raise ValueError("Atlas: needs at least one chart.")
        for c in charts:
            if not isinstance(c, AbstractSurface) or c.num_charts != 1:
                raise TypeError(
                    "Atlas: every chart must be a one-chart surface such as "
                    f"jr.ParametricSurface, got {type(c).__name__}."
                )
        self.charts = charts
        self.is_strictly_convex = bool(strictly_convex) or sphere_radius is not None
        self.radius = (
            None
            if sphere_radius is None
            else _positive_param("sphere_radius", sphere_radius, "Atlas")
        )

    @property
    def strictly_convex(self) -> bool:
        return self.is_strictly_convex

    @property
    def sphere_radius(self) -> Array | None:
        return self.radius

    @property
    def num_charts(self) -> int:
        return len(self.charts)

    def domain(self, i):
        return self.charts[i].domain(0)

    def orientation(self, i):
        return self.charts[i].orientation(0)

    def _embed(self, q, i):
        return self.charts[i]._embed(q, 0)

    def _jet(self, q, i):
        return self.charts[i]._jet(q, 0)

    def _frame(self, q, i):
        return self.charts[i]._frame(q, 0)

    def _geometry(self, q, i):
        return self.charts[i]._geometry(q, 0)

    def _forms(self, q, i):
        return self.charts[i]._forms(q, 0)

    def _uses_default(self, hook):
        return all(c._uses_default(hook) for c in self.charts)

    @eager_program(arrays=("point",))
    def inverse(self, point, chart=0):
        return _chart_switch(
            self, chart, lambda x, i: self.charts[i].inverse(x), _check_point(point)
        )
