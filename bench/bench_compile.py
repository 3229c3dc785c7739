"""Benchmark: compile time (first call) of the lift, Lie-frame and plan programs, each
case in a fresh process, float64, CPU.

Cases:
- `lift`: `jr.lift` of a unit ball on the plane along a 3-segment polyline (first
  call: trace + compile + run; then the median of 5 warm calls).
- Every case reports wall time (`first_s`) and the process's CPU time (`cpu_s`, all
  threads), which is less sensitive to other load on a shared machine.
- `compose`: the public-API Lie frame of `bench/bench_lie.py` (`rolling_fields`
  columns composed with `jr.lie_bracket`, then the SVD; jit + vmap), unit ball on a
  ball of radius 2: lower + compile.
- `lie_frame`, `growth_vector`: the same pair through `jr.lie_frame` and
  `jr.growth_vector` (jit + vmap): lower + compile.
- `plan`: the first `jr.plan` of an ellipsoid (1, 0.8, 1.3) on the plane (compile of
  every program it builds, plus the planning itself).
- `gv_first`, `controllability`, `reach_unreachable`, `plan_ball_plane`,
  `plan_ball_ball`: the first call of `jr.growth_vector` (ball on the plane),
  `jr.controllability` (unit ball on a ball of radius 2), the equal-balls
  "unreachable" verdict of `jr.reachability`, and `jr.plan` for a ball on the plane
  and a unit ball on a ball of radius 2: whole first call, as a user sees it.

Every first-call case also reports where the time went, summed over the programs it
built (`jax.monitoring` duration events): `trace_s` (Python tracing to a jaxpr),
`lower_s` (jaxpr to MLIR) and `compile_s` (XLA), and `programs` (how many).

To compare two checkouts, run the same script with `PYTHONPATH` set to each,
alternating, e.g. `PYTHONPATH=/tmp/base python bench/bench_compile.py --rounds 3`.
`--rounds` repeats every case (fresh processes) and reports medians; the JSON goes to
`--out` (default `bench/results/compile.json`).
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

CASES = (
    "lift",
    "compose",
    "lie_frame",
    "growth_vector",
    "plan",
    "gv_first",
    "controllability",
    "reach_unreachable",
    "plan_ball_plane",
    "plan_ball_ball",
)

_EVENTS = {
    "jaxpr_trace_duration": "trace_s",
    "jaxpr_to_mlir_module_duration": "lower_s",
    "backend_compile_duration": "compile_s",
}


def _case(name: str) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    spent = {"trace_s": 0.0, "lower_s": 0.0, "compile_s": 0.0, "programs": 0}

    def listener(event, duration, **kwargs):
        key = _EVENTS.get(event.rsplit("/", 1)[-1])
        if key:
            spent[key] += duration
            spent["programs"] += key == "compile_s"

    jax.monitoring.register_event_duration_secs_listener(listener)
    row = _run_case(name)
    row.update({k: round(v, 3) for k, v in spent.items()})
    return row


def _first_call(fn) -> dict:
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    first, cpu = time.perf_counter() - t, time.process_time() - c
    t = time.perf_counter()
    fn()
    return {"first_s": first, "cpu_s": cpu, "second_s": time.perf_counter() - t, **out}


def _run_case(name: str) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxroll as jr

    if name == "lift":
        pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
        curve = jr.curves.Polyline(
            jnp.array([[0.0, 0.0], [0.8, 0.1], [0.7, 0.9], [-0.2, 0.6]])
        )
        p0 = jnp.array([0.0, 0.0, 0.0, 0.0, 0.3])
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(jr.lift(pair, p0, curve).final_state)
        first, cpu = time.perf_counter() - t, time.process_time() - c
        warm = []
        for _ in range(5):
            t = time.perf_counter()
            jax.block_until_ready(jr.lift(pair, p0, curve).final_state)
            warm.append(time.perf_counter() - t)
        return {"first_s": first, "cpu_s": cpu, "warm_s": float(np.median(warm))}
    ball_ball = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))
    a = jnp.array([0.3, 0.2, 0.1, -0.2, 0.4])
    b = jnp.array([0.5, -0.3, 0.2, 0.4, 1.0])
    if name == "gv_first":
        pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
        return _first_call(lambda: {"growth": jr.growth_vector(pair, a + 0.1).growth})
    if name == "controllability":
        return _first_call(lambda: {"verdict": jr.controllability(ball_ball).verdict})
    if name == "reach_unreachable":
        equal = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(1.0))
        return _first_call(
            lambda: {"reachable": bool(jr.reachability(equal, a, b).reachable)}
        )
    if name in ("plan_ball_plane", "plan_ball_ball"):
        pair = (
            jr.ContactPair(jr.Sphere(1.0), jr.Plane())
            if name == "plan_ball_plane"
            else ball_ball
        )

        def go():
            res = jr.plan(pair, a, b)
            return {"status": str(res.status), "error": float(res.error)}

        return _first_call(go)
    if name == "plan":
        pair = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane())
        rng = np.random.default_rng(5)
        p0 = jnp.asarray(
            np.concatenate(
                [rng.uniform(-1, 1, 2) * [1.3, 3.0], rng.normal(0, 0.5, 2), [0.4]]
            )
        )
        pf = jnp.asarray([0.3, -1.0, 1.0, -0.5, -1.2])
        t, c = time.perf_counter(), time.process_time()
        res = jr.plan(pair, p0, pf)
        first, cpu = time.perf_counter() - t, time.process_time() - c
        status = str(res.status)
        return {
            "first_s": first,
            "cpu_s": cpu,
            "status": status,
            "error": float(res.error),
        }
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))
    P = jnp.asarray(
        np.random.default_rng(0).uniform(
            [-1.4, -3, -1.4, -3, -3], [1.4, 3, 1.4, 3, 3], (4096, 5)
        )
    )
    if name == "compose":
        X1 = lambda p: pair.rolling_fields(p, check=False)[:, 0]
        X2 = lambda p: pair.rolling_fields(p, check=False)[:, 1]
        X3 = jr.lie_bracket(X1, X2)
        X4, X5 = jr.lie_bracket(X1, X3), jr.lie_bracket(X2, X3)

        def frame(p):
            F = jnp.stack([X(p) for X in (X1, X2, X3, X4, X5)], axis=1)
            return F, jnp.linalg.svd(F, compute_uv=False)
    elif name == "lie_frame":

        def frame(p):
            F, _ = jr.lie_frame(lambda q: pair.rolling_fields(q, check=False), p, 3)
            return F, jnp.linalg.svd(F, compute_uv=False)
    else:

        def frame(p):
            gv = jr.growth_vector(pair, p, 3, throw=False)
            return gv.frame, gv.singular_values[-1]

    t, c = time.perf_counter(), time.process_time()
    jax.jit(jax.vmap(frame)).lower(P).compile()
    return {"first_s": time.perf_counter() - t, "cpu_s": time.process_time() - c}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", choices=CASES)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument(
        "--out", default=str(Path(__file__).parent / "results/compile.json")
    )
    args = ap.parse_args()
    if args.case:
        print(json.dumps(_case(args.case)))
        return
    import numpy as np

    rows = {}
    for r in range(args.rounds):
        for name in args.cases.split(","):
            out = subprocess.run(
                [sys.executable, __file__, "--case", name],
                capture_output=True,
                text=True,
                check=True,
            )
            row = json.loads(out.stdout.strip().splitlines()[-1])
            row["load"] = os.getloadavg()[0]
            rows.setdefault(name, []).append(row)
            print(f"round {r} {name:14s} {row}", flush=True)
    summary = {
        name: {
            "first_s_median": float(np.median([x["first_s"] for x in runs])),
            "cpu_s_median": float(np.median([x["cpu_s"] for x in runs])),
            "runs": runs,
        }
        for name, runs in rows.items()
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(summary, indent=2))
    for name, s in summary.items():
        print(f"{name:14s} first call median {s['first_s_median']:7.2f} s")


if __name__ == "__main__":
    main()
