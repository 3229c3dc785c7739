"""Gaussian frame and the metric, curvature and torsion forms, by autodiff.

Everything is derived from the chart's jet (`f`, `[f_u f_v]` and the second
derivatives together: explicit for the built-in surfaces, one pass of nested
forward-mode autodiff for user charts), then combined in closed form (MATH.md
section 1); a surface may also give its whole local geometry in closed form (the
sphere and the plane do). The Lie-bracket code differentiates these three more times, so
nothing here is computed twice.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._custom_types import ChartIndex, Coords
from ._misc import as_float, eps, inv2, safe_norm
from ._results import error_if, status_result
from ._surface import AbstractSurface, _check_chart, _check_q


class Geometry(eqx.Module):
    """Local geometry of a surface at a point of one chart (MATH.md section 1).

    Fields (shapes for one point):
    - `point` (3,): `f(q)` in the body's frame.
    - `frame` (3, 3): columns `x, y, n` of the Gaussian frame, `x = f_u/|f_u|`, `n`
      the outward unit normal, `y = n x x`.
    - `metric` (2, 2): `M = E [f_u f_v]`, `E = [x y]^T` (diagonal for orthogonal
      charts: the paper's `diag(|f_u|, |f_v|)`).
    - `curvature` (2, 2): `K = E [n_u n_v] M^-1` (symmetric; `I/r` on a sphere).
    - `torsion` (2,): `T = y^T [x_u x_v] M^-1`.
    - `jacobian` (3, 2): `[f_u f_v]`.
    - `normal_scale` (): `|f_u x f_v| / max(|f_u|, |f_v|)^2`, ~0 where the chart is
      singular.
    """

    point: Array
    frame: Array
    metric: Array
    curvature: Array
    torsion: Array
    jacobian: Array
    normal_scale: Array

    # The properties index from the end, so they also hold for a Geometry returned
    # by `jax.vmap(jr.geometry)` (leading batch axes).

    @property
    def gaussian_curvature(self) -> Array:
        """`det K`, the Gaussian curvature (independent of orientation)."""
        K = self.curvature
        return K[..., 0, 0] * K[..., 1, 1] - K[..., 0, 1] * K[..., 1, 0]

    @property
    def mean_curvature(self) -> Array:
        """`tr K / 2`: positive on convex bodies with the outward normal (1/r on a
        sphere). This is minus do Carmo's H computed with the same normal."""
        return 0.5 * (self.curvature[..., 0, 0] + self.curvature[..., 1, 1])

    @property
    def x(self) -> Array:
        return self.frame[..., :, 0]

    @property
    def y(self) -> Array:
        return self.frame[..., :, 1]

    @property
    def normal(self) -> Array:
        return self.frame[..., :, 2]


def chart_jet(surface: AbstractSurface, q: Coords, chart: ChartIndex):
    """`(f, J, H)`: the point (3,), `J = [f_u f_v]` (3, 2) and second derivatives
    `H[:, i, j] = d^2 f / dq_i dq_j` (3, 2, 2): the surface's explicit jet where it
    has one (built-ins), else one nested forward pass of the chart. A traced chart
    index dispatches with `lax.switch`."""
    if isinstance(chart, (int, np.integer)):
        return surface._jet(q, int(chart))
    if surface.num_charts == 1:
        return surface._jet(q, 0)
    branches = [lambda q, i=i: surface._jet(q, i) for i in range(surface.num_charts)]
    return jax.lax.switch(jnp.clip(chart, 0, surface.num_charts - 1), branches, q)


def forms_from_jet(val, jac, hess, sign) -> Geometry:
    """The Gaussian frame and forms from the chart's jet (MATH.md section 1)."""
    fu, fv = jac[:, 0], jac[:, 1]
    fuu, fuv, fvv = hess[:, 0, 0], hess[:, 0, 1], hess[:, 1, 1]
    N = jnp.cross(fu, fv)
    Nu = jnp.cross(fuu, fv) + jnp.cross(fu, fuv)
    Nv = jnp.cross(fuv, fv) + jnp.cross(fu, fvv)
    nN = safe_norm(N)
    nN_safe = jnp.where(nN == 0, 1.0, nN)
    nhat = N / nN_safe
    n = sign * nhat
    n_u = sign * (Nu - nhat * jnp.dot(nhat, Nu)) / nN_safe
    n_v = sign * (Nv - nhat * jnp.dot(nhat, Nv)) / nN_safe

    lu = safe_norm(fu)
    lu_safe = jnp.where(lu == 0, 1.0, lu)
    x = fu / lu_safe
    x_u = (fuu - x * jnp.dot(x, fuu)) / lu_safe
    x_v = (fuv - x * jnp.dot(x, fuv)) / lu_safe
    y = jnp.cross(n, x)

    E = jnp.stack([x, y])  # (2, 3)
    M = E @ jac
    Minv = inv2(M)
    K = E @ jnp.stack([n_u, n_v], axis=1) @ Minv
    T = jnp.stack([jnp.dot(y, x_u), jnp.dot(y, x_v)]) @ Minv
    scale = jnp.maximum(lu, safe_norm(fv))
    normal_scale = nN / jnp.where(scale == 0, 1.0, scale) ** 2
    return Geometry(
        point=val,
        frame=jnp.stack([x, y, n], axis=1),
        metric=M,
        curvature=K,
        torsion=T,
        jacobian=jac,
        normal_scale=normal_scale,
    )


def _static_geometry(surface: AbstractSurface, q: Coords, i: int) -> Geometry:
    if surface._has_closed_form_geometry:
        return Geometry(*surface._closed_form_geometry(q, i))
    val, jac, hess = surface._jet(q, i)
    return forms_from_jet(val, jac, hess, surface.orientation_sign(i, dtype=q.dtype))


def local_geometry(surface: AbstractSurface, q: Coords, chart: ChartIndex = 0):
    """`geometry` without input checks: for library internals that handle singular
    points with result codes (lifts) or already validated inputs.

    A Python-int chart (the usual case: `Config` keeps charts known at trace time
    static) dispatches statically to the surface's closed form or explicit jet; a
    traced chart index switches over the atlas (`lax.switch`)."""
    q = as_float(q)
    if isinstance(chart, (int, np.integer)):
        return _static_geometry(surface, q, int(chart))
    if surface.num_charts == 1:
        return _static_geometry(surface, q, 0)
    if surface._has_closed_form_geometry:
        branches = [
            lambda q, i=i: _static_geometry(surface, q, i)
            for i in range(surface.num_charts)
        ]
        return jax.lax.switch(jnp.clip(chart, 0, surface.num_charts - 1), branches, q)
    val, jac, hess = chart_jet(surface, q, chart)
    sign = surface.orientation_sign(chart, dtype=q.dtype)
    return forms_from_jet(val, jac, hess, sign)


def singular_tolerance(dtype) -> float:
    """Charts with `|f_u x f_v| <= tol * max(|f_u|, |f_v|)^2` are singular."""
    return 1e3 * eps(dtype)


def parameters_finite(tree) -> Array:
    """Whether every floating array in `tree` (a surface or pair) is finite."""
    leaves = [x for x in jax.tree_util.tree_leaves(tree) if eqx.is_inexact_array(x)]
    ok = jnp.asarray(True)
    for x in leaves:
        ok = ok & jnp.all(jnp.isfinite(x))
    return ok


def geometry_status(surface, q, chart, geom: Geometry) -> Array:
    """0 ok, 1 non-finite input, 2 outside the chart's domain, 3 singular chart (the
    codes of `ContactPair.status`; `status_result` gives the `jr.RESULTS` item)."""
    finite = jnp.all(jnp.isfinite(q)) & parameters_finite(surface)
    inside = surface.in_domain(q, chart)
    # A degenerate f_u x f_v is reported before the domain test: a sphere's pole lies
    # on the edge of chart 0, and "singular" is the more useful cause there.
    degenerate = ~(geom.normal_scale > singular_tolerance(q.dtype))
    nonfinite = ~jnp.all(jnp.isfinite(geom.curvature))
    status = jnp.where(nonfinite, 3, 0)
    status = jnp.where(~inside, 2, status)
    status = jnp.where(degenerate, 3, status)
    status = jnp.where(~finite, 1, status)
    return status.astype(jnp.int32)


def geometry(
    surface: AbstractSurface, q: Coords, chart: ChartIndex = 0, *, check: bool = True
) -> Geometry:
    """Gaussian frame and forms of `surface` at `q` in chart `chart`.

    **Arguments:**
    - `surface`: any `jr.AbstractSurface`.
    - `q`: chart coordinates, shape (2,). Batch with `jax.vmap`.
    - `chart`: chart index (Python int or traced int).
    - `check`: raise (under jit too, via `equinox.error_if`) if `q` is non-finite,
      outside the chart's domain, or the chart is singular there.

    **Returns:** a `jr.Geometry` (MATH.md section 1).

    **Example:** `jr.geometry(jr.Sphere(2.0), jnp.array([0.3, 0.1])).curvature` is
    `I/2`.
    """
    if not isinstance(surface, AbstractSurface):
        raise TypeError(
            f"geometry: expected a jaxroll surface, got {type(surface).__name__}."
        )
    q = _check_q(q)
    _check_chart(surface, chart)
    geom = local_geometry(surface, q, chart)
    if check:
        status = geometry_status(surface, q, chart, geom)
        geom = error_if(geom, status != 0, status_result(status), "geometry: ")
    return geom
