"""Saving and loading plans: a portable JSON or NPZ file.

Both hold the same record: format version, status, message, error, rolled length,
p0 and pf (coords and charts), the trajectory (`ts`, `states`, `charts`, `poses`,
`omega`, `length`) and the segments (role, body, curve type and its arrays). Loading
gives back a `jr.Plan` whose trajectory is a `jr.Trajectory` and whose segments hold
`jr.curves.Polyline`s (other curve types are stored as their sampled points and
come back as polylines through those samples).
"""

import json
import os

import jax.numpy as jnp
import numpy as np

from .._contact import Config
from .._results import RESULTS
from ._types import Plan, Segment

FORMAT = "jaxroll-plan/1"
_RESULT_NAMES = [
    "successful",
    "max_steps",
    "chart_singular",
    "outside_domain",
    "relative_curvature_singular",
    "nonfinite_input",
    "no_convergence",
    "unreachable",
]


def _result_name(result) -> str:
    for name in _RESULT_NAMES:
        if bool(result == getattr(RESULTS, name)):
            return name
    # codes from diffrax/optimistix that a lift may pass through
    return "no_convergence"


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
        "result": _result_name(plan.result),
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
    meta = {k: v for k, v in rec.items() if k != "trajectory"}
    meta["segments"] = [
        {k: v for k, v in s.items() if k != "points"} for s in rec["segments"]
    ]
    arrays["meta"] = np.asarray(json.dumps(meta))
    np.savez(path, **arrays)


def _from_record(rec: dict) -> Plan:
    from .._lift import Trajectory
    from ..curves import Polyline

    if rec.get("format") != FORMAT:
        raise ValueError(
            f"load_plan: not a jaxroll plan file (format {rec.get('format')!r}, "
            f"expected {FORMAT!r})."
        )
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
        result=getattr(RESULTS, rec["result"]),
        num_steps=jnp.asarray(t.get("num_steps", 0)),
    )
    segments = tuple(
        Segment(s["role"], Polyline(jnp.asarray(s["points"])), s["on"])
        for s in rec["segments"]
    )
    return Plan(
        result=getattr(RESULTS, rec["result"]),
        error=jnp.asarray(rec["error"]),
        trajectory=traj,
        segments=segments,
        length=jnp.asarray(rec["length"]),
        p0=Config(rec["p0"]["coords"], rec["p0"]["charts"]),
        pf=Config(rec["pf"]["coords"], rec["pf"]["charts"]),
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
                rec = meta
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
        raise ValueError(f"load_plan: cannot read {path!r}: {e}") from None
    return _from_record(rec)
