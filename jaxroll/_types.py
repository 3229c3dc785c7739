"""The result types: `Trajectory` (a lift or commanded roll), `Segment` and `Plan`
(a planned path), and the plan file format (`save_plan`/`load_plan`).

Plan files are portable JSON or NPZ. Both hold the same record: format version,
status, message, error, rolled length, p0 and pf (coords and charts), the trajectory
(`ts`, `states`, `charts`, `poses`, `omega`, `length`) and the segments (role, body,
curve type and its arrays). Loading gives back a `jr.Plan` whose trajectory is a
`jr.Trajectory` and whose segments hold `jr.curves.Polyline`s (other curve types are
stored as their sampled points and come back as polylines through those samples).
"""

import json
import os
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ._contact import Config
from ._curves import Polyline
from ._misc import safe_norm
from ._results import RESULTS, result_from_name, result_message, result_name


class Trajectory(eqx.Module):
    """The lift of a contact curve (`jr.lift`). Shapes for one lift (`N` save times;
    `jax.vmap` adds leading batch axes):

    - `ts` (N,): save times in `[0, 1]` (the curve's parameter).
    - `states` (N, 5): configurations `(u1, v1, u2, v2, psi)`, each contact point in
      the chart given by `charts`.
    - `charts` (N, 2) int32: `(chart1, chart2)` at each save time.
    - `poses` (N, 4, 4): relative pose of obj1 in obj2's frame (`pair.pose`).
    - `omega` (N, 2): rolling inputs `(w_x, w_y)`, obj1's angular velocity relative to
      obj2 in obj1's contact frame, per unit of `t` (docs/math.md section 5; the right-hand
      value at a corner).
    - `length` (N,): length rolled so far (arc length of the contact curve, the same
      on both bodies).
    - `final_state` (5,), `final_charts` (2,): the configuration at `t = 1`.
    - `result`: a `jr.RESULTS` code. Rows after a failure are `inf` (as in diffrax);
      all outputs are NaN for non-finite inputs. Per element of a batch:
      `traj.result == jr.RESULTS.successful` (a boolean array, also under `jit`),
      `jr.result_name(traj.result)`, `jr.result_message(traj.result)`.
    - `num_steps`: solver steps taken (accepted and rejected).
    """

    ts: Array
    states: Array
    charts: Array
    poses: Array
    omega: Array
    length: Array
    final_state: Float[Array, "5"]
    final_charts: Int[Array, "2"]
    final_length: Array
    result: RESULTS
    num_steps: Array

    @property
    def final(self) -> Config:
        """The configuration at the end of the curve (`t = 1`), a `jr.Config`."""
        return Config(self.final_state, self.final_charts)

    @property
    def rolled_length(self) -> Array:
        """Total rolled length (`length` at `t = 1`)."""
        return self.final_length

    def config(self, i) -> Config:
        """The `i`-th saved configuration as a `jr.Config`."""
        return Config(self.states[i], self.charts[i])


ROLES = ("step 1", "bracket", "holonomy", "shooting", "design", "shortened")


def length_time_axis(seg_lengths: Array, n_save: int):
    """The time axis of a plan: time proportional to the rolled length.

    A plan's path is a polyline of `K = len(seg_lengths)` segments; the lift
    traverses segment `k` for curve time `s` in `[k/K, (k+1)/K]`. The plan's time
    `t` instead gives each segment the share of `[0, 1]` of its rolled length
    `seg_lengths[k]`, so no interval of positive length has no motion (a null
    polygon takes no time) and, on a plane, the speed `|dx/dt|` is the total length
    on every moving segment.

    **Arguments:** `seg_lengths` (K,) rolled length of each segment (>= 0);
    `n_save` (static) number of plan samples, equally spaced in `t`.

    **Returns:** `(knots, s, rate)`: `knots` (K + 1,) the plan time of each vertex
    (the corners; 0 and 1 at the ends), `s` (n_save,) the lift's curve time of each
    sample (non-decreasing, on a segment of positive length), `rate` (n_save,) the
    factor `ds/dt` of that segment (multiply per-unit-`s` inputs by it). A path of
    zero length keeps the lift's own (uniform) axis."""
    seg = jnp.asarray(seg_lengths)
    n_seg = seg.shape[0]
    total = jnp.sum(seg)
    moving = total > 0
    share = jnp.where(moving, seg / jnp.where(moving, total, 1.0), 1.0 / n_seg)
    knots = jnp.concatenate([jnp.zeros((1,), seg.dtype), jnp.cumsum(share)])
    knots = knots.at[-1].set(1.0)
    t = jnp.linspace(0.0, 1.0, n_save, dtype=seg.dtype)
    k = jnp.searchsorted(knots, t, side="right") - 1
    # Never a segment of zero length: at t = 1 (and after trailing null segments)
    # the last moving one, at its end.
    last = jnp.max(jnp.where(share > 0, jnp.arange(n_seg), 0))
    k = jnp.clip(k, 0, last)
    width = share[k]
    safe = jnp.where(width > 0, width, 1.0)
    local = jnp.clip((t - knots[k]) / safe, 0.0, 1.0)
    s = (k + local) / n_seg
    rate = jnp.where(width > 0, 1.0 / (n_seg * safe), 1.0)
    return knots, s, rate


def segment_lengths(surface, vertices: Array, chart) -> Array:
    """Rolled length (K,) of each segment of the chart polyline `vertices` (K + 1, 2)
    on `surface` in `chart`: the chart length on a `flat` surface (an isometric
    chart), else the length in R^3 by 8-point Gauss-Legendre quadrature of
    `|d f(q(s)) / ds|` (exact to rounding for the plane, ~1e-12 relative for the
    segments of a plan on a smooth surface)."""
    v = jnp.asarray(vertices)
    d = jnp.diff(v, axis=0)
    if getattr(surface, "flat", False):
        return safe_norm(d)
    x, w = np.polynomial.legendre.leggauss(8)
    x, w = jnp.asarray((x + 1) / 2, v.dtype), jnp.asarray(w / 2, v.dtype)

    def one(a, da):
        def speed(t):
            _, dx = jax.jvp(lambda q: surface.embed(q, chart), (a + t * da,), (da,))
            return safe_norm(dx)

        return jnp.sum(w * jax.vmap(speed)(x))

    return jax.vmap(one)(v[:-1], d)


def timed_by_length(traj: Trajectory, s: Array, rate: Array) -> Trajectory:
    """`traj`, lifted at the curve times `s` of `length_time_axis`, on the plan's
    time axis: `ts` equally spaced in `[0, 1]`, `omega` per unit of plan time."""
    n = s.shape[0]
    ts = jnp.linspace(0.0, 1.0, n, dtype=traj.states.dtype)
    omega = traj.omega * rate[:, None].astype(traj.omega.dtype)
    return eqx.tree_at(lambda x: (x.ts, x.omega), traj, (ts, omega))


class Segment(eqx.Module):
    """One piece of a plan: a curve on the surface of `on` ("obj1" or "obj2"), in the
    chart coordinates the plan started it in, labelled with its `role`:
    "step 1" (Algorithm 4.1, Step 1), "bracket" (Step 2's Lie-bracket loops),
    "holonomy" (Step 3's loop), "shooting" (the general planner's curve)."""

    role: str = eqx.field(static=True)
    curve: Any
    on: str = eqx.field(static=True, default="obj2")


class Plan(eqx.Module):
    """A rolling path from `p0` to `pf` (the result of `jr.plan`).

    - `result`: a `jr.RESULTS` code; `status` reads it as "converged",
      "unreachable", "region_unreachable" (the contact point cannot stay in the
      `region1=`/`region2=` of `jr.plan`) or "failed", `message` says why (for a batch from `jr.plan_many`:
      NumPy arrays of `str`, one per plan).
    - `error`: `config_error(pair, trajectory end, pf)` (chart-aware, psi mod 2 pi).
    - `trajectory`: the `jr.Trajectory` of the whole path, densely sampled.
    - `segments`: the curves used, in order, each a `Segment` with its role.
    - `length`: total rolled length (arc length of the contact curve on obj2).
    - `inputs`: the rolling inputs `(omega_x, omega_y)` along the trajectory.
    - `knots`: plan times of the path's vertices (V,), None for a plan without
      a path. A plan is timed by its rolled length: `trajectory.ts` is equally
      spaced and each segment of the path takes the share of `[0, 1]` of its
      rolled length (`length_time_axis`), so a segment of zero length takes no
      time and `trajectory.omega` is per unit of that time.
    """

    result: RESULTS
    error: Array
    trajectory: Any
    segments: tuple[Segment, ...]
    length: Array
    p0: Any
    pf: Any
    detail: str = eqx.field(static=True, default="")
    knots: Any = None

    @property
    def status(self) -> str | np.ndarray:
        """ "converged", "unreachable", "region_unreachable" or "failed"; an array
        of them for a batch."""
        name = np.asarray(result_name(self.result))
        out = np.where(
            name == "successful",
            "converged",
            np.where(
                np.isin(name, ("unreachable", "region_unreachable")), name, "failed"
            ),
        )
        return str(out) if out.ndim == 0 else out

    @property
    def message(self) -> str | np.ndarray:
        """ "converged" or the code's message, then `detail`; per plan for a batch."""
        message = np.asarray(result_message(self.result))
        base = np.where(message == "", "converged", message)
        out = np.vectorize(lambda b: f"{b} {self.detail}".strip(), otypes=[str])(base)
        return str(out) if out.ndim == 0 else out

    @property
    def inputs(self) -> Array:
        return self.trajectory.omega

    @property
    def corner_ts(self):
        """Plan times of the corners of the plan's path (the knots of its polyline,
        at times proportional to the rolled length, `length_time_axis`), for
        `jr.pose_check(pair, plan.trajectory, plan.corner_ts)`."""
        if self.knots is not None:
            return np.asarray(self.knots)[..., 1:-1]
        n = sum(s.curve.vertices.shape[-2] for s in self.segments)
        n -= max(len(self.segments) - 1, 0)
        return np.linspace(0.0, 1.0, max(n, 2))[1:-1]

    def save(self, path) -> None:
        """Write the plan to `path` (JSON if it ends in `.json`, else NPZ); read it
        back with `jr.load_plan`."""
        save_plan(self, path)

    def summary(self) -> dict:
        """Status, message, error, length and segment roles as a plain dict."""
        return {
            "status": self.status,
            "message": self.message,
            "error": float(self.error),
            "length": float(self.length),
            "segments": [s.role for s in self.segments],
            "num_samples": int(self.trajectory.ts.shape[0]),
        }

    def __repr__(self) -> str:
        try:
            return (
                f"Plan(status={self.status!r}, error={float(self.error):.3e}, "
                f"length={float(self.length):.4f}, "
                f"segments={[s.role for s in self.segments]})"
            )
        except Exception:  # traced or batched
            return "Plan(<batched>)"


# ------------------------------------------------------------------ plan files

FORMAT = "jaxroll-plan/1"


def _segment_record(seg: Segment) -> dict:
    curve = seg.curve
    if hasattr(curve, "vertices"):
        pts = np.asarray(curve.vertices)
        kind = "polyline"
    else:
        ts = np.linspace(0.0, 1.0, 101)
        pts = np.stack([np.asarray(curve(t)) for t in ts])
        kind = "samples"
    return {"role": seg.role, "on": seg.on, "type": kind, "points": pts.tolist()}


def plan_record(plan: Plan) -> dict:
    """The plan as a JSON-ready dict (see the module docstring)."""
    tr = plan.trajectory
    return {
        "format": FORMAT,
        "status": plan.status,
        "message": plan.message,
        "result": result_name(plan.result),
        "error": float(plan.error),
        "length": float(plan.length),
        "p0": {
            "coords": np.asarray(plan.p0.coords).tolist(),
            "charts": np.asarray(plan.p0.charts).tolist(),
        },
        "pf": {
            "coords": np.asarray(plan.pf.coords).tolist(),
            "charts": np.asarray(plan.pf.charts).tolist(),
        },
        "trajectory": {
            "ts": np.asarray(tr.ts).tolist(),
            "states": np.asarray(tr.states).tolist(),
            "charts": np.asarray(tr.charts).tolist(),
            "poses": np.asarray(tr.poses).tolist(),
            "omega": np.asarray(tr.omega).tolist(),
            "length": np.asarray(tr.length).tolist(),
            "num_steps": int(np.asarray(tr.num_steps)),
        },
        "segments": [_segment_record(s) for s in plan.segments],
        "knots": None if plan.knots is None else np.asarray(plan.knots).tolist(),
    }


def save_plan(plan: Plan, path: str | os.PathLike) -> None:
    """Write `plan` to `path`: JSON if it ends in `.json`, else NPZ."""
    path = os.fspath(path)
    rec = plan_record(plan)
    if path.endswith(".json"):
        with open(path, "w") as f:
            json.dump(rec, f)
        return
    arrays = {}
    for k, v in rec["trajectory"].items():
        arrays[f"trajectory/{k}"] = np.asarray(v)
    for i, s in enumerate(rec["segments"]):
        arrays[f"segment{i}/points"] = np.asarray(s["points"])
    if rec["knots"] is not None:
        arrays["knots"] = np.asarray(rec["knots"])
    meta = {k: v for k, v in rec.items() if k not in ("trajectory", "knots")}
    meta["segments"] = [
        {k: v for k, v in s.items() if k != "points"} for s in rec["segments"]
    ]
    arrays["meta"] = np.asarray(json.dumps(meta))
    np.savez(path, **arrays)


def _from_record(rec: dict) -> Plan:
    if rec.get("format") != FORMAT:
        raise ValueError(
            f"load_plan: not a jaxroll plan file (format {rec.get('format')!r}, "
            f"expected {FORMAT!r})."
        )
    try:
        result = result_from_name(rec["result"])
    except ValueError as e:
        raise ValueError(f"load_plan: {e}") from None
    t = rec["trajectory"]
    states = jnp.asarray(t["states"])
    charts = jnp.asarray(t["charts"], jnp.int32)
    length = jnp.asarray(t["length"])
    traj = Trajectory(
        ts=jnp.asarray(t["ts"]),
        states=states,
        charts=charts,
        poses=jnp.asarray(t["poses"]),
        omega=jnp.asarray(t["omega"]),
        length=length,
        final_state=states[-1],
        final_charts=charts[-1],
        final_length=length[-1],
        result=result,
        num_steps=jnp.asarray(t.get("num_steps", 0)),
    )
    segments = tuple(
        Segment(s["role"], Polyline(jnp.asarray(s["points"])), s["on"])
        for s in rec["segments"]
    )
    return Plan(
        result=result,
        error=jnp.asarray(rec["error"]),
        trajectory=traj,
        segments=segments,
        length=jnp.asarray(rec["length"]),
        p0=Config(rec["p0"]["coords"], rec["p0"]["charts"]),
        pf=Config(rec["pf"]["coords"], rec["pf"]["charts"]),
        knots=None if rec.get("knots") is None else jnp.asarray(rec["knots"]),
    )


def load_plan(path: str | os.PathLike) -> Plan:
    """Read a plan written by `Plan.save`/`jr.save_plan` (JSON or NPZ)."""
    path = os.fspath(path)
    try:
        if path.endswith(".json"):
            with open(path) as f:
                rec = json.load(f)
        else:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                traj = {
                    k.split("/", 1)[1]: z[k].tolist()
                    for k in z.files
                    if k.startswith("trajectory/")
                }
                for i, s in enumerate(meta["segments"]):
                    s["points"] = z[f"segment{i}/points"].tolist()
                meta["trajectory"] = traj
                if "knots" in z.files:
                    meta["knots"] = z["knots"].tolist()
                rec = meta
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
        raise ValueError(f"load_plan: cannot read {path!r}: {e}") from None
    return _from_record(rec)
