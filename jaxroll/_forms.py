"""Local geometry of a chart: the Gaussian frame and the metric, curvature and torsion
forms (docs/math.md section 1), as data (`PointFrame`, `Geometry`) and as the generic
formulas that build them from a chart's derivatives.

This module sits below `_surface.py`: a surface's default `_frame` and `_geometry`
hooks are `frame_from_jacobian` and `forms_from_jet` applied to its chart's
derivatives, and a surface with closed forms returns the same two types directly.
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array

from ._custom_types import Coords, Point
from ._misc import inv2, safe_norm


class _AbstractFramed(eqx.Module):
    """The Gaussian frame's axes of `PointFrame` and `Geometry`, read from the end so
    that they also hold for batched results (leading axes from `jax.vmap`)."""

    frame: eqx.AbstractVar[Array]

    @property
    def x(self) -> Array:
        """`x = f_u / |f_u|` (3,)."""
        return self.frame[..., :, 0]

    @property
    def y(self) -> Array:
        """`y = n x x` (3,)."""
        return self.frame[..., :, 1]

    @property
    def normal(self) -> Array:
        """The outward unit normal `n` (3,)."""
        return self.frame[..., :, 2]


class PointFrame(_AbstractFramed):
    """First-order local data of a surface at a point of one chart: what poses,
    contact solvers and chart changes need (no second derivatives).

    Fields (shapes for one point):
    - `point` (3,): `f(q)` in the body's frame.
    - `frame` (3, 3): columns `x, y, n` of the Gaussian frame, `x = f_u/|f_u|`, `n`
      the outward unit normal, `y = n x x`.
    - `normal_scale` (): `|f_u x f_v| / max(|f_u|, |f_v|)^2`, the chart's regularity
      (~0 where it is singular).

    Made by `surface.frame(q, chart)`; the same frame as `surface.local_geometry`.
    """

    point: Array
    frame: Array
    normal_scale: Array


class Geometry(_AbstractFramed):
    """Local geometry of a surface at a point of one chart (docs/math.md section 1).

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


class Forms(eqx.Module):
    """The metric, curvature and torsion forms of a surface at a point of one chart
    (docs/math.md section 1), without the frame: all that the rolling equations
    (Montana's equations, the rolling fields, lifts) read of a surface.

    Fields (shapes for one point): `metric` (2, 2), `curvature` (2, 2), `torsion`
    (2,), as in `jr.Geometry`. Made by `surface.forms(q, chart)`.
    """

    metric: Array
    curvature: Array
    torsion: Array


def autodiff_jet(f: Callable, q: Coords) -> tuple[Point, Array, Array]:
    """`(f, J, H)` of `f: R^2 -> R^3` at `q` from one nested forward pass: the point
    (3,), `J = [f_u f_v]` (3, 2) and `H[:, a, b] = d^2 f / dq_a dq_b` (3, 2, 2)."""
    basis = jnp.eye(2, dtype=q.dtype)

    def first(q):
        val, jac = jax.vmap(lambda t: jax.jvp(f, (q,), (t,)), out_axes=(None, 1))(basis)
        return jac, (val, jac)

    hess, (val, jac) = jax.jacfwd(first, has_aux=True)(q)
    return val, jac, hess


def autodiff_jacobian(f: Callable, q: Coords) -> tuple[Point, Array]:
    """`(f, J)` of `f: R^2 -> R^3` at `q`: first derivatives only (two jvps)."""
    return jax.vmap(lambda t: jax.jvp(f, (q,), (t,)), out_axes=(None, 1))(
        jnp.eye(2, dtype=q.dtype)
    )


def jet_from_columns(f, fu, fv, fuu, fuv, fvv) -> tuple[Point, Array, Array]:
    """`(f, J, H)` from the chart's partial derivatives (each (3,))."""
    jac = jnp.stack([fu, fv], axis=1)
    hess = jnp.stack(
        [jnp.stack([fuu, fuv], axis=1), jnp.stack([fuv, fvv], axis=1)], axis=1
    )
    return f, jac, hess


def _frame_parts(fu: Array, fv: Array, sign):
    """The Gaussian frame from `f_u`, `f_v`, with the intermediate values the forms
    reuse: `(x, y, n, N/|N|, |N|, |f_u|, normal_scale)` (denominators made safe)."""
    N = jnp.cross(fu, fv)
    nN = safe_norm(N)
    nN_safe = jnp.where(nN == 0, 1.0, nN)
    nhat = N / nN_safe
    n = sign * nhat
    lu = safe_norm(fu)
    lu_safe = jnp.where(lu == 0, 1.0, lu)
    x = fu / lu_safe
    y = jnp.cross(n, x)
    scale = jnp.maximum(lu, safe_norm(fv))
    normal_scale = nN / jnp.where(scale == 0, 1.0, scale) ** 2
    return x, y, n, nhat, nN_safe, lu_safe, normal_scale


def frame_from_jacobian(point: Point, jac: Array, sign) -> PointFrame:
    """The Gaussian frame (docs/math.md section 1) from `J = [f_u f_v]` (3, 2); `sign` is
    the chart's orientation (+1 if `f_u x f_v` points out of the body)."""
    x, y, n, _, _, _, normal_scale = _frame_parts(jac[:, 0], jac[:, 1], sign)
    return PointFrame(
        point=point, frame=jnp.stack([x, y, n], axis=1), normal_scale=normal_scale
    )


def forms_from_jet(val: Point, jac: Array, hess: Array, sign) -> Geometry:
    """The Gaussian frame and forms (docs/math.md section 1) from the chart's jet
    `(f, J, H)`; `sign` is the chart's orientation."""
    fu, fv = jac[:, 0], jac[:, 1]
    fuu, fuv, fvv = hess[:, 0, 0], hess[:, 0, 1], hess[:, 1, 1]
    x, y, n, nhat, nN_safe, lu_safe, normal_scale = _frame_parts(fu, fv, sign)
    Nu = jnp.cross(fuu, fv) + jnp.cross(fu, fuv)
    Nv = jnp.cross(fuv, fv) + jnp.cross(fu, fvv)
    n_u = sign * (Nu - nhat * jnp.dot(nhat, Nu)) / nN_safe
    n_v = sign * (Nv - nhat * jnp.dot(nhat, Nv)) / nN_safe
    x_u = (fuu - x * jnp.dot(x, fuu)) / lu_safe
    x_v = (fuv - x * jnp.dot(x, fuv)) / lu_safe

    E = jnp.stack([x, y])  # (2, 3)
    M = E @ jac
    Minv = inv2(M)
    K = E @ jnp.stack([n_u, n_v], axis=1) @ Minv
    T = jnp.stack([jnp.dot(y, x_u), jnp.dot(y, x_v)]) @ Minv
    return Geometry(
        point=val,
        frame=jnp.stack([x, y, n], axis=1),
        metric=M,
        curvature=K,
        torsion=T,
        jacobian=jac,
        normal_scale=normal_scale,
    )
