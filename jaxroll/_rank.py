"""Rank of the rolling distribution: growth vectors at one configuration and the
paper's Algorithm 3.1 over sampled configurations (`controllability`)."""

import math
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Int

from ._brackets import _frame_function, _hall_indices, hall_basis
from ._contact import Config, ContactPair
from ._custom_types import ConfigCoords
from ._lift import rechart
from ._misc import eps
from ._progress import Progress, as_meter
from ._results import RESULTS, raise_if_failed, status_result
from ._stored import stored_program

# --------------------------------------------------------------- growth vector


def default_rtol(dtype) -> float:
    """Default relative rank tolerance: `sqrt(eps)` (1.5e-8 in float64, 3.5e-4 in
    float32)."""
    return math.sqrt(eps(dtype))


def static_charts(charts) -> tuple[int, int] | None:
    """`charts` (2,) as a tuple of Python ints when known at trace time, else None:
    passed as a static argument of a jitted program, it keeps the chart dispatch
    static inside the nested jvps of the brackets (no `lax.switch` over the atlas,
    which roughly doubles their compile time)."""
    if isinstance(charts, jax.core.Tracer):
        return None
    c1, c2 = (int(c) for c in np.asarray(charts))
    return c1, c2


def as_charts(charts) -> Int[ArrayLike, "2"]:
    """Inverse of `static_charts` inside the program: a tuple stays a NumPy array
    (`Config` then dispatches statically), a traced array stays traced."""
    if isinstance(charts, tuple):
        return np.asarray(charts, np.int32)
    return charts


def _pair_fields(pair: ContactPair, charts: Int[ArrayLike, "2"]) -> Callable:
    # check=False: `eqx.error_if` inside nested jvps slows compilation markedly;
    # the configuration is checked once with `pair.status` instead.
    return lambda c: pair.rolling_fields(Config(c, charts), check=False)


class GrowthVector(eqx.Module):
    """Ranks of the successive spans of the rolling fields and their brackets at one
    configuration (Algorithm 3.1; docs/math.md section 4). Made by `jr.growth_vector`.

    Fields:
    - `ranks` (depth,) int32: `ranks[k-1]` is the rank of the span of all Hall
      brackets of degree <= k (for the ball on the plane, `(2, 3, 5)`).
    - `singular_values`: a tuple, one array per degree k, the singular values
      (descending) of the scaled frame of degree <= k (see below).
    - `frame` (n, K): the bracket values in `words` order (unscaled).
    - `scales` (K,): each column's cancellation scale (`jr.lie_frame`).
    - `rtol`: the relative tolerance used; `result`: a `jr.RESULTS`.
    - `charts` (2,) int32: the charts whose coordinates `frame` is in: those of the
      configuration given, unless it lay near the edge of one of them (see
      `jr.growth_vector`).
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
    charts: Int[ArrayLike, "2"] | None = None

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
    charts = as_charts(charts)
    fields = _pair_fields(pair, charts)
    frame, scales = _frame_function(fields, 2, depth)(coords)
    _, _, _, degree = _hall_indices(2, depth)
    scaled = frame / jnp.where(scales > 0, scales, 1.0)[None, :]
    svs, ranks = [], []
    for k in range(1, depth + 1):
        count = sum(1 for d in degree if d <= k)
        # LAPACK, not `jr.singular_values`' Jacobi loops: a growth program holds one
        # decomposition per degree, and three Jacobi loops compiled 0.5-0.8 s more
        # for the first `jr.growth_vector` and `jr.controllability` (side by side,
        # 2 rounds), while their batches (1 and 256 points) run as fast either way.
        sv = jnp.linalg.svd(scaled[:, :count], compute_uv=False)
        svs.append(sv)
        ranks.append(jnp.sum(sv > rtol * sv[0]))
    status = pair.status(Config(coords, charts))
    return frame, scales, tuple(svs), jnp.stack(ranks).astype(jnp.int32), status


@stored_program
@eqx.filter_jit
def _growth_program(pair, coords, charts, depth: int, rtol):
    """`growth_vector`'s one compiled program: the frame, its singular values and
    ranks, and the configuration's result code (checked after it returns, so there
    is no host callback in it and the persistent cache can store it). `rtol` is
    traced: another tolerance does not recompile."""
    frame, scales, svs, ranks, status = _growth(pair, coords, charts, depth, rtol)
    return frame, scales, svs, ranks, status_result(status), rtol


def growth_vector(
    pair: ContactPair,
    p: Config | ConfigCoords,
    depth: int = 3,
    *,
    rtol: float | None = None,
    throw: bool = True,
) -> GrowthVector:
    """Growth vector of the rolling distribution at one configuration (Algorithm
    3.1; docs/math.md section 4).

    **Arguments:**
    - `pair`: a `jr.ContactPair` (the disk included, dim P = 4).
    - `p`: a `jr.Config` or a plain array (charts (0, 0)). Batch with `jax.vmap`.
    - `depth`: largest bracket degree (Hall basis of X1, X2, `jr.hall_basis(2,
      depth)`).
    - `rtol`: relative rank tolerance, default `sqrt(eps)` (see `jr.GrowthVector`).
    - `throw`: raise if the configuration is invalid (singular chart, outside its
      chart, singular relative curvature, NaN); otherwise see `result`.

    **Returns:** a `jr.GrowthVector`; e.g. `(2, 3, 5)` for a ball on the plane.

    The rank is the same in every chart, but its numerical value is not: near the
    edge of a chart (a pole of the sphere's chart 0) chart coordinates are
    ill-conditioned, and the unit ball on the plane read `(2, 3, 4)` at 8e-4 from
    the pole and `(2, 2, 2)` at 1e-4. So a concrete `p` closer to the edge of its
    chart than `EDGE_FRACTION` (10 %) of the chart's narrowest finite width is first
    re-expressed (`jr.rechart`) in the chart of the atlas where it lies farthest
    from the edge (`surface.best_chart`), and `frame`, `scales` and the singular
    values are in those charts (`GrowthVector.charts`). Under a transform (a traced
    `p`) the given charts are used. (The margin is float32's: at the default rtol,
    3.5e-4 there, the ball's sigma_5 / sigma_1 in chart 0 is 6.5e-4 at 0.16 from the
    pole and 4.8e-3 at 0.31, the 10 % edge; float64's rtol is 1.5e-8.)
    """
    depth = int(depth)
    if depth < 1:
        raise ValueError("growth_vector: depth must be >= 1.")
    cfg = well_conditioned(pair, pair.config(p))
    dtype = cfg.coords.dtype
    rtol_ = default_rtol(dtype) if rtol is None else rtol
    if not isinstance(rtol_, jax.core.Tracer):
        rtol_ = np.asarray(rtol_, dtype)
    static = static_charts(cfg.charts)
    charts = cfg.charts if static is None else static
    frame, scales, svs, ranks, result, rtol_ = _growth_program(
        pair, cfg.coords, charts, depth, rtol_
    )
    ranks = raise_if_failed(ranks, result, "growth_vector: ", throw)
    words = hall_basis(2, depth)
    return GrowthVector(
        ranks=ranks,
        singular_values=svs,
        frame=frame,
        scales=scales,
        rtol=rtol_,
        result=result,
        words=words,
        dim=pair.dim,
        charts=charts if static is None else np.asarray(static, np.int32),
    )


EDGE_FRACTION = 0.1


def _near_edge(surface, q, chart: int) -> bool:
    """Whether `q` (concrete) lies inside chart `chart`'s domain but within
    `EDGE_FRACTION` of the domain's narrowest finite width from its edge (never for
    an unbounded chart; a point outside is left to the checks, which report it)."""
    lo, hi = (np.asarray(b, float) for b in surface.domain(chart))
    width = hi - lo
    finite = np.isfinite(width)
    if not finite.any():
        return False
    q = np.asarray(q, float)
    distance = np.min(np.minimum(q - lo, hi - q))  # `surface.edge_distance`
    return bool(0 < distance < EDGE_FRACTION * width[finite].min())


def well_conditioned(pair: ContactPair, cfg: Config) -> Config:
    """`cfg` itself, or, when it is concrete and lies near the edge of a chart of an
    atlas with several charts (`_near_edge`), the same configuration in the best
    chart of that surface (`surface.best_chart`, `jr.rechart`); see
    `jr.growth_vector`."""
    if pair.is_disk or isinstance(cfg.coords, jax.core.Tracer):
        return cfg
    static = static_charts(cfg.charts)
    if static is None:
        return cfg
    charts, moved = list(static), False
    for i, (surface, q) in enumerate(((pair.obj1, cfg.u1), (pair.obj2, cfg.u2))):
        if surface.num_charts > 1 and _near_edge(surface, q, static[i]):
            best, _ = surface.best_chart(q, static[i])
            moved |= int(best) != static[i]
            charts[i] = int(best)
    if not moved:
        return cfg
    out = rechart(pair, cfg, tuple(charts))
    return Config(out.coords, tuple(charts))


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
    s1 = pair.obj1.frame(cfg.u1, cfg.chart1).normal_scale
    s2 = pair.obj2.frame(cfg.u2, cfg.chart2).normal_scale
    return jnp.minimum(s1, s2)


_CHUNK = 256


@stored_program
@eqx.filter_jit
def _growth_chunk(pairs, coords, charts, depth: int, rtol: float):
    def one(pair, c, ch):
        frame, scales, svs, ranks, status = _growth(pair, c, ch, depth, rtol)
        reg = _regularity(pair, Config(c, ch))
        return frame, scales, svs[-1], ranks, status, reg

    # One configuration after another (`lax.map`), not `vmap`: the program is the
    # one-configuration growth program in a loop. Measured on the 2-core CPU (ball on
    # a ball, fresh process): the first `jr.controllability` took 2.45-2.49 s
    # against 2.95-3.02 s with `vmap` (tracing the batched second-order jet and
    # compiling its batched form cost ~0.5 s more), and a call 12-14 ms against
    # 7 ms for the 256 configurations; `lax.map(batch_size=4 or 16)` compiled as
    # slowly as `vmap`.
    dynamic, static = eqx.partition(pairs, eqx.is_array)

    def step(xs):
        d, c, ch = xs
        return one(eqx.combine(d, static), c, ch)

    return jax.lax.map(step, (dynamic, coords, charts))


def _strong(x):
    # Weakly and strongly typed leaves would compile two programs (a NumPy array is
    # never weakly typed).
    return jax.lax.convert_element_type(x, jnp.result_type(x)) if eqx.is_array(x) else x


def _host(x):
    """A concrete array as NumPy (the chunks' inputs are prepared on the host: eager
    jnp ops would each compile a program of their own on first use); a traced one
    as it is."""
    return x if isinstance(x, jax.core.Tracer) else np.asarray(x)


def _broadcast_pair(pair, n: int):
    def tile(x):
        if isinstance(x, jax.core.Tracer):
            return _strong(jnp.broadcast_to(x, (n,) + jnp.shape(x)))
        return np.broadcast_to(np.asarray(x), (n,) + np.shape(x))

    return jax.tree_util.tree_map(lambda x: tile(x) if eqx.is_array(x) else x, pair)


def _evaluate(
    pairs, coords, charts, depth: int, rtol: float, chunk: int = _CHUNK, bar=None
):
    """Growth data at `coords[i], charts[i]` for the pair `pairs[i]` (a pair whose
    array leaves carry a leading batch axis). Runs in fixed-size chunks so that
    every call with the same kind of pair reuses one compiled program; `bar` (a
    `Progress`) counts the configurations done."""
    n = coords.shape[0]
    pad = (-n) % chunk

    def padded(x):
        x = _host(x)
        xnp = jnp if isinstance(x, jax.core.Tracer) else np
        return xnp.concatenate([x, xnp.repeat(x[-1:], pad, axis=0)]) if pad else x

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
        if bar is not None:
            bar.update(min(chunk, n - start))
    return jax.tree_util.tree_map(
        lambda *xs: np.concatenate([np.asarray(x) for x in xs])[:n], *outs
    )


_VERDICTS = ("controllable", "generic", "leaf", "varying")


class ControllabilityReport(eqx.Module):
    """Algorithm 3.1 over sampled configurations (docs/math.md section 4). Made by
    `jr.controllability`; `print(report)` says what it found in words.

    Fields (arrays are NumPy, one row per configuration kept):
    - `verdict` (static): `"controllable"` (rank dim P at every sample: by Chow's
      theorem every configuration is reachable from every other), `"generic"`
      (rank dim P at almost every sample, lower at `drops`), `"leaf"` (constant
      rank n < dim P: the reachable set from any p0 is the n-dimensional integral
      manifold through it), `"varying"` (rank below dim P and not constant).
    - `dim`, `depth`, `words` (static); `generic_rank` and `generic_growth`
      (the largest final rank sampled, and the most common growth vector among the
      samples of that rank); `leaf_dim` (= generic rank).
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
    progress_meter: Any = None,
) -> ControllabilityReport:
    """Existence of motion for a pair: the paper's Algorithm 3.1 over sampled
    configurations (docs/math.md section 4).

    Samples `num_samples` configurations in every pair of charts of the two bodies
    (`jr.sample_configs` with `seed`, `margin`, `extent`), evaluates the growth
    vector at all of them with one compiled program (chunks of 256), skips samples
    near a chart singularity (`normal_scale < singular_margin`) or invalid ones,
    and classifies the ranks (see `jr.ControllabilityReport`). Works for the disk
    (dim P = 4).
    `progress_meter` (a diffrax progress meter, default none) counts the sampled
    configurations evaluated.

    **Example:** `print(jr.controllability(jr.ContactPair(jr.Sphere(), jr.Plane())))`
    says the ball can reach every configuration (growth vector (2, 3, 5)).
    """
    cfg = sample_configs(pair, num_samples, seed, margin=margin, extent=extent)
    rtol_ = default_rtol(cfg.coords.dtype) if rtol is None else float(rtol)
    n = cfg.coords.shape[0]
    with Progress(as_meter(progress_meter, "controllability"), n) as bar:
        _, _, smallest_sv, ranks, status, reg = _evaluate(
            _broadcast_pair(pair, n), cfg.coords, cfg.charts, int(depth), rtol_, bar=bar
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
    # The rank can only drop on a closed set of configurations, so the generic rank
    # is the largest one sampled; its growth vector is the most common one among
    # the samples that reach it.
    generic_rank = int(final.max())
    rows, counts = np.unique(ranks[final == generic_rank], axis=0, return_counts=True)
    generic_growth = tuple(int(r) for r in rows[np.argmax(counts)])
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
