"""Rank of the rolling distribution over a one-parameter family of pairs
(Algorithm 3.1 along a parameter, e.g. the paper's Example 3.2)."""

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from ._contact import ContactPair
from ._rank import _evaluate, _strong, default_rtol, sample_configs

# ------------------------------------------------------------- parameter sweeps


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


def rank_sweep(
    family: Callable[[Array], ContactPair],
    params: ArrayLike,
    *,
    depth: int = 3,
    num_samples: int = 16,
    seed: int = 0,
    rtol: float | None = None,
    refine: bool = True,
    max_rounds: int = 20,
    xtol: float = 1e-10,
    margin: float = 0.02,
    singular_margin: float = 1e-2,
    extent: float = 1.0,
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
    - `refine`: locate drops between grid points: every interior local minimum of
      the measure is zoomed into (K new points per round, up to `max_rounds`, until
      the bracket is `xtol` wide); a drop is reported where the generic rank at the
      minimum is below the family's generic rank.

    **Returns:** a `jr.SweepReport`. For Example 3.2 on [0.2, 5] it reports one drop,
    at rho = 1 (rank 2).
    """
    params = np.asarray(params, dtype=float)
    if params.ndim != 1 or params.shape[0] < 3:
        raise ValueError("rank_sweep: `params` must be a 1-d grid of >= 3 values.")
    base = family(jnp.asarray(params[0]))
    cfg = sample_configs(base, num_samples, seed, margin=margin, extent=extent)
    rtol_ = default_rtol(cfg.coords.dtype) if rtol is None else float(rtol)
    dtype = cfg.coords.dtype
    n = cfg.coords.shape[0]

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
    drops = [(params[i], generic[i], meas[i]) for i in np.nonzero(generic < top)[0]]
    if refine:
        k = len(params)
        for i in range(1, k - 1):
            if generic[i] < top:
                continue
            if not (meas[i] <= meas[i - 1] and meas[i] <= meas[i + 1]):
                continue
            lo, hi = params[i - 1], params[i + 1]
            for _ in range(max_rounds):
                values = np.linspace(lo, hi, k)
                g, s, v = evaluate(values)
                m = measure(s, v)
                j = int(np.nanargmin(m))
                best = (values[j], g[j], m[j])
                lo, hi = values[max(j - 1, 0)], values[min(j + 1, k - 1)]
                if hi - lo <= xtol * max(1.0, abs(values[j])):
                    break
            if best[1] < top:
                drops.append(best)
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
