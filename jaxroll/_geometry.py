"""Checked local geometry (`jr.geometry`) and the validity of chart points.

The geometry itself belongs to the surface (`AbstractSurface.local_geometry` and
`frame`, built from its hooks; the data types and generic formulas are in
`_forms.py`). This module adds what needs a verdict: whether `q` is finite, inside
its chart and regular there, with the messages `jr.geometry` raises.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array

from ._custom_types import ChartIndex, Coords
from ._forms import Geometry
from ._misc import eps
from ._results import RESULTS, raise_if_failed, status_result
from ._stored import stored_program
from ._surface import AbstractSurface, _check_chart, _check_q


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
    - `check`: raise (`jr.JaxrollError`, after the compiled program; under the
      user's `jit` through equinox's in-program check) if `q` is non-finite,
      outside the chart's domain, or the chart is singular there.

    **Returns:** a `jr.Geometry` (docs/math.md section 1).

    **Example:** `jr.geometry(jr.Sphere(2.0), jnp.array([0.3, 0.1])).curvature` is
    `I/2`.
    """
    if not isinstance(surface, AbstractSurface):
        raise TypeError(
            f"geometry: expected a jaxroll surface, got {type(surface).__name__}."
        )
    q = _check_q(q)
    _check_chart(surface, chart)
    geom, result = _geometry_program(surface, q, chart, check)
    return raise_if_failed(geom, result, "geometry: ", check)


@stored_program
@eqx.filter_jit
def _geometry_program(surface, q, chart, check: bool):
    """`geometry` as one compiled program: `(Geometry, result)` (raised after)."""
    geom = surface.local_geometry(q, chart)
    if not check:
        return geom, RESULTS.successful
    return geom, status_result(geometry_status(surface, q, chart, geom))
