"""Latency of `jr.lift` as a compiled entry point: first call in a fresh process (CPU
and wall time, with the AOT stages of the general chart program: trace, lower, XLA
compile), and the second call with a NEW curve of the same structure (no retrace).

    python bench/lift_latency.py [--quick]

Writes bench/results/lift_latency.json (with the load average and the commit).
Ball on the plane, a 3-segment polyline, float64, `n_save=101` (the default).
"""

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))

CHILD = r"""
import json, sys, time
c_imp, w_imp = time.process_time(), time.perf_counter()
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
import diffrax
import jaxroll as jr
from jaxroll import _lift

route, reps = sys.argv[1], int(sys.argv[2])
out = {"route": route, "import_s": time.perf_counter() - w_imp}
pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
v = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5]])
p0 = jnp.zeros(5)
if route == "stages":
    # AOT stages of the general program (what jr.lift(route="chart") compiles).
    o = lambda x: _lift._as_option(x, jnp.float64)
    ts = np.linspace(0.0, 1.0, 101)

    def program(pair, p0, curve, ts):
        return _lift._lift_program.__wrapped__(
            pair, p0, curve, ts, o(1e-9), o(1e-9), o(1e-8), None, None, None,
            diffrax.NoProgressMeter(), cb=1, margin=0.5, dt0=None, max_steps=4096,
            ends=None,
        )

    args = (pair, jr.Config(p0), jr.curves.Polyline(jnp.asarray(v)), ts)
    c0 = time.process_time()
    traced = jax.jit(program).trace(*args)
    c1 = time.process_time()
    lowered = traced.lower()
    c2 = time.process_time()
    lowered.compile()
    c3 = time.process_time()
    out.update(trace_cpu_s=c1 - c0, lower_cpu_s=c2 - c1, compile_cpu_s=c3 - c2)
else:
    lift = lambda c: jr.lift(pair, p0, c, route=route)
    c0, w0 = time.process_time(), time.perf_counter()
    jax.block_until_ready(lift(jr.curves.Polyline(jnp.asarray(v))))
    out.update(first_cpu_s=time.process_time() - c0, first_s=time.perf_counter() - w0)
    times = []
    for k in range(reps):
        curve = jr.curves.Polyline(jnp.asarray(v * (1.0 + 0.01 * (k + 1))))
        w = time.perf_counter()
        jax.block_until_ready(lift(curve))
        times.append(time.perf_counter() - w)
    out.update(second_s=times[0], second_min_s=min(times), second_median_s=float(np.median(times)))
print(json.dumps(out))
"""


def run(route: str, reps: int) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, route, str(reps)],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = parser.parse_args()
    reps = 5 if args.quick else 50
    load0 = os.getloadavg()
    rows = [run(route, reps) for route in ("auto", "chart", "stages")]
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    result = {
        "what": "jr.lift, ball on plane, 3-segment polyline, float64, n_save=101",
        "commit": commit,
        "load_before": load0,
        "load_after": os.getloadavg(),
        "cpu_count": os.cpu_count(),
        "reps": reps,
        "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "rows": rows,
    }
    print(
        "| route | first call (wall / CPU) | second call, new curve (first / min / median) |"
    )
    print("|---|---|---|")
    for r in rows[:2]:
        print(
            f"| {r['route']} | {r['first_s']:.2f} s / {r['first_cpu_s']:.2f} s | "
            f"{1e3 * r['second_s']:.2f} / {1e3 * r['second_min_s']:.2f} / "
            f"{1e3 * r['second_median_s']:.2f} ms |"
        )
    s = rows[2]
    print(
        f"chart program AOT stages (CPU): trace {s['trace_cpu_s']:.2f} s, lower "
        f"{s['lower_cpu_s']:.2f} s, XLA compile {s['compile_cpu_s']:.2f} s"
    )
    print(
        f"load average {load0[0]:.1f} -> {result['load_after'][0]:.1f}, commit {commit}"
    )
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    with open(os.path.join(HERE, "results", "lift_latency.json"), "w") as f:
        json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
