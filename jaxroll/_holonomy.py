"""Holonomy of closed contact loops and the Gauss-Bonnet comparison (the paper's
Proposition 4.2; docs/math.md section 6)."""

from typing import Any, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._contact import Config, ContactPair, as_config
from ._curves import _check_user_curve, as_curve
from ._custom_types import ChartIndex, ConfigCoords, Scalar
from ._geometry import geometry_status
from ._lift import lift, rechart
from ._misc import as_float, det2, safe_norm
from ._results import RESULTS, raise_if_failed, status_result
from ._stored import stored_program
from ._surface import AbstractSurface, _check_chart

__all__ = ["HolonomyReport", "curvature_integral", "holonomy", "holonomy_report"]


def holonomy(
    pair: ContactPair,
    p0: Config | ConfigCoords,
    loop: Any,
    on: Literal["obj1", "obj2"] = "obj1",
    **lift_options,
) -> Scalar:
    """The change of contact angle `delta psi = psi(1) - psi(0)` when obj1 rolls along
    the closed loop `loop` (given on `on`, default obj1, in p0's chart for that body;
    see `jr.lift`). The final configuration is re-expressed in p0's charts first, so
    the result does not depend on the charts the lift used; `psi` is accumulated
    continuously, except that chart changes add principal angles, so compare modulo
    `2 pi` for loops that change chart and turn by more than `pi`.

    With obj2 flat (`T2 = 0`) and the loop on obj1 traversed counter-clockwise seen
    from outside, Proposition 4.2 gives `delta psi = -curvature_integral(obj1, loop)`
    (`-2 pi (1 - cos r)` for a small circle of geodesic radius `r` on the unit ball).
    With a curved obj2 the trace on obj2 contributes too: when it is also closed,
    `delta psi = -int_R1 k1 dA1 + int_R2 k2 dA2` (both regions oriented as seen from
    outside their own body; two equal balls give 0). When the trace is not closed,
    `delta psi` compares frames at different points of obj2 and is chart dependent.

    The loop must close on its body: its points at `t = 0` and `t = 1` (in R^3) agree
    to `curve_tol` (as `jr.lift`'s start check), else `jr.RESULTS.not_closed`.

    Extra keyword arguments go to `jr.lift` (tolerances, ...). `throw=True`
    (default) raises, also under `jit`, for an open loop or a failed lift, with the
    code's message; with `throw=False` these give NaN.

    **Example:** `jr.holonomy(jr.ContactPair(jr.Sphere(), jr.Plane()), p0, loop)`.
    """
    throw = lift_options.pop("throw", True)
    p0, loop = _check_loop_args(pair, p0, loop, on)
    dpsi, result = _holonomy_program(pair, p0, loop, on, lift_options)
    return raise_if_failed(dpsi, result, "holonomy: ", throw)


def _check_loop_args(pair, p0, loop, on):
    """Trace-time checks of `holonomy`'s arguments (cheap: no tracing)."""
    if not isinstance(pair, ContactPair):
        raise TypeError(
            f"holonomy: `pair` must be a jr.ContactPair, got {type(pair).__name__}."
        )
    if on not in ("obj1", "obj2"):
        raise ValueError(f'holonomy: `on` must be "obj1" or "obj2", got {on!r}.')
    return as_config(p0, 5), as_curve(loop, check=False)


@stored_program
@eqx.filter_jit
def _holonomy_program(pair, p0, loop, on, lift_options):
    """`holonomy` as one compiled program: `(delta psi or NaN, result)`."""
    dpsi, result, _, _ = _roll_loop(pair, p0, loop, on, lift_options)
    return jnp.where(result == RESULTS.successful, dpsi, jnp.nan), result


def _roll_loop(pair, p0, loop, on, lift_options):
    """The lift of a closed loop: `(delta psi, result, trajectory, final
    configuration in p0's charts)`, `result` `not_closed` for an open loop."""
    p0 = as_config(p0, 5)
    loop = as_curve(loop, check=False)
    lift_options = dict(lift_options)
    lift_options.setdefault("n_save", 1)
    traj = lift(pair, p0, loop, on, throw=False, **lift_options)
    end = rechart(pair, traj.final, p0.charts)
    dpsi = end.psi - p0.psi

    dtype = p0.coords.dtype
    body, chart = (pair.obj1, p0.chart1) if on == "obj1" else (pair.obj2, p0.chart2)
    x0 = loop.point(body, chart, jnp.zeros((), dtype))
    x1 = loop.point(body, chart, jnp.ones((), dtype))
    tol = lift_options.get("curve_tol")
    if tol is None:
        tol = 1e-8 if dtype == jnp.float64 else 1e-4
    closed = safe_norm(x1 - x0) <= tol * (1.0 + safe_norm(x0))
    ok = traj.result == RESULTS.successful
    result = RESULTS.where(ok & ~closed, RESULTS.not_closed, traj.result)
    return dpsi, result, traj, end


class HolonomyReport(eqx.Module):
    """What rolling along a closed loop does, with the Gauss-Bonnet comparison of
    Proposition 4.2. Made by `jr.holonomy_report`.

    Fields (scalars):
    - `delta_psi`: `psi(1) - psi(0)`, as `jr.holonomy` (NaN unless `result` is
      successful).
    - `trace_gap`: `|u(1) - u(0)|` of the other body's contact point, in p0's chart
      of that body: the trace of a closed loop does not close in general.
    - `rolled_length`: the length rolled (`Trajectory.rolled_length`).
    - `curvature_integral`: `int_R k dA` over the region the loop bounds on its body
      (`jr.curvature_integral`, about `center`), and `gauss_bonnet`: the prediction
      `-int_R k dA` of `delta psi`, both only for a loop on obj1 with obj2 flat (else
      None).
    - `result`: a `jr.RESULTS` code (`not_closed` for an open loop, or the lift's).
    """

    delta_psi: jax.Array
    trace_gap: jax.Array
    rolled_length: jax.Array
    curvature_integral: jax.Array | None
    gauss_bonnet: jax.Array | None
    result: RESULTS


def holonomy_report(
    pair: ContactPair,
    p0: Any,
    loop: Any,
    on: Literal["obj1", "obj2"] = "obj1",
    *,
    center: Any = None,
    **lift_options,
) -> HolonomyReport:
    """`jr.holonomy` with what a reader compares it with (Proposition 4.2): the trace
    gap on the other body, the rolled length and, for a loop on obj1 with obj2
    `flat`, `-curvature_integral(obj1, loop, chart, center=center)`.

    Arguments as `jr.holonomy`; `center` goes to `jr.curvature_integral`. With
    `throw=True` (default) an open loop or a failed lift raises; with `throw=False`
    read `report.result`.

    **Example:** for `loop = jr.curves.GeodesicCircle(jr.Sphere(), jnp.zeros(2),
    0.5)` on a plane, `delta_psi` and `gauss_bonnet` are both `-0.769171448`.
    """
    throw = lift_options.pop("throw", True)
    p0, loop = _check_loop_args(pair, p0, loop, on)
    with_integral = on == "obj1" and pair.obj2.flat
    if with_integral:
        _check_chart(pair.obj1, p0.chart1)
    report, integral_result = _report_program(pair, p0, loop, on, center, lift_options)
    if with_integral:
        # As `jr.curvature_integral`: a region that is not regular always raises.
        raise_if_failed(report, integral_result, _INTEGRAL_PREFIX, True)
    return raise_if_failed(report, report.result, "holonomy: ", throw)


@stored_program
@eqx.filter_jit
def _report_program(pair, p0, loop, on, center, lift_options):
    """`holonomy_report` as one compiled program: `(report, result of the curvature integral)`."""
    dpsi, result, traj, end = _roll_loop(pair, p0, loop, on, lift_options)
    ok = result == RESULTS.successful
    other_start, other_end = (p0.u2, end.u2) if on == "obj1" else (p0.u1, end.u1)
    integral = gauss_bonnet = None
    integral_result = RESULTS.successful
    if on == "obj1" and pair.obj2.flat:
        integral, integral_result = _curvature_integral(
            pair.obj1, loop, p0.chart1, center
        )
        gauss_bonnet = -integral
    report = HolonomyReport(
        delta_psi=jnp.where(ok, dpsi, jnp.nan),
        trace_gap=safe_norm(other_end - other_start),
        rolled_length=traj.rolled_length,
        curvature_integral=integral,
        gauss_bonnet=gauss_bonnet,
        result=result,
    )
    return report, integral_result


def _gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def curvature_integral(
    surface: AbstractSurface,
    loop: Any,
    chart: ChartIndex = 0,
    *,
    center: Any = None,
    nodes: int = 24,
    panels: int = 4,
) -> jax.Array:
    """`int_R k dA`: the integral of the Gaussian curvature over the region `R` that
    the closed `loop` (chart coordinates of `chart`) bounds in that chart, by
    quadrature.

    `R` is swept by the cone `q(t, s) = c + s (loop(t) - c)`, `s, t` in `[0, 1]`, from
    `center` `c` (default: the mean of the loop), so

        int_R k dA = int_0^1 int_0^1 k(q) det M(q) s cross(loop(t) - c, loop'(t)) ds dt,

    which counts every point with the loop's winding number around it (exactly the
    region for a simple loop; the cone must stay in the chart's domain). Gauss-Legendre
    with `nodes` points in `s` and `nodes` points on each of `panels` panels of every
    smooth piece of the loop (split at its `jump_ts`) in `t`: spectral accuracy for
    smooth integrands. `det M` carries the chart's orientation, so the result is
    positive for a loop that runs counter-clockwise *seen from outside the body*
    (for a chart with orientation -1, such as the sphere's chart 1, that is clockwise
    in `(u, v)`), and Proposition 4.2 reads `holonomy = -curvature_integral`.

    **Example:** a geodesic circle of radius `r` on the unit sphere gives
    `2 pi (1 - cos r)`.
    """
    if not isinstance(surface, AbstractSurface):
        raise TypeError(
            f"curvature_integral: expected a surface, got {type(surface).__name__}."
        )
    _check_chart(surface, chart)
    loop = as_curve(loop, check=False)
    out, res = _curvature_integral(surface, loop, chart, center, nodes, panels)
    return raise_if_failed(out, res, _INTEGRAL_PREFIX, True)


_INTEGRAL_PREFIX = (
    "curvature_integral: at a quadrature node of the region swept from `center` "
    "to the loop (the region must lie in one chart, regular throughout): "
)


@stored_program
@eqx.filter_jit
def _curvature_integral(surface, loop, chart, center, nodes=24, panels=4):
    """`curvature_integral` as one compiled program: `(integral, result)`."""
    _check_user_curve(loop)
    dtype = as_float(loop(jnp.zeros(()))).dtype
    breaks = [0.0] + ([] if loop.jump_ts is None else list(loop.jump_ts)) + [1.0]
    edges = []
    for a, b in zip(breaks[:-1], breaks[1:], strict=True):
        edges.extend(np.linspace(a, b, panels + 1)[:-1])
    edges.append(1.0)
    x, w = _gauss_legendre(nodes)
    edges = np.asarray(edges)
    h = np.diff(edges)
    t_nodes = jnp.asarray((edges[:-1, None] + h[:, None] * x[None]).reshape(-1), dtype)
    t_weights = jnp.asarray((h[:, None] * w[None]).reshape(-1), dtype)
    s_nodes, s_weights = (jnp.asarray(v, dtype) for v in (x, w))

    gamma, dgamma = jax.vmap(lambda t: jax.jvp(loop, (t,), (jnp.ones_like(t),)))(
        t_nodes
    )
    if center is None:
        c = jnp.sum(gamma * t_weights[:, None], axis=0)
    else:
        c = as_float(center).astype(dtype)
    rel = gamma - c[None, :]
    cross = rel[:, 0] * dgamma[:, 1] - rel[:, 1] * dgamma[:, 0]

    def density(q):
        g = surface.local_geometry(q, chart)
        status = geometry_status(surface, q, chart, g)
        return det2(g.curvature) * det2(g.metric), status

    q = c[None, None, :] + s_nodes[None, :, None] * rel[:, None, :]
    dens, status = jax.vmap(jax.vmap(density))(q)
    _, status_loop = jax.vmap(density)(gamma)
    inner = jnp.sum(dens * (s_nodes * s_weights)[None, :], axis=1)
    out = jnp.sum(inner * cross * t_weights)
    # Every quadrature node must be a regular point of the chart: a region that
    # leaves the chart's domain or covers a singular point (a pole) would give a
    # finite but wrong integral.
    status = jnp.concatenate([status.reshape(-1), status_loop])
    # (leaving the domain is reported first: near a chart's singular edge, such as
    # the sphere's pole, nodes may also count as singular)
    code = jnp.where(
        jnp.any(status == 1),
        1,
        jnp.where(jnp.any(status == 2), 2, jnp.where(jnp.any(status == 3), 3, 0)),
    )
    return out, status_result(code)
