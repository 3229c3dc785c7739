"""One result-code scheme for lifts, rank reports, plans and every status check.

`jr.RESULTS` subclasses `diffrax.RESULTS` (itself a subclass of optimistix's and
lineax's), as diffrax subclasses optimistix: a code from a diffrax solve or an
optimistix search is *promoted* (`RESULTS.promote(sol.result)`) and keeps its own name
and message (`dt_min_reached`, `nonlinear_max_steps_reached`, ...). jaxroll adds its
own conditions below. Two of diffrax's codes have a jaxroll reading: the lift reports
diffrax's `max_steps_reached` as `max_steps` (with advice for rolling), and its
chart-switching solver signals "left every chart" through `breakdown` (a diffrax solver
step can only return diffrax's own codes), which the lift reports as `outside_domain`.
`nonfinite_input` is also lineax's name; jaxroll's message replaces lineax's.

Each condition's message is written once, here. The status functions
(`ContactPair.status`, `geometry_status`) return small ints for speed under `vmap`;
`status_result` maps them to `RESULTS` items, and `error_if` raises with the item's
message (after a context prefix such as "ContactPair: ").

Reading codes: `result == jr.RESULTS.successful` is a boolean per element (also under
`jit`); `jr.result_name(result)` and `jr.result_message(result)` give the name and the
message, a `str` for one result and a NumPy array of `str` for a batch (from `vmap`,
`jr.lift_many`, `jr.plan_many`).
"""

import functools
import re
import warnings
from collections.abc import Sequence

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Bool, Int

with warnings.catch_warnings():
    warnings.filterwarnings(
        "ignore", "Enumeration has duplicate incompatible values for nonfinite_input"
    )

    # No class docstring: equinox then writes one listing every code (inherited ones
    # included) with its message, which is both the documentation and, below, the
    # public listing of the names.
    class RESULTS(diffrax.RESULTS):  # pyright: ignore[reportGeneralTypeIssues]
        max_steps = (
            "The ODE solver reached `max_steps` before the end of the curve. Increase "
            "`max_steps=`, loosen `rtol`/`atol`, or split the curve."
        )
        chart_singular = (
            "A chart is singular at the point (f_u x f_v = 0, e.g. a pole of the "
            "sphere's chart 0, or the chart function is NaN/inf there). Express the "
            "point in another chart of the surface's atlas (surface.best_chart), or "
            "use a surface with an atlas that covers it."
        )
        outside_domain = (
            "A point is outside the domain of its chart (or a chart index is out of "
            "range), or a contact point left the domain of every chart of its "
            "surface. Move the point to another chart (surface.best_chart), check "
            "that the curve stays on the surface, or add charts to the atlas."
        )
        relative_curvature_singular = (
            "The relative curvature K1 + K2~ is singular (conforming contact, e.g. a "
            "ball in a spherical cup of the same radius, or two planes) or "
            "ill-conditioned: the rolling equations are undefined there. Change the "
            "surfaces (their relative curvature must be invertible) or the "
            "configuration."
        )
        nonfinite_input = (
            "An input (a configuration, chart coordinates, curve parameters or a "
            "surface's parameters) contains NaN or inf. Check the inputs."
        )
        no_convergence = (
            "The solver did not converge to tolerance. Raise the iteration budget, "
            "the number of restarts, or loosen the tolerance."
        )
        unreachable = (
            "The target is not on the leaf reachable from the start (the rolling "
            "distribution has rank below dim P). Pick a target on the reachable leaf."
        )
        region_unreachable = (
            "The target cannot be reached with the contact point inside the given "
            "regions (`region1=`/`region2=`) by the planner's search: some sample of "
            "the best path found leaves a region, or its end misses the target. "
            "Enlarge the regions, move the target inside them, or raise `steps=`."
        )
        curve_mismatch = (
            "The curve does not start at p0's contact point on the body it lies on. "
            "Build the curve from p0 (e.g. jr.curves.FourierLoop(start=...)), or pass "
            "the matching p0; the curve is in the chart that p0 uses for that body."
        )
        not_closed = (
            "The loop does not close on its body (its point at t = 1 differs from "
            "its point at t = 0), so the change of psi is not a holonomy. Close the "
            "loop (a closed jr.curves.Polyline repeats its first vertex; "
            "jr.curves.FourierLoop and jr.curves.Circle are closed), or use jr.lift "
            "for an open curve."
        )
        not_on_surface = (
            "A point given in R^3 is not on the implicit surface F = 0 (its "
            "first-order distance |F| / |grad F| exceeds the tolerance). Pass a point "
            "of the surface (e.g. surface.embed(q, chart)), or project it first "
            "(surface.project(point), its radial projection)."
        )
        not_in_contact = (
            "The pose does not put the bodies in contact: no pair of points with "
            "g f1(q1) = f2(q2) and opposite normals was found (for jr.Disk: the disk "
            "is not upright on the plane). Pass a pose made by pair.pose, or check "
            "its rotation and offset."
        )
        save_times_invalid = (
            "The save times `ts` must be increasing and lie in [0, 1] (in [0, t1] for "
            "jr.roll), with no NaN. Pass increasing save times in that span, or "
            "`n_save=` for equally spaced ones."
        )
        ts_not_increasing = (
            "The save times `ts` of the trajectory must be strictly increasing (the "
            "pose check's finite differences divide by their spacing). Lift with "
            "distinct save times (`n_save=` or an increasing `ts=`)."
        )
        breaks_contact = (
            "The commanded motion breaks contact: the normal slip v[2] must be 0 "
            "(the bodies stay in contact), and jr.Disk stays upright, so its tipping "
            "rate omega[0] must be 0, at every time of jr.roll's span. Command only "
            "tangential slip (v of shape (2,)) and, for the disk, omega = (0, -drive, "
            "steer)."
        )


_TREEDEF = jax.tree_util.tree_structure(RESULTS.successful)


def _index(result: RESULTS) -> Int[ArrayLike, "..."]:
    """The integer code of `result` (its one pytree leaf)."""
    (index,) = jax.tree_util.tree_leaves(result)
    return index


def _item(index: Int[ArrayLike, "..."]) -> RESULTS:
    """The `RESULTS` item(s) with integer code(s) `index`."""
    return jax.tree_util.tree_unflatten(_TREEDEF, [index])


def _names() -> tuple[str, ...]:
    # equinox keeps no public list of an Enumeration's names; the docstring it
    # generates lists each as "- `name`". Every name found is checked against the
    # item it names, and every code must be found.
    names = [None] * len(RESULTS)
    for name in re.findall(r"^- `(\w+)`", RESULTS.__doc__ or "", flags=re.MULTILINE):
        names[int(_index(getattr(RESULTS, name)))] = name
    if None in names:
        raise ImportError(
            "jaxroll: cannot list the names of jr.RESULTS from the docstring equinox "
            "generates for it (an incompatible equinox version?)."
        )
    return tuple(names)


NAMES: tuple[str, ...] = _names()
"""The name of every `RESULTS` code, indexed by the code."""
_MESSAGES = tuple(RESULTS[_item(np.asarray(i, np.int32))] for i in range(len(NAMES)))


def _concrete(result, caller: str) -> np.ndarray:
    if not isinstance(result, RESULTS):
        try:
            result = RESULTS.promote(result)
        except ValueError:
            raise TypeError(
                f"{caller}: expected a jr.RESULTS item (or a diffrax/optimistix "
                f"result), got {type(result).__name__}."
            ) from None
    index = _index(result)
    if isinstance(index, jax.core.Tracer):
        raise TypeError(
            f"{caller}: the result is traced (inside jax.jit or vmap); return it from "
            "the compiled function and read it outside, or compare it under jit with "
            "`result == jr.RESULTS.successful`."
        )
    return np.asarray(index)


def _per_element(table: tuple[str, ...], index: np.ndarray) -> str | np.ndarray:
    out = np.asarray(table)[index]
    return str(out) if out.ndim == 0 else out


def result_name(result: RESULTS | diffrax.RESULTS) -> str | np.ndarray:
    """The name of a result code (`"successful"`, `"max_steps"`, `"dt_min_reached"`,
    ...): a `str` for one result, a NumPy array of `str` of the batch's shape for a
    batched one (from `jax.vmap`, `jr.lift_many`, `jr.plan_many`). A diffrax or
    optimistix result is promoted first. The result must be concrete (outside `jit`).

    **Example:** `jr.result_name(jr.lift_many(pair, p0s, curves, throw=False).result)`
    is an array such as `["successful", "nonfinite_input", ...]`.
    """
    return _per_element(NAMES, _concrete(result, "result_name"))


def result_message(result: RESULTS | diffrax.RESULTS) -> str | np.ndarray:
    """The message of a result code (`""` for success), per element as
    `jr.result_name`."""
    return _per_element(_MESSAGES, _concrete(result, "result_message"))


def result_from_name(name: str | ArrayLike | Sequence[str]) -> RESULTS:
    """The `RESULTS` item(s) called `name` (a str, or an array of str for a batch);
    the inverse of `result_name`."""
    names = np.asarray(name, dtype=str)
    lookup = {n: i for i, n in enumerate(NAMES)}
    unknown = sorted({str(n) for n in names.ravel()} - lookup.keys())
    if unknown:
        raise ValueError(
            f"result_from_name: unknown result code(s) {unknown}; the codes are "
            f"{list(NAMES)}."
        )
    index = np.vectorize(lookup.__getitem__, otypes=[np.int32])(names)
    return _item(index.astype(np.int32))


@functools.cache
def _prefixed(prefix: str) -> tuple[str, ...]:
    return tuple(prefix + m if m else m for m in _MESSAGES)


def error_if(x, pred: Bool[ArrayLike, "..."], result: RESULTS, prefix: str = ""):
    """`equinox.error_if` with the message of `result` (which may differ per batch
    element), after `prefix` (e.g. `"ContactPair: "`). Returns `x`, which must be
    used."""
    return eqx.branched_error_if(x, pred, _index(result), _prefixed(prefix))


# `ContactPair.status` / `geometry_status` codes 0..4, in order.
_STATUS = (
    RESULTS.successful,
    RESULTS.nonfinite_input,
    RESULTS.outside_domain,
    RESULTS.chart_singular,
    RESULTS.relative_curvature_singular,
)
_STATUS_INDEX = np.array([int(_index(r)) for r in _STATUS], np.int32)


def status_result(status: Int[ArrayLike, "..."]) -> RESULTS:
    """The `RESULTS` item of a status code of `ContactPair.status` (0 ok, 1 non-finite,
    2 outside a chart, 3 singular chart, 4 singular relative curvature), per element.
    """
    return _item(jnp.asarray(_STATUS_INDEX)[jnp.asarray(status)])


class JaxrollError(eqx.EquinoxRuntimeError):
    """Raised by a jaxroll entry point (with `throw=True`) after its compiled program
    returned a failure code. Subclasses `equinox.EquinoxRuntimeError`, which is what
    the same check raises when the entry point is itself inside the user's `jax.jit`
    or `jax.vmap` (then equinox's in-program check raises it).

    **Attributes:** `result` (the `RESULTS` item(s), concrete), `name` (the first
    failure's code name), `index` (the first failing batch index as a tuple, `()` for
    an unbatched call), `count` (how many elements failed).
    """

    def __init__(self, message: str, result=None, name="", index=(), count=0):
        super().__init__(message)
        self.result = result
        self.name = name
        self.index = index
        self.count = count


def raise_if_failed(x, result: RESULTS, prefix: str = "", throw: bool = True):
    """The third error tier for compiled entry points: check `result` (one code or a
    batch of codes) *after* the program returned, and raise `jr.JaxrollError` naming
    the code's message and, for a batch, the first failing index and the number of
    failures. Returns `x` unchanged when everything succeeded or `throw=False`.

    Checks inside the program would be host callbacks, which JAX's persistent
    compilation cache refuses; checking here keeps every program cacheable. When
    `result` is traced (the entry point is inside the user's `jit`/`vmap`), this falls
    back to the in-program check `error_if` (use the returned value).
    """
    if not throw:
        return x
    index = _index(result)
    if isinstance(index, jax.core.Tracer):
        return error_if(x, result != RESULTS.successful, result, prefix)
    codes = np.asarray(index)
    failed = codes != 0
    if not failed.any():
        return x
    first = tuple(int(i) for i in np.argwhere(failed)[0]) if codes.ndim else ()
    code = int(codes[first]) if codes.ndim else int(codes)
    where = ""
    if codes.ndim:
        where = (
            f" (batch element {first[0] if len(first) == 1 else first}; "
            f"{int(failed.sum())} of {codes.size} failed, see `.result` with "
            "throw=False)"
        )
    raise JaxrollError(
        prefix + _MESSAGES[code] + where,
        result=_item(codes),
        name=NAMES[code],
        index=first,
        count=int(failed.sum()),
    )
