"""Least squares through lifts: what optimistix's Gauss-Newton solvers need to stay
small when their residual runs a diffrax solve (the planners' refinements)."""

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array


def jacobian_jvp(fn: Callable[[Array], Any], x: Array) -> Callable[[Array], Any]:
    """`fn` (a 1-d array to an array, or to a tuple of arrays) with a JVP rule that
    builds the whole Jacobian by forward mode together with the value
    (`jax.jacfwd`) and applies it to the tangent.

    For `optx.least_squares(..., options=dict(jac="fwd"))` around a residual with a
    loop in it (a diffrax lift). The solver linearises the residual with
    `jax.linearize`, which cannot split a `while_loop`'s primal from its tangents,
    so the linear function re-runs the whole loop at each of its uses
    (Levenberg-Marquardt materialises it and its trust region applies it once
    more), and each use is one more copy of the loop in the compiled program.
    Here the Jacobian is computed once per linearisation and its uses are matrix
    products. Same values and first derivatives with respect to `x` as `fn` (the
    JVP itself is not differentiable again, and what `fn` closes over is a
    constant of the rule: this is for a solver's own linearisation, not for
    differentiating through the solve).

    A tuple `(value, aux)` serves `optx.least_squares(..., has_aux=True)` and
    `final_aux` (aux e.g. the end state of the solve inside the residual): the same
    forward pass differentiates both, so the aux's tangent is its true JVP too.

    `x` is an example input (its shape and dtype): `fn` and its Jacobian are traced
    once, here (`eqx.filter_closure_convert`), not once per use: optimistix traces
    the residual several times (its structure, `init`, the loop's body)."""
    jac_fn = eqx.filter_closure_convert(
        jax.jacfwd(lambda x: _twice(fn(x)), has_aux=True), x
    )

    @jax.custom_jvp
    def wrapped(x):
        # optimistix only takes its shape and linearises it; evaluated on its own
        # it computes the Jacobian too (the one trace serves both)
        return jac_fn(x)[1]

    @wrapped.defjvp
    def _jvp(primals, tangents):
        (x,), (tx,) = primals, tangents
        jac, value = jac_fn(x)
        apply = lambda j: jnp.tensordot(j, tx, axes=tx.ndim)
        return value, jax.tree_util.tree_map(apply, jac)

    return wrapped


def _twice(y):
    return y, y


def final_residual(sol, residual: Callable[[Array], Array]) -> Array:
    """The residual at `sol.value` of an `optx.least_squares` solution of a
    Gauss-Newton-type solver (Levenberg-Marquardt, Dogleg): the one its state holds
    for the last accepted point (optimistix >= 0.0.10), else `residual(sol.value)`
    (another copy of the residual's program)."""
    f_info = getattr(sol.state, "f_info", None)
    return _from_state(getattr(f_info, "residual", None), residual, sol.value)


def final_aux(sol, fn: Callable[[Array], tuple[Array, Any]]) -> Any:
    """The aux at `sol.value` of an `optx.least_squares(..., has_aux=True)` solution
    of a Gauss-Newton-type solver: the one its state holds with the last accepted
    point (`state.aux`, set together with `state.f_info` from the same accepted
    evaluation in optimistix 0.0.10 and 0.1.0), else `fn(sol.value)[1]` (another
    copy of the residual's program). Not `sol.aux`: optimistix 0.1.0's step returns
    the previous state's aux, one accepted step behind `sol.value`. Pass `fn` as
    the `jacobian_jvp` wrapper, whose shapes are known without tracing the solve
    inside it again."""
    return _from_state(getattr(sol.state, "aux", None), lambda y: fn(y)[1], sol.value)


def _from_state(stored: Any, fn: Callable[[Array], Any], y: Array) -> Any:
    """`stored` if it has the structure, shapes and dtypes of `fn(y)`, else
    `fn(y)`."""
    expected = jax.eval_shape(fn, y)
    leaves, want = (
        jax.tree_util.tree_leaves(stored),
        jax.tree_util.tree_leaves(expected),
    )
    same = (
        stored is not None
        and jax.tree_util.tree_structure(stored)
        == jax.tree_util.tree_structure(expected)
        and all(
            isinstance(a, jax.Array) and a.shape == e.shape and a.dtype == e.dtype
            for a, e in zip(leaves, want, strict=True)
        )
    )
    return stored if same else fn(y)
