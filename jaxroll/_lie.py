"""Lie brackets, iterated rolling brackets and existence of motion (MATH.md section 4).

`lie_bracket` composes vector fields with jvps; `hall_basis` lists iterated brackets
without redundant elements; `lie_frame` evaluates a whole Hall basis of a frame of
fields at once (sharing every primal and batching the jvps of each level with
`jax.vmap`); `growth_vector` turns the frame into ranks with a scale-aware tolerance.
The paper's Algorithm 3.1 is `controllability` (rank over sampled configurations),
`rank_sweep` (over a family of pairs) and `reachability` (is a target on the leaf
through the start?).
"""

import math
from collections.abc import Callable, Sequence
from typing import Any, TypeAlias

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike

from ._contact import Config, ContactPair
from ._geometry import local_geometry
from ._misc import as_float, eps, safe_norm, wrap_angle
from ._results import RESULTS
from ._surface import AbstractSurface

HallWord: TypeAlias = int | tuple["HallWord", "HallWord"]

# --------------------------------------------------------------------- brackets


class LieBracket(eqx.Module):
    """The Lie bracket `[X, Y](p) = DY(p) X(p) - DX(p) Y(p)` of two vector fields
    (MATH.md section 4), itself a vector field: call it as `Z(p, *args)`.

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
        x, y = X(p), Y(p)
        if x.shape != p.shape or y.shape != p.shape:
            raise ValueError(
                "lie_bracket: both vector fields must return a tangent vector of the "
                f"point's shape {p.shape}, got {x.shape} and {y.shape}."
            )
        return jax.jvp(Y, (p,), (x,))[1] - jax.jvp(X, (p,), (y,))[1]


def lie_bracket(X: Callable, Y: Callable) -> LieBracket:
    """The Lie bracket `[X, Y]` of two vector fields, as a new vector field.

    **Arguments:** `X`, `Y`: functions `p -> p'` from shape (n,) to (n,) (extra
    positional arguments are passed through: `X(p, *args)`). Any JAX-traceable field
    works, including other brackets.

    **Returns:** a callable `Z` with `Z(p) = DY(p) X(p) - DX(p) Y(p)` (two jvps, MATH.md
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
    generators this gives X1, X2, [X1,X2], [X1,[X1,X2]], [X2,[X1,X2]], ... (MATH.md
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
    scale (see `lie_frame`)."""
    words, left, right, degree = _hall_indices(m, depth)
    counts = [sum(1 for d in degree if d <= k) for k in range(depth + 1)]

    def level(k: int, p, with_scales: bool):
        f = fields(p)
        if f.ndim != 2 or f.shape != (p.shape[0], m):
            raise ValueError(
                f"lie_frame: `fields(p)` must have shape ({p.shape[0]}, {m}) (one "
                f"column per vector field), got {f.shape}."
            )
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
    (only along the columns each new bracket needs), so the frame compiles in about
    half the time of the same brackets composed with `jr.lie_bracket` (see
    `bench/bench_lie.py`); the values agree to round-off.
    """
    p = as_float(p)
    p = eqx.error_if(
        p, ~jnp.all(jnp.isfinite(p)), "lie_frame: the point `p` contains NaN or inf."
    )
    m = jax.eval_shape(lambda q: fields(q, *args), p).shape[-1]
    return _frame_function(lambda q: fields(q, *args), m, depth)(p)


# -------------------------------------------------------------- singular values


def singular_values(a: Array) -> Array:
    """Singular values of a small matrix, descending, shape (min(n, k),)."""
    return jnp.linalg.svd(as_float(a), compute_uv=False)


# --------------------------------------------------------------- growth vector


def _status_result(status: Array) -> RESULTS:
    """`ContactPair.status` code -> `jr.RESULTS`."""
    items = (
        RESULTS.nonfinite_input,
        RESULTS.outside_domain,
        RESULTS.chart_singular,
        RESULTS.relative_curvature_singular,
    )
    result = RESULTS.successful
    for code, item in enumerate(items, start=1):
        result = RESULTS.where(status == code, item, result)
    return result


def default_rtol(dtype) -> float:
    """Default relative rank tolerance: `sqrt(eps)` (1.5e-8 in float64, 3.5e-4 in
    float32)."""
    return math.sqrt(eps(dtype))


class _ChartView(AbstractSurface):
    """One chart of a surface as a one-chart surface: static chart dispatch (no
    `lax.switch`) inside the nested jvps, which halves their compile time."""

    surface: AbstractSurface
    chart: int = eqx.field(static=True)

    @property
    def num_charts(self) -> int:
        return 1

    def domain(self, i):
        return self.surface.domain(self.chart)

    def orientation(self, i):
        return self.surface.orientation(self.chart)

    def _embed(self, q, i):
        return self.surface._embed(q, self.chart)


def _static_pair(pair: ContactPair, charts) -> tuple[ContactPair, Array] | None:
    """`(pair restricted to the given charts, charts (0, 0))` when `charts` is
    concrete, else None."""
    if isinstance(charts, jax.core.Tracer):
        return None
    c1, c2 = (int(c) for c in np.asarray(charts))
    if pair.is_disk:
        return pair, jnp.zeros(2, jnp.int32)
    view = ContactPair(_ChartView(pair.obj1, c1), _ChartView(pair.obj2, c2))
    return view, jnp.zeros(2, jnp.int32)


def _pair_fields(pair: ContactPair, charts: Array) -> Callable:
    # check=False: `eqx.error_if` inside nested jvps roughly doubles compile time;
    # the configuration is checked once with `pair.status` instead.
    return lambda c: pair.rolling_fields(Config(c, charts), check=False)


class GrowthVector(eqx.Module):
    """Ranks of the successive spans of the rolling fields and their brackets at one
    configuration (Algorithm 3.1; MATH.md section 4). Made by `jr.growth_vector`.

    Fields:
    - `ranks` (depth,) int32: `ranks[k-1]` is the rank of the span of all Hall
      brackets of degree <= k (for the ball on the plane, `(2, 3, 5)`).
    - `singular_values`: a tuple, one array per degree k, the singular values
      (descending) of the scaled frame of degree <= k (see below).
    - `frame` (n, K): the bracket values in `words` order (unscaled).
    - `scales` (K,): each column's cancellation scale (`jr.lie_frame`).
    - `rtol`: the relative tolerance used; `result`: a `jr.RESULTS`.
    - `words` (static): the Hall words of the columns; `dim` (static): dim P.

    Rank rule: the columns are divided by their scales, so the rank does not change
    when a field is rescaled and a bracket that vanishes by cancellation sits at
    round-off (~eps); then `rank = #{sigma_i > rtol * sigma_1}` with
    `rtol = sqrt(eps)` by default.
    """

    ranks: Array
    singular_values: tuple[Array, ...]
    frame: Array
    scales: Array
    rtol: Array
    result: RESULTS
    words: tuple = eqx.field(static=True)
    dim: int = eqx.field(static=True)

    @property
    def growth(self) -> tuple[int, ...]:
        """`ranks` as a tuple of Python ints (needs concrete values)."""
        return tuple(int(r) for r in np.asarray(self.ranks))

    @property
    def rank(self) -> Array:
        """Rank of the whole frame (the last entry of `ranks`)."""
        return self.ranks[-1]

    def __str__(self) -> str:
        ranks = np.asarray(self.ranks)
        if ranks.ndim != 1:
            return f"GrowthVector(batch of shape {ranks.shape[:-1]})"
        full = int(ranks[-1]) == self.dim
        lines = [
            f"growth vector {tuple(int(r) for r in ranks)} (dim P = {self.dim}): "
            + (
                "the brackets span every direction here."
                if full
                else f"the brackets span only {int(ranks[-1])} directions here."
            )
        ]
        sv = np.asarray(self.singular_values[-1])
        lines.append("scaled singular values: " + ", ".join(f"{s:.3g}" for s in sv))
        return "\n".join(lines)


def _growth(pair, coords, charts, depth: int, rtol):
    fields = _pair_fields(pair, charts)
    frame, scales = _frame_function(fields, 2, depth)(coords)
    _, _, _, degree = _hall_indices(2, depth)
    scaled = frame / jnp.where(scales > 0, scales, 1.0)[None, :]
    svs, ranks = [], []
    for k in range(1, depth + 1):
        count = sum(1 for d in degree if d <= k)
        sv = singular_values(scaled[:, :count])
        svs.append(sv)
        ranks.append(jnp.sum(sv > rtol * sv[0]))
    status = pair.status(Config(coords, charts))
    return frame, scales, tuple(svs), jnp.stack(ranks).astype(jnp.int32), status


_growth_jit = eqx.filter_jit(_growth)


def growth_vector(
    pair: ContactPair,
    p,
    depth: int = 3,
    *,
    rtol: float | None = None,
    throw: bool = True,
) -> GrowthVector:
    """Growth vector of the rolling distribution at one configuration (Algorithm
    3.1; MATH.md section 4).

    **Arguments:**
    - `pair`: a `jr.ContactPair` (the disk included, dim P = 4).
    - `p`: a `jr.Config` or a plain array (charts (0, 0)). Batch with `jax.vmap`.
    - `depth`: largest bracket degree (Hall basis of X1, X2, `jr.hall_basis(2,
      depth)`).
    - `rtol`: relative rank tolerance, default `sqrt(eps)` (see `jr.GrowthVector`).
    - `throw`: raise if the configuration is invalid (singular chart, outside its
      chart, singular relative curvature, NaN); otherwise see `result`.

    **Returns:** a `jr.GrowthVector`; e.g. `(2, 3, 5)` for a ball on the plane.
    """
    depth = int(depth)
    if depth < 1:
        raise ValueError("growth_vector: depth must be >= 1.")
    cfg = pair.config(p)
    dtype = cfg.coords.dtype
    rtol_ = default_rtol(dtype) if rtol is None else rtol
    static = _static_pair(pair, cfg.charts)
    if static is None:
        frame, scales, svs, ranks, status = _growth_jit(
            pair, cfg.coords, cfg.charts, depth, rtol_
        )
    else:
        frame, scales, svs, ranks, _ = _growth_jit(
            static[0], cfg.coords, static[1], depth, rtol_
        )
        status = pair.status(cfg)
    result = _status_result(status)
    if throw:
        ranks = result.error_if(ranks, result != RESULTS.successful)
    words = hall_basis(2, depth)
    return GrowthVector(
        ranks=ranks,
        singular_values=svs,
        frame=frame,
        scales=scales,
        rtol=jnp.asarray(rtol_, dtype),
        result=result,
        words=words,
        dim=pair.dim,
    )


# ------------------------------------------------------------ controllability


def _chart_box(surface, chart: int, margin: float, extent: float):
    """The chart's domain shrunk by `margin` of its width on each side (infinite
    sides cut to `[-extent, extent]` first)."""
    lo, hi = surface.domain(chart)
    lo = np.maximum(np.asarray(lo, float), -extent)
    hi = np.minimum(np.asarray(hi, float), extent)
    width = hi - lo
    return lo + margin * width, hi - margin * width


def sample_configs(
    pair: ContactPair,
    num_samples: int,
    seed: int = 0,
    *,
    margin: float = 0.02,
    extent: float = 1.0,
) -> Config:
    """`num_samples` random configurations in every combination of charts of the two
    bodies (so `num_samples * num_charts1 * num_charts2` in all), uniform in each
    chart's domain shrunk by `margin` of its width (away from the edges, where the
    sphere's charts are singular), unbounded coordinates in `[-extent, extent]`,
    `psi` uniform in `[-pi, pi)`. Returns a batched `jr.Config` (leading axis)."""
    if not (
        isinstance(num_samples, (int, np.integer))
        and not isinstance(num_samples, bool)
        and num_samples >= 1
    ):
        raise ValueError(
            f"sample_configs: `num_samples` must be a positive int, got {num_samples!r}."
        )
    rng = np.random.default_rng(seed)
    if pair.is_disk:
        combos = [(0, 0)]
        boxes = [
            (
                np.array([-math.pi, -extent, -extent]),
                np.array([math.pi, extent, extent]),
            )
        ]
    else:
        combos, boxes = [], []
        for c1 in range(pair.obj1.num_charts):
            for c2 in range(pair.obj2.num_charts):
                lo1, hi1 = _chart_box(pair.obj1, c1, margin, extent)
                lo2, hi2 = _chart_box(pair.obj2, c2, margin, extent)
                combos.append((c1, c2))
                boxes.append((np.concatenate([lo1, lo2]), np.concatenate([hi1, hi2])))
    coords, charts = [], []
    for (c1, c2), (lo, hi) in zip(combos, boxes, strict=True):
        q = rng.uniform(lo, hi, (num_samples, lo.shape[0]))
        psi = rng.uniform(-math.pi, math.pi, (num_samples, 1))
        coords.append(np.concatenate([q, psi], axis=1))
        charts.append(np.tile(np.asarray([[c1, c2]], np.int32), (num_samples, 1)))
    dtype = jnp.zeros(()).dtype
    return _batched_config(
        jnp.asarray(np.concatenate(coords), dtype), np.concatenate(charts)
    )


def _batched_config(coords, charts) -> Config:
    out = Config(coords[0], charts[0])
    return eqx.tree_at(
        lambda c: (c.coords, c.charts),
        out,
        (jnp.asarray(coords), jnp.asarray(charts, jnp.int32)),
    )


def _regularity(pair: ContactPair, cfg: Config) -> Array:
    """Smallest `normal_scale` of the two charts at the contact (1 for the disk):
    ~0 near a chart singularity."""
    if pair.is_disk:
        return jnp.ones((), cfg.coords.dtype)
    g1 = local_geometry(pair.obj1, cfg.u1, cfg.chart1)
    g2 = local_geometry(pair.obj2, cfg.u2, cfg.chart2)
    return jnp.minimum(g1.normal_scale, g2.normal_scale)


_CHUNK = 256


@eqx.filter_jit
def _growth_chunk(pairs, coords, charts, depth: int, rtol: float):
    def one(pair, c, ch):
        frame, scales, svs, ranks, status = _growth(pair, c, ch, depth, rtol)
        reg = _regularity(pair, Config(c, ch))
        return frame, scales, svs[-1], ranks, status, reg

    return eqx.filter_vmap(one)(pairs, coords, charts)


def _strong(x):
    # Weakly and strongly typed leaves would compile two programs.
    return jax.lax.convert_element_type(x, jnp.result_type(x)) if eqx.is_array(x) else x


def _broadcast_pair(pair, n: int):
    return jax.tree_util.tree_map(
        lambda x: (
            _strong(jnp.broadcast_to(x, (n,) + jnp.shape(x))) if eqx.is_array(x) else x
        ),
        pair,
    )


def _evaluate(pairs, coords, charts, depth: int, rtol: float, chunk: int = _CHUNK):
    """Growth data at `coords[i], charts[i]` for the pair `pairs[i]` (a pair whose
    array leaves carry a leading batch axis). Runs in fixed-size chunks so that
    every call with the same kind of pair reuses one compiled program."""
    n = coords.shape[0]
    pad = (-n) % chunk

    def padded(x):
        return jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x

    pairs = jax.tree_util.tree_map(padded, pairs)
    coords, charts = padded(coords), padded(charts)
    outs = []
    for start in range(0, n + pad, chunk):
        sl = lambda x, start=start: x[start : start + chunk]
        outs.append(
            _growth_chunk(
                jax.tree_util.tree_map(sl, pairs), sl(coords), sl(charts), depth, rtol
            )
        )
    return jax.tree_util.tree_map(
        lambda *xs: np.concatenate([np.asarray(x) for x in xs])[:n], *outs
    )


_VERDICTS = ("controllable", "generic", "leaf", "varying")


class ControllabilityReport(eqx.Module):
    """Algorithm 3.1 over sampled configurations (MATH.md section 4). Made by
    `jr.controllability`; `print(report)` says what it found in words.

    Fields (arrays are NumPy, one row per configuration kept):
    - `verdict` (static): `"controllable"` (rank dim P at every sample: by Chow's
      theorem every configuration is reachable from every other), `"generic"`
      (rank dim P at almost every sample, lower at `drops`), `"leaf"` (constant
      rank n < dim P: the reachable set from any p0 is the n-dimensional integral
      manifold through it), `"varying"` (rank below dim P and not constant).
    - `dim`, `depth`, `words` (static); `generic_rank` and `generic_growth`
      (the most common final rank and growth vector); `leaf_dim` (= generic rank).
    - `coords` (S, n), `charts` (S, 2), `ranks` (S, depth), `smallest` (S,): the
      dim-P-th scaled singular value (0 if the frame has fewer columns).
    - `drops`: indices of the samples whose final rank is below `generic_rank`.
    - `num_skipped`: samples left out (invalid, or `normal_scale` below
      `singular_margin`: near a chart singularity).
    """

    verdict: str = eqx.field(static=True)
    dim: int = eqx.field(static=True)
    depth: int = eqx.field(static=True)
    words: tuple = eqx.field(static=True)
    generic_rank: int = eqx.field(static=True)
    generic_growth: tuple = eqx.field(static=True)
    num_skipped: int = eqx.field(static=True)
    coords: Any
    charts: Any
    ranks: Any
    smallest: Any
    drops: Any

    @property
    def leaf_dim(self) -> int:
        return self.generic_rank

    @property
    def controllable(self) -> bool:
        return self.verdict == "controllable"

    def __str__(self) -> str:
        n = self.ranks.shape[0]
        head = (
            f"Rolling distribution, Lie brackets to degree {self.depth}, at {n} "
            f"sampled configurations (all chart pairs; {self.num_skipped} skipped near "
            "chart singularities)."
        )
        g = self.generic_growth
        if self.verdict == "controllable":
            body = (
                f"Rank {self.dim} = dim P everywhere sampled (growth vector {g}): "
                "by Chow's theorem every contact configuration can be reached from "
                "every other by rolling."
            )
        elif self.verdict == "generic":
            counts = _rank_counts(self.ranks[self.drops, -1])
            body = (
                f"Rank {self.dim} = dim P at {n - len(self.drops)} of {n} samples "
                f"(growth vector {g}); it drops at {len(self.drops)} ("
                + ", ".join(f"rank {r}: {c}" for r, c in counts)
                + "), e.g. at coords "
                + np.array2string(self.coords[self.drops[0]], precision=3)
                + f" charts {tuple(int(c) for c in self.charts[self.drops[0]])}."
            )
        elif self.verdict == "leaf":
            body = (
                f"Constant rank {self.generic_rank} < dim P = {self.dim} (growth "
                f"vector {g}): the distribution is integrable; from any start the "
                f"reachable set is the {self.generic_rank}-dimensional leaf through "
                "it, and only targets on that leaf can be reached "
                "(jr.reachability decides)."
            )
        else:
            counts = _rank_counts(self.ranks[:, -1])
            body = (
                f"Rank below dim P = {self.dim} and not constant ("
                + ", ".join(f"rank {r}: {c} samples" for r, c in counts)
                + "): Chow's theorem does not decide; the reachable set depends on "
                "the start."
            )
        return head + "\n" + body


def _rank_counts(ranks) -> list[tuple[int, int]]:
    vals, counts = np.unique(np.asarray(ranks), return_counts=True)
    return [(int(v), int(c)) for v, c in zip(vals, counts, strict=True)]


def controllability(
    pair: ContactPair,
    *,
    depth: int = 3,
    num_samples: int = 64,
    seed: int = 0,
    rtol: float | None = None,
    margin: float = 0.02,
    singular_margin: float = 1e-2,
    extent: float = 1.0,
) -> ControllabilityReport:
    """Existence of motion for a pair: the paper's Algorithm 3.1 over sampled
    configurations (MATH.md section 4).

    Samples `num_samples` configurations in every pair of charts of the two bodies
    (`jr.sample_configs` with `seed`, `margin`, `extent`), evaluates the growth vector at all of them in one batched,
    jitted call, skips samples near a chart singularity (`normal_scale <
    singular_margin`) or invalid ones, and classifies the ranks (see
    `jr.ControllabilityReport`). Works for the disk (dim P = 4).

    **Example:** `print(jr.controllability(jr.ContactPair(jr.Sphere(), jr.Plane())))`
    says the ball can reach every configuration (growth vector (2, 3, 5)).
    """
    cfg = sample_configs(pair, num_samples, seed, margin=margin, extent=extent)
    rtol_ = default_rtol(cfg.coords.dtype) if rtol is None else float(rtol)
    n = cfg.coords.shape[0]
    _, _, smallest_sv, ranks, status, reg = _evaluate(
        _broadcast_pair(pair, n), cfg.coords, cfg.charts, int(depth), rtol_
    )
    keep = (status == 0) & (reg >= singular_margin)
    coords = np.asarray(cfg.coords)[keep]
    charts = np.asarray(cfg.charts)[keep]
    ranks = np.asarray(ranks)[keep]
    sv = np.asarray(smallest_sv)[keep]
    dim = pair.dim
    smallest = sv[:, dim - 1] if sv.shape[1] >= dim else np.zeros(sv.shape[0])
    if ranks.shape[0] == 0:
        raise ValueError(
            "controllability: every sampled configuration was invalid or near a "
            "chart singularity; lower `margin`/`singular_margin` or check the pair."
        )
    return _report(pair, int(depth), ranks, coords, charts, smallest, keep)


def _report(pair, depth, ranks, coords, charts, smallest, keep):
    dim = pair.dim
    final = ranks[:, -1]
    rows, counts = np.unique(ranks, axis=0, return_counts=True)
    generic_growth = tuple(int(r) for r in rows[np.argmax(counts)])
    generic_rank = generic_growth[-1]
    if generic_rank < int(final.max()):
        generic_rank = int(final.max())
    drops = np.nonzero(final < generic_rank)[0]
    if np.all(final == dim):
        verdict = "controllable"
    elif generic_rank == dim:
        verdict = "generic"
    elif np.all(final == generic_rank):
        verdict = "leaf"
    else:
        verdict = "varying"
    return ControllabilityReport(
        verdict=verdict,
        dim=dim,
        depth=depth,
        words=hall_basis(2, depth),
        generic_rank=generic_rank,
        generic_growth=generic_growth,
        num_skipped=int(np.sum(~keep)),
        coords=coords,
        charts=charts,
        ranks=ranks,
        smallest=smallest,
        drops=drops,
    )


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
    - `closest` (n,): that configuration, in the start's charts.
    - `result`: `RESULTS.successful`, or `RESULTS.unreachable`.
    """

    reachable: Any
    residual: Any
    controls: Any
    closest: Any
    result: RESULTS
    leaf_dim: int = eqx.field(static=True)
    dim: int = eqx.field(static=True)
    basis: tuple = eqx.field(static=True)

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
    MATH.md section 4.)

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
    coords = jnp.stack([cfg0.coords, cfgf.coords.astype(dtype)])
    charts = jnp.stack([cfg0.charts, cfgf.charts])
    frame, scales, _, ranks, status, _ = _evaluate(
        pairs, coords, charts, int(depth), rtol_
    )
    if np.any(status != 0):
        raise ValueError(
            "reachable: the start or the target is not a valid configuration "
            f"(status codes {tuple(int(s) for s in status)}; see jr.RESULTS)."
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
        )
    scaled = frame[0] / np.where(scales[0] > 0, scales[0], 1.0)[None, :]
    idx = _independent_columns(scaled, rank, rtol_)
    target = pair.pose(cfgf, check=False)
    delta = np.array(cfgf.coords - cfg0.coords)
    delta[-1] = float(wrap_angle(delta[-1]))
    guess = np.linalg.lstsq(np.asarray(frame[0][:, idx]), delta, rcond=None)[0]
    view, charts0 = _static_pair(pair, cfg0.charts)
    t_best, res_best, closest_best = None, math.inf, None
    for start in (guess, np.zeros(rank)):
        t, res, closest = _leaf_search(
            view,
            tuple(idx),
            int(depth),
            Config(cfg0.coords, charts0),
            target,
            jnp.asarray(start, dtype),
            int(ode_steps),
        )
        if float(res) < float(res_best):
            t_best, res_best, closest_best = t, res, closest
        if float(res_best) <= tol:
            break
    closest = closest_best
    ok = res_best <= tol
    result = RESULTS.where(ok, RESULTS.successful, RESULTS.unreachable)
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
    )


@eqx.filter_jit
def _leaf_search(pair, idx, depth, cfg0, target, t0, ode_steps):
    charts0 = cfg0.charts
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
            cfg0.coords,
            args=t,
            stepsize_controller=dfx.ConstantStepSize(),
            max_steps=ode_steps,
            adjoint=dfx.ForwardMode(),
        )
        return sol.ys[-1]

    def residual(t, args):
        g = pair.pose(Config(flow(t), charts0), check=False)
        return (g - target)[:3].reshape(-1)

    sol = optx.least_squares(
        residual,
        optx.LevenbergMarquardt(rtol=1e-12, atol=1e-12),
        t0,
        max_steps=64,
        throw=False,
    )
    t = sol.value
    return t, safe_norm(residual(t, None)), flow(t)
