"""Lie brackets and Hall bases of vector fields (docs/math.md section 4).

`lie_bracket` composes vector fields with jvps; `hall_basis` lists iterated brackets
without redundant elements; `lie_frame` evaluates a whole Hall basis of a frame of
fields at once (sharing every primal and batching the jvps of each level with
`jax.vmap`).
"""

from collections.abc import Callable, Sequence
from typing import Any, TypeAlias

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from ._misc import as_float, safe_norm

HallWord: TypeAlias = int | tuple  # a generator index, or a pair of HallWords

# --------------------------------------------------------------------- brackets


class LieBracket(eqx.Module):
    """The Lie bracket `[X, Y](p) = DY(p) X(p) - DX(p) Y(p)` of two vector fields
    (docs/math.md section 4), itself a vector field: call it as `Z(p, *args)`.

    `X(p, *args)` and `Y(p, *args)` map a point `p` of shape (n,) to a tangent vector
    of shape (n,); the extra `args` are passed through and not differentiated. Made
    by `jr.lie_bracket`; brackets nest to any depth.
    """

    X: Callable
    Y: Callable

    def __call__(self, p: Array, *args: Any) -> Array:
        p = as_float(p)
        X = lambda q: self.X(q, *args)
        Y = lambda q: self.Y(q, *args)
        # Three evaluations, not four: Y(p) is the primal of Y's jvp (nested
        # brackets multiply the saving, in tracing and in the program's size).
        x = X(p)
        if x.shape != p.shape:
            # (the error path only: Y's shape for the message)
            _shape_error(p, x.shape, jax.eval_shape(Y, p).shape)
        y, dy_x = jax.jvp(Y, (p,), (x,))
        if y.shape != p.shape:
            _shape_error(p, x.shape, y.shape)
        return dy_x - jax.jvp(X, (p,), (y,))[1]


def _shape_error(p, x_shape, y_shape):
    raise ValueError(
        "lie_bracket: both vector fields must return a tangent vector of the "
        f"point's shape {p.shape}, got {x_shape} and {y_shape}."
    )


def lie_bracket(X: Callable, Y: Callable) -> LieBracket:
    """The Lie bracket `[X, Y]` of two vector fields, as a new vector field.

    **Arguments:** `X`, `Y`: functions `p -> p'` from shape (n,) to (n,) (extra
    positional arguments are passed through: `X(p, *args)`). Any JAX-traceable field
    works, including other brackets.

    **Returns:** a callable `Z` with `Z(p) = DY(p) X(p) - DX(p) Y(p)` (two jvps, docs/math.md
    section 4). Flowing along `X, Y, -X, -Y` for time `s` each moves `p` by
    `s^2 Z(p) + O(s^3)`.

    **Example:**

        X1 = lambda p: pair.rolling_fields(p)[:, 0]
        X2 = lambda p: pair.rolling_fields(p)[:, 1]
        X3 = jr.lie_bracket(X1, X2)
        X4 = jr.lie_bracket(X1, X3)

    To evaluate many brackets of one frame of fields at once, `jr.lie_frame`
    compiles faster: it shares the primal and batches the jvps of each depth.
    """
    if not callable(X) or not callable(Y):
        raise TypeError("lie_bracket: both arguments must be callables p -> p'.")
    return LieBracket(X, Y)


# ------------------------------------------------------------------- Hall basis


def hall_basis(num_generators: int, depth: int) -> tuple[HallWord, ...]:
    """A Hall basis of the free Lie algebra on `num_generators` generators, up to
    degree `depth`, ordered by degree.

    A generator is its index `i` (0-based: `0` is X1); a bracket `[A, B]` is the pair
    `(A, B)`. With the basis ordered by degree (and by construction within a degree),
    `(A, B)` is a Hall word when `A < B` and, if `B = (B1, B2)`, `B1 <= A`. For two
    generators this gives X1, X2, [X1,X2], [X1,[X1,X2]], [X2,[X1,X2]], ... (docs/math.md
    section 4's X3, X4, X5); the number of words of degree k is Witt's formula
    `(1/k) sum_{d|k} mu(d) m^(k/d)`: 2, 1, 2, 3, 6, 9, ... for m = 2.
    """
    if int(num_generators) < 1 or int(depth) < 1:
        raise ValueError("hall_basis: need num_generators >= 1 and depth >= 1.")
    words, left, right, degree = _hall_indices(int(num_generators), int(depth))
    return words


def _hall_indices(m: int, depth: int):
    """Hall words plus, for each, the indices of its factors (-1 for generators) and
    its degree."""
    words: list[HallWord] = list(range(m))
    left, right, degree = [-1] * m, [-1] * m, [1] * m
    for k in range(2, depth + 1):
        new = []
        for b in range(len(words)):
            for a in range(b):
                if degree[a] + degree[b] != k:
                    continue
                if right[b] >= 0 and left[b] > a:
                    continue
                new.append((a, b))
        for a, b in new:
            words.append((words[a], words[b]))
            left.append(a)
            right.append(b)
            degree.append(k)
    return tuple(words), tuple(left), tuple(right), tuple(degree)


def word_str(word: HallWord, names: Sequence[str] | None = None) -> str:
    """`(0, (0, 1))` -> `"[X1, [X1, X2]]"` (or with the given generator names)."""
    if isinstance(word, int):
        return names[word] if names is not None else f"X{word + 1}"
    return f"[{word_str(word[0], names)}, {word_str(word[1], names)}]"


# ------------------------------------------------------------------------ frames


def _level_plan(left, right, degree, k):
    """For the words of degree k: which derivatives they need. A word `(a, b)` needs
    `D col_b [col_a]` and `D col_a [col_b]`; a tangent `t` is pushed through the
    function of the lowest level that holds all its partners."""
    new = [i for i, d in enumerate(degree) if d == k]
    partner_deg: dict[int, int] = {}
    for i in new:
        a, b = left[i], right[i]
        partner_deg[a] = max(partner_deg.get(a, 0), degree[b])
        partner_deg[b] = max(partner_deg.get(b, 0), degree[a])
    groups: dict[int, list[int]] = {}
    for t, level in sorted(partner_deg.items()):
        groups.setdefault(level, []).append(t)
    return new, groups


def _frame_function(fields: Callable, m: int, depth: int) -> Callable:
    """`fn(p) -> (frame, scales)`: the Hall basis of the columns of `fields(p)` (n, m)
    up to `depth`, columns in `hall_basis` order, and each column's cancellation
    scale (see `lie_frame`). Up to degree 3 (every default of jaxroll) the frame
    comes from one batched second-order jvp (`_second_order_frame`); deeper frames
    nest one batched jvp per degree."""
    if depth <= 3:
        return _second_order_frame(fields, m, depth)
    return _nested_frame(fields, m, depth)


def _check_fields(f, p, m: int) -> None:
    if f.ndim != 2 or f.shape != (p.shape[0], m):
        raise ValueError(
            f"lie_frame: `fields(p)` must have shape ({p.shape[0]}, {m}) (one "
            f"column per vector field), got {f.shape}."
        )


def _second_order_frame(fields: Callable, m: int, depth: int) -> Callable:
    """The Hall frame up to degree 3 from the jet of `F = fields` at `p` to second
    order (docs/math.md section 4): with `J_c = DX_c` and `H_c[a, b] = D^2 X_c[X_a,
    X_b]`,

        [X_a, X_b]        = J_b X_a - J_a X_b,
        [X_c, [X_a, X_b]] = DY X_c - J_c Y,   Y = [X_a, X_b],
        DY X_c            = H_b[a, c] + J_b J_a X_c - H_a[b, c] - J_a J_b X_c.

    `J` and the `H` needed come from one `jax.vmap` of a jvp of a jvp of `F` (over
    the n unit tangents, for `J`, and the pairs `(X_a, X_b)`, `a <= b`), so the
    program holds `F` and its second-order jvp once: about a third of the nested
    route's size (`_nested_frame`, the same values to round-off and the same
    cancellation scales), which is what compile time follows."""
    words, left, right, degree = _hall_indices(m, depth)

    def fn(p):
        p = as_float(p)
        f = fields(p)
        _check_fields(f, p, m)
        n = p.shape[0]
        if depth == 1:
            return f, safe_norm(f, axis=0)
        # Tangent pairs (v, w) of the batched jvp of a jvp: (e_j, 0) gives the
        # Jacobian's columns, (X_a, X_b) the second derivatives degree 3 needs.
        pairs = [(a, b) for a in range(m) for b in range(a, m)] if depth == 3 else []
        inner = [jnp.eye(n, dtype=p.dtype)] + [f[:, a][None] for a, _ in pairs]
        outer = [jnp.zeros((n, n), p.dtype)] + [f[:, b][None] for _, b in pairs]
        inner, outer = jnp.concatenate(inner), jnp.concatenate(outer)

        def second(v, w):
            dfv = lambda q: jax.jvp(fields, (q,), (v,))[1]
            return jax.jvp(dfv, (p,), (w,))

        first, hess = jax.vmap(second)(inner, outer)  # (K, n, m) each
        jac = jnp.moveaxis(first[:n], 0, 1)  # (n, n, m): jac[:, :, c] = DX_c
        pair_index = {ab: n + j for j, ab in enumerate(pairs)}

        def H(c, a, b):  # D^2 X_c[X_a, X_b]
            return hess[pair_index[(min(a, b), max(a, b))], :, c]

        cols = [f[:, i] for i in range(m)]
        scales = [safe_norm(c) for c in cols]
        for i in range(m, len(words)):
            a, b = left[i], right[i]
            if degree[i] == 2:
                db_a, da_b = jac[:, :, b] @ cols[a], jac[:, :, a] @ cols[b]
            else:  # a generator c = a, Y = [X_a', X_b'] at index b
                c, (a2, b2) = a, (left[b], right[b])
                Ja, Jb, Jc = jac[:, :, a2], jac[:, :, b2], jac[:, :, c]
                xc = cols[c]
                db_a = H(b2, a2, c) + Jb @ (Ja @ xc) - H(a2, b2, c) - Ja @ (Jb @ xc)
                da_b = Jc @ cols[b]
            cols.append(db_a - da_b)
            scales.append(safe_norm(db_a) + safe_norm(da_b))
        return jnp.stack(cols, axis=1), jnp.stack(scales)

    return fn


def _nested_frame(fields: Callable, m: int, depth: int) -> Callable:
    """The Hall frame to any depth, one `jax.vmap` of jvps of the previous degree's
    frame function per degree (only along the columns each new bracket needs)."""
    words, left, right, degree = _hall_indices(m, depth)
    counts = [sum(1 for d in degree if d <= k) for k in range(depth + 1)]

    def level(k: int, p, with_scales: bool):
        f = fields(p)
        _check_fields(f, p, m)
        if k == 1:
            return f, (safe_norm(f, axis=0) if with_scales else None)
        cols, scales = level(k - 1, p, with_scales)
        new, groups = _level_plan(left, right, degree, k)
        deriv: dict[tuple[int, int], Array] = {}
        for lvl, ts in groups.items():
            tangents = cols[:, jnp.asarray(ts)].T

            def push(t, lvl=lvl):
                return jax.jvp(lambda q: level(lvl, q, False)[0], (p,), (t,))[1]

            d = jax.vmap(push)(tangents)  # (len(ts), n, counts[lvl])
            for j, t in enumerate(ts):
                deriv[t] = d[j]
        out, out_scales = [], []
        for i in new:
            a, b = left[i], right[i]
            # deriv[t][:, c] is D(col c)[col t]: [A, B] = DB A - DA B.
            db_a, da_b = deriv[a][:, b], deriv[b][:, a]
            out.append(db_a - da_b)
            if with_scales:
                out_scales.append(safe_norm(db_a) + safe_norm(da_b))
        cols = jnp.concatenate([cols, jnp.stack(out, axis=1)], axis=1)
        if with_scales:
            scales = jnp.concatenate([scales, jnp.stack(out_scales)])
        return cols, scales

    def fn(p):
        p = as_float(p)
        frame, scales = level(depth, p, True)
        assert frame.shape[1] == counts[depth]
        return frame, scales

    return fn


def lie_frame(
    fields: Callable, p: ArrayLike, depth: int = 3, *args: Any
) -> tuple[Array, Array]:
    """All Hall-basis brackets of a frame of vector fields, up to `depth`, at `p`.

    **Arguments:**
    - `fields`: `fields(p, *args) -> (n, m)`, one vector field per column (e.g.
      `pair.rolling_fields`, whose columns are X1, X2).
    - `p`: the point, shape (n,). Batch with `jax.vmap`.
    - `depth`: largest bracket degree.

    **Returns:** `(frame, scales)`: `frame` (n, k) holds the values of the words of
    `jr.hall_basis(m, depth)` in that order (for m = 2, depth 3: X1, X2, [X1,X2],
    [X1,[X1,X2]], [X2,[X1,X2]]); `scales` (k,) is each column's *cancellation
    scale*: `|X_i|` for a generator and `|DB A| + |DA B|` for `[A, B]`. A bracket
    that vanishes identically comes out as round-off of relative size `eps` against
    its scale, which is what `growth_vector`'s tolerance is measured against.

    Each degree is one `jax.vmap` of jvps of the previous degree's frame function
    (only along the columns each new bracket needs), so the frame compiles faster
    than the same brackets composed with `jr.lie_bracket` (see
    `bench/bench_lie.py`); the values agree to round-off.
    """
    p = as_float(p)
    p = eqx.error_if(
        p, ~jnp.all(jnp.isfinite(p)), "lie_frame: the point `p` contains NaN or inf."
    )
    m = jax.eval_shape(lambda q: fields(q, *args), p).shape[-1]
    return _frame_function(lambda q: fields(q, *args), m, depth)(p)
