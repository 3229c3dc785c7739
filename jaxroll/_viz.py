"""Pictures of plans and trajectories (matplotlib, the `viz` extra).

Every function returns its matplotlib `Figure` and saves it when given `path=`
(the format from the file name: `.png`, `.pdf`, `.svg`; `.gif` for `animate`).
matplotlib is imported only when a picture is drawn, so `import jaxroll` works
without it; without a display the Agg backend is used.

Colours follow the roles of a plan's segments (Algorithm 4.1, docs/math.md section 7):
"step 1", "bracket", "holonomy", "shooting", "design".
"""

import os
import sys
from collections.abc import Sequence
from typing import Any

import equinox as eqx
import jax
import numpy as np

from ._custom_types import ArrayLikeOrSequence

ROLE_COLORS = {
    "step 1": "#1f77b4",
    "bracket": "#ff7f0e",
    "holonomy": "#2ca02c",
    "shooting": "#d62728",
    "design": "#9467bd",
}
_OTHER_COLOR = "#7f7f7f"


def role_color(role: str) -> str:
    """The colour used for segments of `role`."""
    return ROLE_COLORS.get(role, _OTHER_COLOR)


def _pyplot():
    """`matplotlib.pyplot`, with the Agg backend when there is no display."""
    try:
        import matplotlib
    except ImportError:
        raise ImportError(
            "jaxroll's pictures need matplotlib (and pillow for GIFs): "
            "pip install 'jaxroll[viz]'"
        ) from None
    if "matplotlib.pyplot" not in sys.modules and not os.environ.get("MPLBACKEND"):
        headless = sys.platform.startswith("linux") and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        )
        if headless:
            matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path, *, tight: bool = True) -> None:
    """Save `fig` at `path` (if given); `tight`: crop to the drawn content (another
    full drawing of the figure), for figures not laid out in advance."""
    if path is not None:
        fig.savefig(
            os.fspath(path), dpi=fig.dpi, bbox_inches="tight" if tight else None
        )


# ----------------------------------------------------------------- plan data


def _split(obj) -> tuple[Any, tuple]:
    """`(trajectory, segments)` of a `jr.Plan` or a bare `jr.Trajectory`."""
    if hasattr(obj, "trajectory") and hasattr(obj, "segments"):
        return obj.trajectory, tuple(obj.segments)
    if hasattr(obj, "states") and hasattr(obj, "ts"):
        return obj, ()
    raise TypeError(f"Expected a jr.Plan or a jr.Trajectory, got {type(obj).__name__}.")


def _finite_rows(traj) -> np.ndarray:
    states = np.asarray(traj.states, dtype=float)
    if states.ndim != 2:
        raise ValueError(
            "Pictures are drawn for one plan or trajectory; index a batch first "
            f"(states have shape {states.shape})."
        )
    return np.all(np.isfinite(states), axis=1)


def _curve_samples(curve, n: int = 200) -> np.ndarray:
    vertices = getattr(curve, "vertices", None)
    if vertices is not None:
        return np.asarray(vertices, dtype=float)
    return np.asarray(_curve_points(curve, np.linspace(0.0, 1.0, n)), dtype=float)


# The pictures' few evaluations of jaxroll functions, each one compiled program
# (loaded from JAX's persistent cache when it is on) instead of eager `vmap`s whose
# every primitive is dispatched and compiled on its own: `jaxroll demo` ran ~70 of
# those per picture.
@eqx.filter_jit
def _curve_points(curve, ts):
    return jax.vmap(curve)(ts)


def _embed_points(surface, qs: np.ndarray, charts) -> np.ndarray:
    """`surface.embed` at the rows of `qs` (N, 2) in `charts` (an int or (N,))."""
    qs = np.asarray(qs)
    charts = np.broadcast_to(np.asarray(charts, np.int32), qs.shape[:1])
    return np.asarray(_embed_rows(surface, qs, charts))


@eqx.filter_jit
def _embed_rows(surface, qs, charts):
    if surface.num_charts == 1:
        return jax.vmap(lambda q: surface.embed(q, 0))(qs)
    return jax.vmap(surface.embed)(qs, charts)


def _surface_length(surface, chart, pts: np.ndarray) -> float:
    """Arc length of a chart-coordinate polyline on `surface` (through R^3)."""
    if surface is None:
        return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    if len(pts) < 2:
        return 0.0
    # Refine the samples so that the chord lengths in R^3 approximate the arc.
    t = np.linspace(0.0, 1.0, 8 * (len(pts) - 1) + 1)
    k = np.minimum((t * (len(pts) - 1)).astype(int), len(pts) - 2)
    s = t * (len(pts) - 1) - k
    fine = pts[k] + s[:, None] * (pts[k + 1] - pts[k])
    xyz = _embed_points(surface, fine, chart)
    return float(np.sum(np.linalg.norm(np.diff(xyz, axis=0), axis=1)))


def segment_ranges(plan, pair=None) -> list[tuple[str, float, float]]:
    """`(role, t_start, t_end)` for each segment of a plan, in the trajectory's time
    `t` in [0, 1]. Segments are located by rolled length (the trajectory's `length`
    against the arc length of each segment's curve on its body); `pair` gives the
    bodies (default: curves in plane coordinates). Falls back to equal shares of `t`
    when the lengths do not add up (a plan that failed part-way)."""
    traj, segments = _split(plan)
    if not segments:
        return [("", 0.0, 1.0)]
    ts = np.asarray(traj.ts, dtype=float)
    s = np.asarray(traj.length, dtype=float)
    ok = np.isfinite(s)
    lengths = []
    charts0 = None if not hasattr(plan, "p0") else np.asarray(plan.p0.charts)
    for seg in segments:
        pts = _curve_samples(seg.curve)
        surface = None
        chart = 0
        if pair is not None:
            body = 0 if seg.on == "obj1" else 1
            surface = (pair.obj1, pair.obj2)[body]
            chart = int(charts0[body]) if charts0 is not None else 0
        try:
            lengths.append(_surface_length(surface, chart, pts))
        except Exception:  # a curve that leaves its chart: use chart length
            lengths.append(_surface_length(None, 0, pts))
    bounds = np.concatenate([[0.0], np.cumsum(lengths)])
    total = s[ok][-1] if np.any(ok) else np.nan
    consistent = (
        np.isfinite(total) and total > 0 and abs(bounds[-1] - total) <= 1e-2 * total
    )
    tb = None
    if consistent and all(hasattr(seg.curve, "vertices") for seg in segments):
        # Planners join polyline segments into one polyline with a uniform knot per
        # vertex; use those times when the rolled lengths agree (this keeps
        # zero-length segments, e.g. an unused Lemma 4.1 square, in place).
        pieces = [np.asarray(seg.curve.vertices).shape[0] - 1 for seg in segments]
        cand = np.concatenate([[0.0], np.cumsum(pieces)]) / max(1, sum(pieces))
        at = np.interp(cand, ts[ok], s[ok])
        if np.all(np.abs(at - bounds) <= 1e-2 * total + 1e-9):
            tb = cand
    if tb is None and consistent:
        tb = np.interp(bounds, s[ok], ts[ok])
        tb[0], tb[-1] = 0.0, 1.0
    if tb is None:
        tb = np.linspace(0.0, 1.0, len(segments) + 1)
    return [
        (seg.role, float(tb[i]), float(tb[i + 1])) for i, seg in enumerate(segments)
    ]


def _role_masks(plan, pair, ts: np.ndarray):
    """Yield `(role, index array)` covering the trajectory samples by segment (each
    slice includes its end sample so that consecutive pieces join)."""
    out = []
    n = len(ts)
    for role, a, b in segment_ranges(plan, pair):
        i0 = int(np.searchsorted(ts, a, side="left"))
        i1 = int(np.searchsorted(ts, b, side="right"))
        i0 = max(0, i0 - 1) if i0 > 0 else 0
        idx = np.arange(i0, min(n, i1 + 1))
        if idx.size >= 1:
            out.append((role, idx))
    return out


def _legend_unique(ax, **kwargs) -> None:
    handles, labels = ax.get_legend_handles_labels()
    seen = {}
    for h, lab in zip(handles, labels, strict=True):
        if lab and not lab.startswith("_") and lab not in seen:
            seen[lab] = h
    if seen:
        ax.legend(list(seen.values()), list(seen.keys()), **kwargs)


def _title(plan) -> str:
    if not hasattr(plan, "status"):
        return ""
    try:
        return (
            f"{plan.status}: error {float(plan.error):.1e}, "
            f"length {float(plan.length):.3f}"
        )
    except (TypeError, ValueError):
        return str(plan.status)


# ------------------------------------------------------------- plane trace


def plane_trace(plan, pair=None, *, ax=None, path=None, vertices: bool = True):
    """The path of the contact point on obj2 (in obj2's chart coordinates: the plane
    itself for `jr.Plane`), each segment coloured by its role, with the start and
    the target marked.

    **Arguments:** `plan`: a `jr.Plan` (or a `jr.Trajectory`, drawn in one colour);
    `pair`: its `jr.ContactPair` (needed only to place segments on curved bodies);
    `ax`: an existing 2-d axes; `path`: save the figure there; `vertices`: mark the
    corners of polyline segments.

    **Returns:** the matplotlib `Figure`.
    """
    plt = _pyplot()
    traj, segments = _split(plan)
    if ax is None:
        fig, ax = plt.subplots(figsize=(5.5, 5))
    else:
        fig = ax.figure
    ok = _finite_rows(traj)
    states = np.asarray(traj.states, dtype=float)
    ts = np.asarray(traj.ts, dtype=float)
    drawn_any = False
    for seg in segments:
        if seg.on != "obj2":
            continue
        pts = _curve_samples(seg.curve)
        if np.allclose(pts, pts[:1]):
            continue  # a null polygon (an unused step)
        color = role_color(seg.role)
        ax.plot(pts[:, 0], pts[:, 1], "-", color=color, lw=1.8, label=seg.role)
        if vertices and hasattr(seg.curve, "vertices"):
            ax.plot(pts[:, 0], pts[:, 1], "o", color=color, ms=2.5, label="_")
        drawn_any = True
    if not drawn_any or any(seg.on != "obj2" for seg in segments):
        # Curves given on obj1 (or a bare trajectory): the trajectory's u2.
        for role, idx in _role_masks(plan, pair, ts):
            idx = idx[ok[idx]]
            if role and any(s.on == "obj2" and s.role == role for s in segments):
                continue
            ax.plot(
                states[idx, 2],
                states[idx, 3],
                "-",
                color=role_color(role) if role else "k",
                lw=1.8,
                label=role or "trajectory",
            )
    if np.any(ok):
        first = states[np.argmax(ok), 2:4]
        ax.plot(*first, "o", color="k", ms=7, label="start", zorder=5)
        final = np.asarray(getattr(traj, "final_state", states[ok][-1]), dtype=float)
        if np.all(np.isfinite(final)):
            ax.plot(*final[2:4], "s", mfc="none", mec="k", ms=9, label="end", zorder=5)
    pf = getattr(plan, "pf", None)
    if pf is not None:
        ax.plot(
            *np.asarray(pf.coords, dtype=float)[2:4],
            "x",
            color="crimson",
            ms=10,
            mew=2,
            label="target",
            zorder=6,
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("u2")
    ax.set_ylabel("v2")
    ax.set_title(
        "trace on obj2" + (f"\n{_title(plan)}" if _title(plan) else ""), fontsize=10
    )
    ax.grid(True, alpha=0.3)
    _legend_unique(ax, fontsize=8, loc="best")
    _save(fig, path)
    return fig


# -------------------------------------------------------- surfaces in 3-d


def _body(pair, body: str):
    if body not in ("obj1", "obj2"):
        raise ValueError(f'body must be "obj1" or "obj2", got {body!r}.')
    return pair.obj1 if body == "obj1" else pair.obj2


def _contact_points(surface, qs: np.ndarray, charts: np.ndarray) -> np.ndarray:
    """Points `f_chart(q)` in R^3 for rows of `qs` (N, 2) in `charts` (N,)."""
    return _embed_points(surface, qs, charts)


def _mesh(surface, n: int = 41, box=None):
    """`(X, Y, Z)` of chart 0 on a grid inside its domain (clipped to `box` =
    ((ulo, vlo), (uhi, vhi)) where the domain is unbounded)."""
    (ulo, vlo), (uhi, vhi) = surface.domain(0)
    if box is not None:
        (bul, bvl), (buh, bvh) = box
        ulo, vlo = max(ulo, bul), max(vlo, bvl)
        uhi, vhi = min(uhi, buh), min(vhi, bvh)
    ulo, vlo = max(ulo, -10.0), max(vlo, -10.0)
    uhi, vhi = min(uhi, 10.0), min(vhi, 10.0)
    eps_u, eps_v = 1e-3 * (uhi - ulo), 1e-3 * (vhi - vlo)
    us = np.linspace(ulo + eps_u, uhi - eps_u, n)
    vs = np.linspace(vlo + eps_v, vhi - eps_v, n)
    U, V = np.meshgrid(us, vs, indexing="ij")
    q = np.stack([U.ravel(), V.ravel()], -1)
    xyz = _embed_points(surface, q, 0).reshape(n, n, 3)
    return xyz[..., 0], xyz[..., 1], xyz[..., 2]


def _is_flat(surface) -> bool:
    # the capability (`AbstractSurface.flat`), not the class: a user's flat
    # surface is drawn as the plane too
    return bool(surface.flat)


def _set_equal_3d(ax, pts: np.ndarray) -> None:
    lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) or 1.0
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    try:
        ax.set_box_aspect((1, 1, 1))
    except AttributeError:
        pass


def contact_curve(pair, plan, body: str = "obj1", *, ax=None, path=None):
    """The contact curve drawn on one body's surface in 3-d (its own frame), each
    segment coloured by its role.

    **Arguments:** `pair`: the `jr.ContactPair`; `plan`: a `jr.Plan` or
    `jr.Trajectory`; `body`: "obj1" (default) or "obj2"; `ax`: an existing 3-d axes;
    `path`: save the figure there.

    **Returns:** the matplotlib `Figure`.
    """
    plt = _pyplot()
    traj, _ = _split(plan)
    surface = _body(pair, body)
    if ax is None:
        fig = plt.figure(figsize=(5.5, 5))
        ax = fig.add_subplot(projection="3d", computed_zorder=False)
    else:
        fig = ax.figure
        try:
            ax.computed_zorder = False
        except AttributeError:
            pass
    ok = _finite_rows(traj)
    states = np.asarray(traj.states, dtype=float)
    charts = np.asarray(traj.charts)
    ts = np.asarray(traj.ts, dtype=float)
    k = 0 if body == "obj1" else 1
    qs = states[:, 2 * k : 2 * k + 2]
    pts = np.full((len(ts), 3), np.nan)
    if np.any(ok):
        pts[ok] = _contact_points(surface, qs[ok], charts[ok, k])
    box = None
    if np.any(ok):
        qlo, qhi = qs[ok].min(0) - 1.0, qs[ok].max(0) + 1.0
        box = ((qlo[0], qlo[1]), (qhi[0], qhi[1]))
    X, Y, Z = _mesh(surface, box=box)
    ax.plot_surface(
        X,
        Y,
        Z,
        color="#b0c4de",
        alpha=0.25,
        linewidth=0,
        zorder=1,
        rstride=1,
        cstride=1,
        antialiased=False,
    )
    ax.plot_wireframe(
        X,
        Y,
        Z,
        color="#8899aa",
        alpha=0.25,
        linewidth=0.4,
        rstride=4,
        cstride=4,
        zorder=1,
    )
    for role, idx in _role_masks(plan, pair, ts):
        idx = idx[ok[idx]]
        if idx.size < 1:
            continue
        p = pts[idx]
        ax.plot(
            p[:, 0],
            p[:, 1],
            p[:, 2],
            "-",
            color=role_color(role) if role else "k",
            lw=2.0,
            label=role or "contact curve",
            zorder=3,
        )
    if np.any(ok):
        start = pts[np.argmax(ok)]
        ax.scatter(*start, color="k", s=25, label="start", zorder=4)
    all_pts = (
        np.concatenate([np.stack([X.ravel(), Y.ravel(), Z.ravel()], -1), pts[ok]])
        if np.any(ok)
        else np.stack([X.ravel(), Y.ravel(), Z.ravel()], -1)
    )
    _set_equal_3d(ax, all_pts)
    from matplotlib.ticker import MaxNLocator

    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):  # fewer ticks: no overlapping labels
        axis.set_major_locator(MaxNLocator(5))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    name = type(surface).__name__
    ax.set_title(f"contact curve on {body} ({name})", fontsize=10)
    _legend_unique(ax, fontsize=8, loc="upper left")
    _save(fig, path)
    return fig


# ------------------------------------------------------------- time series


def time_series(plan, pair=None, *, axes=None, path=None):
    """The contact angle psi and the rolling inputs `(omega_x, omega_y)` against the
    curve parameter `t`, segments shaded by role; dotted lines where a contact point
    changes chart (psi is re-expressed there, so it may jump).

    **Arguments:** `plan`: a `jr.Plan` or `jr.Trajectory`; `pair`: its pair (to place
    segments on curved bodies); `axes`: two existing axes; `path`: save there.

    **Returns:** the matplotlib `Figure`.
    """
    plt = _pyplot()
    traj, segments = _split(plan)
    own = axes is None
    if own:
        fig, axes = plt.subplots(2, 1, figsize=(6.5, 4.5), sharex=True)
    else:
        fig = axes[0].figure
    ax_psi, ax_in = axes
    ts = np.asarray(traj.ts, dtype=float)
    states = np.asarray(traj.states, dtype=float)
    omega = np.asarray(traj.omega, dtype=float)
    charts = np.asarray(traj.charts)
    ok = _finite_rows(traj)
    psi = np.where(ok, states[:, -1], np.nan)
    ax_psi.plot(ts, psi, "k-", lw=1.2)
    ax_psi.set_ylabel("ψ (rad)")
    ax_in.plot(ts, np.where(ok, omega[:, 0], np.nan), "-", lw=1.2, label="ω_x")
    ax_in.plot(ts, np.where(ok, omega[:, 1], np.nan), "-", lw=1.2, label="ω_y")
    ax_in.set_ylabel("inputs (per unit t)")
    ax_in.set_xlabel("t (curve parameter)")
    if segments:
        for role, a, b in segment_ranges(plan, pair):
            for ax in axes:
                ax.axvspan(a, b, color=role_color(role), alpha=0.12, lw=0, label=role)
    switches = np.nonzero(np.any(np.diff(charts, axis=0) != 0, axis=1))[0]
    for i in switches:
        for ax in axes:
            ax.axvline(0.5 * (ts[i] + ts[i + 1]), color="k", ls=":", lw=0.8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    _legend_unique(ax_in, fontsize=8, loc="best", ncol=3)
    ax_psi.set_title("contact angle and rolling inputs", fontsize=10)
    if own:  # a figure of the caller's is laid out by the caller (plan_figure)
        fig.tight_layout()
    _save(fig, path)
    return fig


# ------------------------------------------------------------ all in one


def plan_figure(pair, plan, *, path=None, title: str | None = None):
    """One figure with the plane trace, the contact curve on obj1 in 3-d (and on obj2
    when it is curved), and psi and the inputs over time. What `jaxroll demo` and
    `jaxroll plan` save.

    **Returns:** the matplotlib `Figure`.
    """
    plt = _pyplot()
    curved2 = not _is_flat(pair.obj2)
    ncols = 3 if curved2 else 2
    width, height = 5.2 * ncols, 8.5
    fig = plt.figure(figsize=(width, height))
    # Margins fixed in inches (room for the two-line trace title, a suptitle, the
    # axis labels and the 3-d tick labels) instead of `tight_layout` and a cropped
    # save, which each draw the whole figure once more: about 0.2 s of a warm
    # `jaxroll demo`'s 3 s.
    top = (1.0 if title else 0.6) / height
    grid = fig.add_gridspec(
        3,
        ncols,
        height_ratios=[3.2, 1, 1],
        left=0.8 / width,
        right=1.0 - 0.35 / width,
        bottom=0.55 / height,
        top=1.0 - top,
        hspace=0.5,
        wspace=0.25 * 2 / ncols,
    )
    plane_trace(plan, pair, ax=fig.add_subplot(grid[0, 0]))
    contact_curve(pair, plan, "obj1", ax=fig.add_subplot(grid[0, 1], projection="3d"))
    if curved2:
        contact_curve(
            pair, plan, "obj2", ax=fig.add_subplot(grid[0, 2], projection="3d")
        )
    ax_psi = fig.add_subplot(grid[1, :])
    ax_in = fig.add_subplot(grid[2, :], sharex=ax_psi)
    time_series(plan, pair, axes=(ax_psi, ax_in))
    if title:
        fig.suptitle(title)
    _save(fig, path, tight=False)
    return fig


# --------------------------------------------------------------- animation


def _pose_parts(poses: np.ndarray):
    return poses[..., :3, :3], poses[..., :3, 3]


def animate(pair, plan, path=None, *, frames: int = 30, fps: int = 10, mesh: int = 17):
    """An animation of obj1 rolling on obj2: the body (its surface, checkered so that
    rotation shows, with the contact curve drawn on it) moved by the relative pose at
    `frames` times, over obj2 with the trace so far.

    **Arguments:** `pair`, `plan` (a `jr.Plan` or `jr.Trajectory`); `path`: a `.gif`
    (matplotlib's Pillow writer; other extensions use matplotlib's defaults);
    `frames`, `fps`; `mesh`: grid size of the body's surface.

    **Returns:** the matplotlib `Figure` (its `FuncAnimation` is kept on
    `fig.animation`).
    """
    plt = _pyplot()
    from matplotlib import animation as mpl_animation

    traj, _ = _split(plan)
    ok = _finite_rows(traj)
    if not np.any(ok):
        raise ValueError("animate: the trajectory has no finite samples to draw.")
    ts = np.asarray(traj.ts, dtype=float)
    states = np.asarray(traj.states, dtype=float)
    charts = np.asarray(traj.charts)
    poses = np.asarray(traj.poses, dtype=float)
    idx_ok = np.nonzero(ok)[0]
    pick = idx_ok[
        np.unique(np.linspace(0, len(idx_ok) - 1, max(2, frames)).astype(int))
    ]

    obj1 = pair.obj1
    X, Y, Z = _mesh(obj1, n=mesh)
    body_pts = np.stack([X, Y, Z], -1)
    c1 = _contact_points(obj1, states[ok][:, 0:2], charts[ok, 0])
    pts2 = np.full((len(ts), 3), np.nan)
    pts2[ok] = _contact_points(pair.obj2, states[ok][:, 2:4], charts[ok, 1])
    masks = _role_masks(plan, pair, ts)
    checker = (np.add.outer(np.arange(mesh - 1), np.arange(mesh - 1)) % 2).astype(bool)
    face = np.where(
        checker[..., None],
        np.array([0.35, 0.55, 0.85, 0.9]),
        np.array([0.95, 0.95, 0.95, 0.9]),
    )

    R, o = _pose_parts(poses)
    world_bodies = (
        np.einsum("kij,abj->kabi", R[pick], body_pts) + o[pick][:, None, None]
    )
    span_pts = np.concatenate([world_bodies.reshape(-1, 3), pts2[ok]])
    lo, hi = span_pts.min(0), span_pts.max(0)

    fig = plt.figure(figsize=(5.5, 5))
    ax = fig.add_subplot(projection="3d", computed_zorder=False)

    if _is_flat(pair.obj2):
        gx = np.linspace(lo[0] - 0.5, hi[0] + 0.5, 2)
        gy = np.linspace(lo[1] - 0.5, hi[1] + 0.5, 2)
        GX, GY = np.meshgrid(gx, gy)
        ground = (GX, GY, np.zeros_like(GX))
    else:
        qlo = states[ok][:, 2:4].min(0) - 1.0
        qhi = states[ok][:, 2:4].max(0) + 1.0
        ground = _mesh(pair.obj2, n=25, box=((qlo[0], qlo[1]), (qhi[0], qhi[1])))

    def draw(frame_no):
        ax.cla()
        k = pick[frame_no]
        ax.plot_surface(*ground, color="#dddddd", alpha=0.5, linewidth=0, zorder=0)
        done = np.arange(len(ts)) <= k
        for role, idx in masks:
            idx = idx[ok[idx] & done[idx]]
            if idx.size:
                p = pts2[idx]
                ax.plot(
                    p[:, 0],
                    p[:, 1],
                    p[:, 2],
                    "-",
                    color=role_color(role) if role else "k",
                    lw=2,
                    zorder=2,
                )
        W = world_bodies[frame_no]
        ax.plot_surface(
            W[..., 0],
            W[..., 1],
            W[..., 2],
            facecolors=face,
            linewidth=0,
            antialiased=False,
            shade=False,
            zorder=3,
        )
        # the contact curve on the body so far, carried along with it
        sel = np.nonzero(done[ok])[0]
        if sel.size:
            cw = c1[sel] @ R[k].T + o[k]
            ax.plot(
                cw[:, 0], cw[:, 1], cw[:, 2], "-", color="crimson", lw=1.5, zorder=4
            )
        _set_equal_3d(ax, span_pts)
        ax.set_axis_off()
        ax.set_title(f"t = {ts[k]:.2f}", fontsize=10)
        return []

    draw(0)
    anim = mpl_animation.FuncAnimation(
        fig, draw, frames=len(pick), interval=1000 / fps, blit=False
    )
    fig.animation = anim
    if path is not None:
        path = os.fspath(path)
        if path.lower().endswith(".gif"):
            try:
                writer = mpl_animation.PillowWriter(fps=fps)
            except Exception as e:  # noqa: BLE001
                raise ImportError(f"animate: GIFs need pillow ({e}).") from None
            anim.save(path, writer=writer)
        else:
            anim.save(path, fps=fps)
    return fig


# ---------------------------------------------------------------- rank map


def rank_map(
    params: ArrayLikeOrSequence,
    sigma_min: ArrayLikeOrSequence,
    *,
    ranks: Sequence[int] | None = None,
    dim: int | None = None,
    xlabel: str = "ρ",
    marks: Sequence[float] = (),
    ax=None,
    path=None,
):
    """Smallest singular value of the (scaled) bracket frame against a parameter of
    a family of pairs (e.g. the radius ρ of obj2 for a unit ball on a ball): where it
    dips to round-off the distribution loses rank (Algorithm 3.1; docs/math.md section 4).

    **Arguments:** `params` (P,), `sigma_min` (P,) (e.g. the last of
    `jr.growth_vector(...).singular_values[-1]`, vmapped over the family); `ranks`
    (P,): drawn on a second axis when given; `dim`: dim P, a dashed line on it;
    `marks`: parameter values to mark (e.g. the paper's ρ = 1); `ax`; `path`.

    **Returns:** the matplotlib `Figure`.
    """
    plt = _pyplot()
    x = np.asarray(params, dtype=float)
    y = np.abs(np.asarray(sigma_min, dtype=float))
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(
            f"rank_map: params and sigma_min must be 1-d of the same length, got "
            f"{x.shape} and {y.shape}."
        )
    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 4))
    else:
        fig = ax.figure
    floor = np.finfo(float).tiny
    ax.semilogy(
        x,
        np.maximum(y, floor),
        "o-",
        ms=3,
        lw=1.2,
        color="#1f77b4",
        label="smallest singular value",
    )
    ax.set_xlabel(xlabel)
    ax.set_ylabel("σ_min (scaled bracket frame)")
    for m in marks:
        ax.axvline(m, color="crimson", ls="--", lw=1, label=f"{xlabel} = {m:g}")
    ax.grid(True, which="both", alpha=0.3)
    if ranks is not None:
        r = np.asarray(ranks)
        ax2 = ax.twinx()
        ax2.step(x, r, where="mid", color="#2ca02c", lw=1.2, label="rank")
        ax2.set_ylabel("rank", color="#2ca02c")
        top = int(max(np.max(r), dim or 0))
        ax2.set_ylim(-0.2, top + 0.5)
        if dim is not None:
            ax2.axhline(dim, color="#2ca02c", ls=":", lw=1)
    _legend_unique(ax, fontsize=8, loc="lower right")
    ax.set_title("rank map", fontsize=10)
    fig.tight_layout()
    _save(fig, path)
    return fig
