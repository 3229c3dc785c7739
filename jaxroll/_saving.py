"""Saving a diffrax solve at given times without host callbacks.

`diffrax.SaveAt(ts=...)` checks its save times with two `eqx.error_if`s (increasing,
inside `[t0, t1]`). Inside a compiled program the save times are traced values, so the
checks become host callbacks, and a program with a host callback can be neither kept
in JAX's persistent compilation cache nor exported (`jaxroll/_stored.py`). Every lift
with interior save times (`jr.lift`'s default `n_save=101`, the planners' 801-row
final lifts, `jr.roll`) was such a program.

`SaveTimes` wraps the solver instead: each step evaluates the step's own dense output
at the save times that fall inside it, the same interpolation and the same loop
(`equinox.internal.while_loop`, of the kind diffrax picks for the adjoint) that
`SaveAt(ts=...)` runs, and writes them into a buffer carried in the solver state.
diffrax keeps a solver state only from accepted steps, so rows written by a rejected
step are discarded with it, and the steps taken are those of `SaveAt(ts=...)`. The
save times are checked by `save_times_valid`, which callers report as
`RESULTS.save_times_invalid`.
"""

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
from jaxtyping import Array

__all__ = [
    "SaveTimes",
    "WrappedSolver",
    "loop_kind",
    "rows_with_final",
    "save_times_valid",
    "saved_rows",
]


def save_times_valid(ts: Array, t1) -> Array:
    """Whether the save times `ts` (n,) are finite, non-decreasing and in `[0, t1]`
    (what `diffrax.SaveAt(ts=...)` checks with host callbacks): a boolean scalar."""
    inside = jnp.all(jnp.isfinite(ts) & (ts >= 0) & (ts <= t1))
    return inside & jnp.all(ts[1:] >= ts[:-1])


class WrappedSolver(diffrax.AbstractAdaptiveSolver, diffrax.AbstractWrappedSolver):
    """A diffrax solver around another, `solver`: everything but `step` (and what a
    subclass overrides) is the wrapped solver's. Base of `SaveTimes` and of the lift's
    chart-switching solver."""

    solver: eqx.AbstractVar[diffrax.AbstractSolver]

    @property
    def term_structure(self):
        return self.solver.term_structure

    @property
    def interpolation_cls(self):  # pyright: ignore
        return self.solver.interpolation_cls

    @property
    def scan_kind(self):
        # Read by `diffrax.ForwardMode` (a bare Runge-Kutta solver's stages must be a
        # plain `lax` scan to be forward-differentiable; it cannot see through us).
        return getattr(self.solver, "scan_kind", "lax")

    @property
    def term_compatible_contr_kwargs(self):
        return self.solver.term_compatible_contr_kwargs

    def order(self, terms):
        return self.solver.order(terms)

    def strong_order(self, terms):
        return self.solver.strong_order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def init(self, terms, t0, t1, y0, args):
        return self.solver.init(terms, t0, t1, y0, args)

    def func(self, terms, t0, y0, args):
        return self.solver.func(terms, t0, y0, args)


class SaveTimes(WrappedSolver):
    """A diffrax solver that also saves the solution at the times `ts` (n,),
    increasing in `[t0, t1]`, into its state: `(inner state, next index, rows)`,
    rows shaped like `y0` with a leading axis n (inf where not reached). Read them
    with `saved_rows(sol, y0)` (or `rows_with_final`) after a solve with
    `diffrax.SaveAt(solver_state=True)`."""

    solver: diffrax.AbstractSolver
    ts: Array
    # "checkpointed" under `RecursiveCheckpointAdjoint` (reverse mode), "lax" under
    # `ForwardMode`: what diffrax's own saving loop uses (`loop_kind`)
    kind: str = eqx.field(static=True, default="checkpointed")

    def init(self, terms, t0, t1, y0, args):
        n = self.ts.shape[0]
        rows = jax.tree_util.tree_map(
            lambda y: jnp.full((n,) + jnp.shape(y), jnp.inf, jnp.result_type(y)), y0
        )
        inner = self.solver.init(terms, t0, t1, y0, args)
        return inner, jnp.zeros((), jnp.int32), rows

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        inner, k, rows = solver_state
        y1, y_error, dense_info, inner, result = self.solver.step(
            terms, t0, t1, y0, args, inner, made_jump
        )
        interpolation = self.solver.interpolation_cls(t0=t0, t1=t1, **dense_info)
        ts = self.ts
        n = ts.shape[0]

        def more(carry):
            k, _ = carry
            return (k < n) & (ts[jnp.minimum(k, n - 1)] <= t1)

        def save(carry):
            k, rows = carry
            y = interpolation.evaluate(ts[k])
            # `y` first: inside the loop each leaf of `rows` is a write-only buffer
            rows = jax.tree_util.tree_map(
                lambda v, r: r.at[k].set(v.astype(r.dtype)), y, rows
            )
            return k + 1, rows

        k, rows = eqxi.while_loop(
            more,
            save,
            (k, rows),
            max_steps=n,
            buffers=lambda carry: carry[1],
            kind=self.kind,
            checkpoints=n if self.kind == "checkpointed" else None,
        )
        return y1, y_error, dense_info, (inner, k, rows), result


def saved_rows(sol: diffrax.Solution, like):
    """The rows that `SaveTimes` wrote, from a solution saved with
    `diffrax.SaveAt(solver_state=True)`, in the dtypes of `like` (the `y0` given to
    `diffeqsolve`). diffrax takes its time dtype from `t0`, `t1`, `dt0` and the save
    times of `SaveAt(ts=...)`, and promotes the state to it: with the save times here
    instead, float32 inputs in a process with x64 on are integrated in float64
    (Python numbers are float64 there) and come back in float32."""
    return jax.tree_util.tree_map(
        lambda r, y: r.astype(jnp.result_type(y)), sol.solver_state[2], like
    )


def rows_with_final(sol: diffrax.Solution, like):
    """`saved_rows(sol, like)` followed by the row of `t1` (a solve saved with
    `diffrax.SaveAt(t1=True, solver_state=True)`): leading axis n + 1."""
    return jax.tree_util.tree_map(
        lambda r, f: jnp.concatenate([r, f.astype(r.dtype)]),
        saved_rows(sol, like),
        sol.ys,
    )


def loop_kind(adjoint) -> str | None:
    """The saving loop's kind for a diffrax adjoint (as diffrax's own), or None for an
    adjoint that `SaveTimes` does not serve (callers then keep `SaveAt(ts=...)`)."""
    if adjoint is None or isinstance(adjoint, diffrax.RecursiveCheckpointAdjoint):
        return "checkpointed"
    if isinstance(adjoint, diffrax.ForwardMode):
        return "lax"
    return None
