"""Contact-region limits for planning: the part of a body's surface that the contact
point must stay in (a fingertip's usable patch, the usable face of an object).

A region is an `equinox.Module` with a signed `margin(surface, q, chart)`: positive
inside, zero on the boundary, negative outside, for one contact point `q` (2,) in
chart `chart` of `surface` (batch with `jax.vmap`). `jr.plan(..., region1=,
region2=)` keeps every sample of the returned trajectory where the margin of
obj1's (obj2's) contact point is positive (see `jr.shorten`).
"""

import abc
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._misc import safe_norm


class AbstractRegion(eqx.Module):
    """A region of a surface, given by a signed margin (> 0 inside)."""

    @abc.abstractmethod
    def margin(self, surface, q: Array, chart) -> Array:
        """Signed margin () of the point `q` (2,) of chart `chart` of `surface`:
        > 0 inside, < 0 outside (in the region's length unit)."""


class ChartBox(AbstractRegion):
    """The box `lo < q < hi` in the coordinates of chart `chart` of the surface
    (bounds may be `+-inf`: `ChartBox(0, (-0.6, -inf), (0.6, inf))` is the band
    `|u| < 0.6` of the sphere's chart 0, latitude below 0.6 rad).

    The margin is the smallest distance, in chart coordinates, to a finite bound
    (negative outside). A point given in another chart is carried to `chart`
    through its point in R^3 (`surface.inverse`); where it is outside that chart's
    domain the margin is its (negative) `edge_distance`.
    """

    chart: int = eqx.field(static=True)
    lo: Array
    hi: Array

    def __init__(self, chart, lo, hi):
        if isinstance(chart, bool) or not isinstance(chart, (int, np.integer)):
            raise TypeError(f"ChartBox: `chart` must be an int, got {chart!r}.")
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        if lo.shape != (2,) or hi.shape != (2,):
            raise ValueError(
                f"ChartBox: `lo` and `hi` must have shape (2,), got {lo.shape} and "
                f"{hi.shape}."
            )
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo >= hi):
            raise ValueError(
                f"ChartBox: need lo < hi in both coordinates, got lo={lo.tolist()}, "
                f"hi={hi.tolist()}."
            )
        self.chart = int(chart)
        self.lo = jnp.asarray(lo)
        self.hi = jnp.asarray(hi)

    def margin(self, surface, q, chart):
        if not 0 <= self.chart < surface.num_charts:
            raise ValueError(
                f"ChartBox: chart {self.chart} does not exist on "
                f"{type(surface).__name__} (charts 0..{surface.num_charts - 1})."
            )
        q = jnp.asarray(q)
        lo, hi = self.lo.astype(q.dtype), self.hi.astype(q.dtype)

        def box(qb):
            gaps = jnp.concatenate([qb - lo, hi - qb])
            return jnp.min(jnp.where(jnp.isfinite(gaps), gaps, jnp.inf))

        if isinstance(chart, (int, np.integer)) and int(chart) == self.chart:
            return box(q)  # a static chart: no change of chart
        same = jnp.asarray(chart) == self.chart
        other = surface.inverse(surface.embed(q, chart), self.chart)
        qb = jnp.where(same, q, other)
        m = box(qb)
        edge = surface.edge_distance(qb, self.chart)
        return jnp.where(same | (edge >= 0), m, jnp.minimum(m, edge))


class SurfaceBall(AbstractRegion):
    """The points of the surface within `radius` of `center`: a point (3,) in the
    body's frame, or chart coordinates (2,) of chart `chart`.

    - `metric="euclidean"`: distance in R^3, margin `radius - |f(q) - center|`;
    - `metric="geodesic"`: distance along the surface, for surfaces where it has a
      closed form: a plane (`flat`: the Euclidean distance) and a round sphere
      (`sphere_radius`: the great-circle distance); other surfaces raise
      `ValueError` (use the Euclidean ball).
    """

    center: Array
    radius: Array
    metric: str = eqx.field(static=True)
    center_chart: int | None = eqx.field(static=True)

    def __init__(self, center, radius, metric="euclidean", *, chart=None):
        c = np.asarray(center, float)
        if c.shape not in ((2,), (3,)):
            raise ValueError(
                "SurfaceBall: `center` must be a point (3,) or chart coordinates "
                f"(2,), got shape {c.shape}."
            )
        if c.shape == (2,) and chart is None:
            chart = 0
        if metric not in ("euclidean", "geodesic"):
            raise ValueError(
                f'SurfaceBall: `metric` must be "euclidean" or "geodesic", got '
                f"{metric!r}."
            )
        r = float(radius)
        if not (math.isfinite(r) and r > 0):
            raise ValueError(f"SurfaceBall: `radius` must be > 0, got {radius!r}.")
        self.center = jnp.asarray(c)
        self.radius = jnp.asarray(r)
        self.metric = metric
        self.center_chart = None if c.shape == (3,) else int(chart)

    def center_point(self, surface) -> Array:
        """The centre as a point (3,) of the body."""
        if self.center_chart is None:
            return self.center
        return surface.embed(self.center, self.center_chart)

    def margin(self, surface, q, chart):
        q = jnp.asarray(q)
        x = surface.embed(q, chart)
        c = self.center_point(surface).astype(x.dtype)
        r = self.radius.astype(x.dtype)
        if self.metric == "euclidean" or surface.flat:
            return r - safe_norm(x - c)
        if surface.sphere_radius is None:
            raise ValueError(
                f'SurfaceBall: metric="geodesic" needs a closed-form geodesic '
                f"distance (a plane or a round sphere), got {type(surface).__name__}"
                '. Use metric="euclidean".'
            )
        rs = jnp.asarray(surface.sphere_radius, x.dtype)
        # atan2 of |x x c| and x . c: accurate at small and large angles.
        ang = jnp.arctan2(safe_norm(jnp.cross(x, c)), jnp.dot(x, c))
        return r - rs * ang


def check_region(region, name: str):
    """Trace-time check of a `region1=`/`region2=` argument (None or a region)."""
    if region is not None and not isinstance(region, AbstractRegion):
        raise TypeError(
            f"plan: `{name}` must be None or a region (jr.ChartBox, "
            f"jr.SurfaceBall), got {type(region).__name__}."
        )
    return region
