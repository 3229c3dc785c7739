"""Rank of the rolling distribution over a one-parameter family of pairs
(Algorithm 3.1 along a parameter, e.g. the paper's Example 3.2)."""

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._contact import ContactPair
from ._custom_types import ArrayLikeOrSequence
from ._progress import Progress, as_meter
from ._rank import _CHUNK, _evaluate, _strong, default_rtol, sample_configs

# ------------------------------------------------------------- parameter sweeps

# A zoom stops without a drop once the measure is this flat across its bracket,
# relative to its value at the minimum: a positive minimum, not a zero. (Near a zero
# of the form c |x - x0|^p the farther end of the bracket is at least 3^p - 1 times
# the minimum above it, so a drop never stops here.)
_FLAT = 1e-3


class SweepReport(eqx.Module):
    """Rank of the rolling distribution over a one-parameter family of pairs. Made
    by `jr.rank_sweep`; `print(report)` summarises it.

    Fields (NumPy):
    - `params` (K,): the grid; `generic_ranks` (K,): the generic (largest sampled)
      rank at each parameter; `measure` (K,): the median over the samples of the
      `rank`-th scaled singular value, which goes to 0 where the rank drops.
    - `rank` (static): the largest generic rank over the family.
    - `drop_params`, `drop_ranks`, `drop_measure`: each parameter where the generic
      rank drops below `rank`, located to about `xtol` (grid points with a drop,
      and minima of `measure` between grid points refined by zooming), its rank
      there and the measure.
    """

    rank: int = eqx.field(static=True)
    dim: int = eqx.field(static=True)
    params: Any
    generic_ranks: Any
    measure: Any
    drop_params: Any
    drop_ranks: Any
    drop_measure: Any

    def __str__(self) -> str:
        lo, hi = float(self.params.min()), float(self.params.max())
        head = (
            f"Rank sweep over {len(self.params)} parameter values in [{lo:.6g}, "
            f"{hi:.6g}]: generic rank {self.rank} (dim P = {self.dim})"
        )
        if len(self.drop_params) == 0:
            return head + " at every parameter; no drop found."
        drops = "; ".join(
            f"{float(p):.10g} (rank {int(r)}, measure {float(m):.2g})"
            for p, r, m in zip(
                self.drop_params, self.drop_ranks, self.drop_measure, strict=True
            )
        )
        return head + ", dropping at " + drops + "."


def _zoom(evaluate, measure, triple, per_round, max_rounds, xtol):
    """Narrow the bracket `triple = [(x, rank, measure)] * 3` (a minimum of the
    measure at the middle point) around the minimum: `per_round` new points evenly
    inside the bracket each round, the new bracket the neighbours of the smallest
    measure among all points so far in it. Returns `(x, rank, measure)` at the
    smallest measure found."""
    (lo, best, hi) = triple
    for _ in range(max_rounds):
        if hi[0] - lo[0] <= xtol * max(1.0, abs(best[0])):
            break
        if max(lo[2], hi[2]) - best[2] <= _FLAT * best[2]:
            break
        values = np.linspace(lo[0], hi[0], per_round + 2)[1:-1]
        g, s, v = evaluate(values)
        m = measure(s, v)
        # (a new point may coincide with `best`: two equal abscissae would make a
        # bracket of width 0 on the wrong side)
        known = {float(p[0]): p for p in (lo, best, hi)}
        new = {float(values[j]): (values[j], g[j], m[j]) for j in range(per_round)}
        points = [p for _, p in sorted({**new, **known}.items())]
        j = int(np.nanargmin([p[2] for p in points]))
        best = points[j]
        lo, hi = points[max(j - 1, 0)], points[min(j + 1, len(points) - 1)]
    return best


def rank_sweep(
    family: Callable[[Array], ContactPair],
    params: ArrayLikeOrSequence,
    *,
    depth: int = 3,
    num_samples: int = 16,
    seed: int = 0,
    rtol: float | None = None,
    refine: bool = True,
    max_rounds: int = 60,
    xtol: float | None = None,
    margin: float = 0.02,
    singular_margin: float = 1e-2,
    extent: float = 1.0,
    progress_meter: Any = None,
) -> SweepReport:
    """Where does the rank of a family of pairs drop? (Algorithm 3.1 over a
    parameter; e.g. the paper's Example 3.2, a unit ball on balls of radius rho.)

    **Arguments:**
    - `family`: `param -> jr.ContactPair`, traceable in `param` (the surfaces are
      Modules with array parameters), e.g. `lambda r: jr.ContactPair(jr.Sphere(1.0),
      jr.Sphere(r))`. It is `jax.vmap`ped over the parameters.
    - `params` (K,): parameter grid.
    - `num_samples`: configurations per chart pair (`jr.sample_configs`), the same
      for every parameter.
    - `refine`: locate drops between grid points. Every interior local minimum of
      the measure (outside runs of lower rank) is zoomed into: each round evaluates
      new points evenly inside the bracket around the smallest measure so far (as
      many as fill one compiled chunk of configurations, at least 3) and narrows it
      to that point's neighbours, until the bracket is `xtol` wide (relative, for
      parameters above 1; default `8 eps` of the dtype), `max_rounds` rounds have
      run, or the measure is flat across the bracket (a positive minimum). The
      default narrows to floating-point resolution because the rank at a drop is
      only seen there: near Example 3.2's rho = 1 the singular values vanish at
      different rates (at |rho - 1| = 1e-10 the rank reads 3, not 2). A drop is reported at the smallest
      measure found when the generic rank there is below the family's generic rank;
      it replaces the grid point it was zoomed from.

    - `progress_meter`: a diffrax progress meter (default none), stepped after the
      grid and after each zoom.

    **Returns:** a `jr.SweepReport`. For Example 3.2 it reports one drop, at rho = 1
    (rank 2), located to `xtol` from a grid as coarse as `jnp.linspace(0.2, 3, 5)`.
    """
    params = np.asarray(params, dtype=float)
    if params.ndim != 1 or params.shape[0] < 3:
        raise ValueError("rank_sweep: `params` must be a 1-d grid of >= 3 values.")
    base = family(jnp.asarray(params[0]))
    cfg = sample_configs(base, num_samples, seed, margin=margin, extent=extent)
    rtol_ = default_rtol(cfg.coords.dtype) if rtol is None else float(rtol)
    dtype = cfg.coords.dtype
    n = cfg.coords.shape[0]
    xtol_ = 8 * float(np.finfo(dtype).eps) if xtol is None else float(xtol)

    def evaluate(values):
        k = len(values)
        pairs = jax.vmap(family)(jnp.asarray(values, dtype))
        pairs = jax.tree_util.tree_map(
            lambda x: _strong(jnp.repeat(x, n, axis=0)) if eqx.is_array(x) else x,
            pairs,
        )
        coords = jnp.tile(cfg.coords, (k, 1))
        charts = jnp.tile(cfg.charts, (k, 1))
        _, _, sv, ranks, status, reg = _evaluate(
            pairs, coords, charts, int(depth), rtol_
        )
        valid = ((status == 0) & (reg >= singular_margin)).reshape(k, n)
        final = np.where(valid, ranks[:, -1].reshape(k, n), -1)
        return final.max(axis=1), sv.reshape(k, n, -1), valid

    bar = Progress(as_meter(progress_meter, "rank_sweep"))
    generic, sv, valid = evaluate(params)
    top = int(generic.max())

    def measure(sv, valid):
        col = sv[:, :, top - 1]
        return np.array(
            [
                np.median(c[v]) if v.any() else np.nan
                for c, v in zip(col, valid, strict=True)
            ]
        )

    meas = measure(sv, valid)
    k = len(params)
    # grid points with a lower rank, by index: a zoom around one replaces it
    at_grid = {
        int(i): (params[i], generic[i], meas[i]) for i in np.flatnonzero(generic < top)
    }
    refined = []
    if refine:
        # New points per zoom round: as many parameters as fill one chunk of
        # `_evaluate` (each round costs one compiled call), at least 3.
        per_round = max(3, _CHUNK // n)
        minima = [
            i
            for i in range(1, k - 1)
            if meas[i] <= meas[i - 1]
            and meas[i] <= meas[i + 1]
            # inside a run of lower rank there is nothing to narrow
            and not (generic[i - 1] < top or generic[i + 1] < top)
        ]
        bar.total = 1.0 + len(minima)
        bar.update(1)
        for i in minima:
            best = _zoom(
                evaluate,
                measure,
                [(params[j], generic[j], meas[j]) for j in (i - 1, i, i + 1)],
                per_round,
                max_rounds,
                xtol_,
            )
            if best[1] < top:
                at_grid.pop(i, None)
                if not any(
                    abs(best[0] - d[0]) <= xtol_ * max(1.0, abs(best[0]))
                    for d in refined
                ):
                    refined.append(best)
            bar.update(1)
    bar.close()
    drops = list(at_grid.values()) + refined
    drops.sort(key=lambda d: d[0])
    return SweepReport(
        rank=top,
        dim=base.dim,
        params=params,
        generic_ranks=generic,
        measure=meas,
        drop_params=np.array([d[0] for d in drops]),
        drop_ranks=np.array([int(d[1]) for d in drops], dtype=np.int32),
        drop_measure=np.array([d[2] for d in drops]),
    )
