"""Singular values of small matrices by one-sided Jacobi rotations.

Rank tests of Lie frames take the singular values of thousands of 5 x k frames at
once (`bench/bench_lie.py`'s bracket frame, a user's sweep over configurations). On
the CPU, `jnp.linalg.svd` of a batch is one LAPACK call per matrix (`gesdd`), which
took most of such a batch's time. Here every rotation is arithmetic on two columns,
so under `jax.vmap` it is elementwise over the whole batch, and a sweep is a few
fused loops. (`jr.growth_vector` keeps LAPACK: its batches are small, and its first
call would compile the Jacobi loops; see `_rank.py`.)
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._misc import as_float
from ._stored import stored_program

# Largest matrices of the Jacobi route (the smaller side, and the larger one); larger
# ones go to LAPACK (`jnp.linalg.svd`), whose per-matrix cost is then worth paying.
_JACOBI_MAX_COLUMNS = 8
_JACOBI_MAX_ROWS = 64
# Cyclic Jacobi converges quadratically once the columns are nearly orthogonal: the
# 32768 5 x 5 frames of bench_lie.py are exact to round-off after 5 sweeps (and a
# sixth finds nothing to rotate). The cap only bounds a pathological input's loop.
_MAX_SWEEPS = 40


# Compiled (one program per shape and dtype): eagerly, each call traced and compiled
# the Jacobi `while_loop` anew, 0.14 s a call.
@stored_program(store=False)
@eqx.filter_jit
def singular_values(a: Float[ArrayLike, "n k"]) -> Float[Array, " r"]:
    """The singular values of a matrix, descending, shape (min(n, k),).

    **Arguments:** `a` (n, k), any real matrix; batch with `jax.vmap`.

    **Returns:** the same numbers as `jnp.linalg.svd(a, compute_uv=False)`: up to
    round-off of relative size `eps` against the largest singular value, the small
    ones included (one-sided Jacobi keeps them to high relative accuracy when the
    columns are well scaled; Demmel and Veselić, SIAM J. Matrix Anal. Appl. 13,
    1992).

    For matrices with at most 8 columns (or rows) and 64 rows (or columns), the
    values come from cyclic one-sided Jacobi rotations (Hestenes' method): the
    columns are rotated pairwise until every pair is orthogonal to working precision
    (`|a_i . a_j| <= n eps |a_i| |a_j|`), and the singular values are the column
    norms. Each rotation is arithmetic on two columns, so a `jax.vmap` over many
    small matrices is a few fused loops, where LAPACK's
    `gesdd` is one call per matrix. Larger matrices go to `jnp.linalg.svd`.

    Derivatives (forward and reverse) are those of `jnp.linalg.svd`, through a
    custom JVP. A matrix with NaN or inf gives NaN values; the zero matrix gives
    zeros.
    """
    a = as_float(a)
    if a.ndim != 2:
        raise ValueError(
            f"singular_values: `a` must be a matrix (n, k), got shape {a.shape}; "
            "batch with jax.vmap."
        )
    n, k = a.shape
    if k > n:
        a, n, k = a.T, k, n
    if k == 0:
        return jnp.zeros((0,), a.dtype)
    if k > _JACOBI_MAX_COLUMNS or n > _JACOBI_MAX_ROWS:
        return jnp.linalg.svd(a, compute_uv=False)
    return _jacobi_singular_values(a)


def _dot(x, y) -> Array:
    return jnp.sum(x * y)


def _rotate(x: Array, y: Array, tol: Array) -> tuple[Array, Array, Array]:
    """Rotate columns `x`, `y` (n,) to orthogonality: the plane
    rotation `x' = c x - s y`, `y' = s x + c y` with `t = s / c` the smaller root of
    `t^2 + 2 zeta t - 1 = 0`, `zeta = (|y|^2 - |x|^2) / (2 x.y)`. Pairs already
    orthogonal to `tol` are left alone. Also returns whether it rotated."""
    alpha, beta, gamma = _dot(x, x), _dot(y, y), _dot(x, y)
    rotate = jnp.abs(gamma) > tol * jnp.sqrt(alpha * beta)
    zeta = (beta - alpha) / (2 * jnp.where(rotate, gamma, 1.0))
    # (|zeta| past ~1e154 overflows zeta^2 to inf, and t to its limit 0.)
    t = jnp.where(zeta >= 0, 1.0, -1.0) / (jnp.abs(zeta) + jnp.sqrt(1 + zeta * zeta))
    c = jnp.where(rotate, 1 / jnp.sqrt(1 + t * t), 1.0)
    s = jnp.where(rotate, c * t, 0.0)
    x_new = c * x - s * y
    y_new = s * x + c * y
    return x_new, y_new, rotate


def _descending(values: list) -> list:
    """Sort scalars in descending order by compare-exchanges (a bubble network:
    elementwise under vmap, where a sort is a kernel of its own; bench_lie's frame
    + values ran in 74-77 ms with it and 79-87 ms with `jnp.sort`, 3 rounds)."""
    values = list(values)
    for end in range(len(values) - 1, 0, -1):
        for i in range(end):
            hi = jnp.maximum(values[i], values[i + 1])
            lo = jnp.minimum(values[i], values[i + 1])
            values[i], values[i + 1] = hi, lo
    return values


@jax.custom_jvp
def _jacobi_singular_values(a: Array) -> Array:
    n, k = a.shape
    scale = jnp.max(jnp.abs(a))
    finite = jnp.isfinite(scale)
    # Scaled by the largest entry, so that no squared norm overflows or underflows.
    divisor = jnp.where(finite & (scale > 0), scale, 1.0)
    columns = tuple(a[:, c] / divisor for c in range(k))
    tol = jnp.asarray(n * jnp.finfo(a.dtype).eps, a.dtype)

    def sweep(carry):
        columns, count, _ = carry
        columns = list(columns)
        rotated = jnp.zeros((), bool)
        for i in range(k - 1):
            for j in range(i + 1, k):
                columns[i], columns[j], r = _rotate(columns[i], columns[j], tol)
                rotated = rotated | r
        return tuple(columns), count + 1, rotated

    def more(carry):
        _, count, rotated = carry
        return rotated & (count < _MAX_SWEEPS)

    start = (columns, jnp.zeros((), jnp.int32), finite)
    columns, _, _ = jax.lax.while_loop(more, sweep, start)
    norms = _descending([jnp.sqrt(_dot(col, col)) for col in columns])
    out = jnp.stack(norms) * divisor
    return jnp.where(finite, out, jnp.nan)


@_jacobi_singular_values.defjvp
def _jacobi_singular_values_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    _, dsv = jax.jvp(lambda x: jnp.linalg.svd(x, compute_uv=False), (a,), (da,))
    return _jacobi_singular_values(a), dsv
