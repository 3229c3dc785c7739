"""Reachability: is a target on the leaf of the rolling distribution through the
start? (Algorithm 3.1, outputs b and c.)"""

import math
from typing import Any

import diffrax as dfx
import equinox as eqx
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._brackets import _frame_function, hall_basis, word_str
from ._contact import Config, ContactPair
from ._lsq import final_aux, final_residual, jacobian_jvp
from ._misc import safe_norm
from ._rank import (
    _broadcast_pair,
    _evaluate,
    _pair_fields,
    as_charts,
    default_rtol,
    static_charts,
    well_conditioned,
)
from ._results import RESULTS, result_message, status_result
from ._stored import one_shot_program

# ------------------------------------------------------------------ reachability


class Reachability(eqx.Module):
    """Is a target on the leaf through the start? (Algorithm 3.1, outputs b and c.)
    Made by `jr.reachability`.

    Fields:
    - `reachable` (bool), `residual` (float): distance from the target's pose to
      the closest pose found on the leaf through the start (0 when the rank is dim
      P: by Chow's theorem every configuration is reachable).
    - `leaf_dim` (int, static): the rank at the start.
    - `basis` (static): the Hall words of the fields that span the leaf.
    - `controls` (leaf_dim,): exponential coordinates `t` of the closest point:
      it is the time-1 flow of `sum_i t_i Y_i` from the start (`basis` fields).
    - `closest` (n,): that configuration, in the charts `charts`.
    - `result`: `RESULTS.successful`, or `RESULTS.unreachable`.
    - `charts` (2,): the charts of the leaf search, `controls` and `closest`: the
      start's, unless it lies near the edge of one of them (then the atlas's best
      chart there, as in `jr.growth_vector`).
    """

    reachable: Any
    residual: Any
    controls: Any
    closest: Any
    result: RESULTS
    leaf_dim: int = eqx.field(static=True)
    dim: int = eqx.field(static=True)
    basis: tuple = eqx.field(static=True)
    charts: Any = None

    def __str__(self) -> str:
        if self.leaf_dim == self.dim:
            return (
                f"Reachable: the rolling distribution has rank {self.dim} = dim P at "
                "the start, so by Chow's theorem every configuration can be reached."
            )
        words = ", ".join(word_str(w) for w in self.basis)
        verdict = "on" if bool(self.reachable) else "not on"
        return (
            f"The reachable set from the start is the {self.leaf_dim}-dimensional "
            f"leaf spanned by {words}; the target is {verdict} it (pose residual "
            f"{float(self.residual):.3g})."
        )


def _independent_columns(scaled: np.ndarray, rank: int, rtol: float) -> list[int]:
    """Greedy choice, in Hall order, of `rank` columns spanning the frame."""
    chosen: list[int] = []
    for j in range(scaled.shape[1]):
        trial = scaled[:, chosen + [j]]
        sv = np.linalg.svd(trial, compute_uv=False)
        if sv[-1] > rtol * max(sv[0], 1.0):
            chosen.append(j)
        if len(chosen) == rank:
            break
    return chosen


def reachability(
    pair: ContactPair,
    p0,
    pf,
    *,
    depth: int = 3,
    rtol: float | None = None,
    tol: float = 1e-6,
    ode_steps: int = 128,
    throw: bool = False,
) -> Reachability:
    """Can `pf` be reached from `p0` by rolling? (Algorithm 3.1, outputs b and c;
    docs/math.md section 4.)

    If the brackets span dim P at `p0`, yes (Chow's theorem; `residual` 0). If they
    span only r < dim P (an integrable distribution, e.g. two equal balls), the
    reachable set is the r-dimensional leaf through `p0`. The leaf near `p0` is
    parametrised by exponential coordinates: `t -> Phi(t)`, the time-1 flow from
    `p0` of `sum_i t_i Y_i`, where `Y_1..Y_r` are r fields of the Hall frame that
    are independent at `p0` (for two equal balls, X1 and X2). The flow is
    integrated with diffrax (Tsit5, `ode_steps` equal steps: error ~ ode_steps^-5,
    and cheap to differentiate in forward mode), and `t` minimises the distance
    between the poses `pair.pose(Phi(t))` and `pair.pose(pf)` (Levenberg-Marquardt,
    optimistix) from the linearised guess, then from 0 if that fails. `pf` is on the leaf when that distance (`residual`, a
    chart-independent Frobenius norm of the 4x4 pose difference) is at most `tol`.
    This is a local search: a target that no single such flow reaches may be
    reported off the leaf.

    `throw=True` raises (`jr.RESULTS.unreachable`) when the target is off the leaf.
    """
    cfg0, cfgf = pair.config(p0), pair.config(pf)
    dtype = cfg0.coords.dtype
    rtol_ = default_rtol(dtype) if rtol is None else float(rtol)
    pairs = _broadcast_pair(pair, 2)
    # The rank and the leaf search in charts where neither configuration is near
    # an edge (see `jr.growth_vector`): in the sphere's chart 0 near a pole a ball
    # on the plane read rank 2, "unreachable", and the leaf search of two equal
    # balls, whose flow keeps its charts, failed from 0.07 from the pole.
    cfg0, cfgf = well_conditioned(pair, cfg0), well_conditioned(pair, cfgf)
    # Host arrays (eager jnp ops would each compile a program on first use).
    coords = np.stack([np.asarray(cfg0.coords), np.asarray(cfgf.coords, dtype)])
    charts = np.stack([np.asarray(cfg0.charts), np.asarray(cfgf.charts)])
    frame, scales, _, ranks, status, _ = _evaluate(
        pairs, coords, charts, int(depth), rtol_
    )
    if np.any(status != 0):
        which = int(np.flatnonzero(np.asarray(status) != 0)[0])
        raise ValueError(
            f"reachable: {('the start p0', 'the target pf')[which]} is not a valid "
            f"configuration: {result_message(status_result(status[which]))}"
        )
    rank = int(ranks[0, -1])
    words = hall_basis(2, int(depth))
    dim = pair.dim
    if rank == dim:
        return Reachability(
            reachable=np.asarray(True),
            residual=np.asarray(0.0),
            controls=np.zeros(0),
            closest=np.asarray(cfgf.coords),
            result=RESULTS.successful,
            leaf_dim=dim,
            dim=dim,
            basis=words[:0],
            charts=np.asarray(cfg0.charts),
        )
    scaled = frame[0] / np.where(scales[0] > 0, scales[0], 1.0)[None, :]
    idx = _independent_columns(scaled, rank, rtol_)
    target = pair.pose(cfgf, check=False)
    delta = coords[1] - coords[0]
    delta[-1] -= 2 * np.pi * np.round(delta[-1] / (2 * np.pi))  # wrap_angle
    guess = np.linalg.lstsq(np.asarray(frame[0][:, idx]), delta, rcond=None)[0]
    charts0 = static_charts(cfg0.charts)
    charts0 = cfg0.charts if charts0 is None else charts0
    t_best, res_best, closest_best = None, math.inf, None
    for start in (guess, np.zeros(rank)):
        t, res, closest = _leaf_search(
            pair,
            tuple(idx),
            int(depth),
            cfg0.coords,
            charts0,
            target,
            jnp.asarray(start, dtype),
            int(ode_steps),
        )
        if float(res) < float(res_best):
            t_best, res_best, closest_best = t, res, closest
        if float(res_best) <= tol:
            break
    closest = closest_best
    res_best = np.asarray(res_best)
    ok = res_best <= tol
    result = RESULTS.successful if bool(ok) else RESULTS.unreachable
    if throw:
        res_best = result.error_if(res_best, ~ok)
    return Reachability(
        reachable=np.asarray(ok),
        residual=np.asarray(res_best),
        controls=np.asarray(t_best),
        closest=np.asarray(closest),
        result=result,
        leaf_dim=rank,
        dim=dim,
        basis=tuple(words[i] for i in idx),
        charts=np.asarray(cfg0.charts),
    )


@one_shot_program  # one search per verdict: compiled for a short compile
def _leaf_search(pair, idx, depth, coords0, charts0, target, t0, ode_steps):
    # `charts0`: a tuple of ints (static: the brackets dispatch to those charts
    # directly) or a traced (2,) array.
    charts0 = as_charts(charts0)
    columns = jnp.asarray(idx)
    if max(idx) < 2:

        def basis_fields(c):
            return pair.rolling_fields(Config(c, charts0), check=False)[:, columns]
    else:
        frame_fn = _frame_function(_pair_fields(pair, charts0), 2, depth)

        def basis_fields(c):
            return frame_fn(c)[0][:, columns]

    def flow(t):
        term = dfx.ODETerm(lambda s, y, args: basis_fields(y) @ args)
        sol = dfx.diffeqsolve(
            term,
            dfx.Tsit5(),
            0.0,
            1.0,
            1.0 / ode_steps,
            coords0,
            args=t,
            stepsize_controller=dfx.ConstantStepSize(),
            max_steps=ode_steps,
            adjoint=dfx.ForwardMode(),
            # Fixed steps, exactly `ode_steps` of them, so the solve cannot run out
            # of steps; without `throw` the program holds no host callback and can be
            # stored (jaxroll/_stored.py). A non-finite flow gives a non-finite
            # residual, which never becomes the best leaf.
            throw=False,
        )
        return sol.ys[-1]

    def pose_gap(y):
        g = pair.pose(Config(y, charts0), check=False)
        return (g - target)[:3].reshape(-1)

    def gap_and_end(t):
        y = flow(t)
        return pose_gap(y), y

    # The Jacobian by one batched forward pass per step (`jacobian_jvp`), not by
    # `jax.linearize`, whose linear function would re-run the flow's loop. The
    # flow's end rides along as the aux, so the closest point and its residual are
    # read from the solver's state at the solution (`final_residual`,
    # `final_aux`) instead of flowing once more (each flow is a whole diffrax
    # solve in the program).
    gap = jacobian_jvp(gap_and_end, t0)
    sol = optx.least_squares(
        lambda t, args: gap(t),
        optx.LevenbergMarquardt(rtol=1e-12, atol=1e-12),
        t0,
        has_aux=True,
        options=dict(jac="fwd"),
        max_steps=64,
        throw=False,
    )
    residual = final_residual(sol, lambda t: gap(t)[0])
    closest = final_aux(sol, gap)
    return sol.value, safe_norm(residual), closest
