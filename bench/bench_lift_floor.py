"""How close `jr.lift_many` is to the cost of diffrax itself (issue 4's lift targets).

Side by side in one run, on the benchmark's 4096 random closed plane polygons (unit
ball on the plane, float64, Dopri8 at rtol = atol = 1e-8, chunks of 256 loops mapped
with `lax.map`):

- `jaxroll`: `jr.lift_many` (load balancing, chart switching, poses and inputs at the
  end points, result codes);
- `bare_diffrax`: the smallest diffrax program for the same job: the closed-form
  ball-plane equations in chart 0 (no chart switching, no outputs but the end
  state), `ClipStepSizeController` at the polygon's corners, `SaveAt(t1=True)`, with
  the state a (3,) array as one would usually write it;
- `bare_diffrax_scalar_leaves`: the same with the state a tuple of three scalars, the
  layout `jr.lift` uses (under `vmap` a (batch, stages, 3) stage buffer is copied and
  transposed at every Runge-Kutta stage; (batch, stages) buffers are not).

If jaxroll runs at about the rate of the bare programs, the time goes into
diffrax's per-step machinery under `vmap` (stage loop, controller, masking of
finished lanes), not into jaxroll's geometry or chart handling. Each time is the
median of `--repeats` rounds, the routes interleaved within each round. Writes
bench/results/lift_floor.json.

Run: `python bench/bench_lift_floor.py [--repeats 5]` (`--quick`: 512 loops, one
repeat, writes nothing).
"""

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from bench_lift import (  # noqa: E402
    RESULTS_DIR,
    V,
    interleaved,
    jaxroll_run,
    machine_info,
    make_polygons,  # noqa: E402
)

CHUNK, TOL = 256, 1e-8


def bare_diffrax(verts, B, scalar_leaves=False):
    knots = jnp.linspace(0.0, 1.0, V)

    def velocity(t, p):
        k = jnp.clip(jnp.searchsorted(knots, t, side="right") - 1, 0, V - 2)
        return (p[k + 1] - p[k]) * (V - 1)

    def rhs(t, y, p):
        # MATH.md section 5 for the unit ball on the plane, chart 0:
        # u1' = M1^-1 R_psi u2', psi' = T1 M1 u1', M1 = diag(1, cos u), T1 = (0, -tan u).
        du2 = velocity(t, p)
        c, s = jnp.cos(y[2]), jnp.sin(y[2])
        w0, w1 = c * du2[0] - s * du2[1], -s * du2[0] - c * du2[1]
        out = (w0, w1 / jnp.cos(y[0]), -jnp.tan(y[0]) * w1)
        return out if scalar_leaves else jnp.stack(out)

    def one(p):
        controller = diffrax.ClipStepSizeController(
            diffrax.PIDController(rtol=TOL, atol=TOL), jump_ts=knots[1:-1]
        )
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(rhs),
            diffrax.Dopri8(),
            0.0,
            1.0,
            1 / 64,
            (jnp.zeros(()),) * 3 if scalar_leaves else jnp.zeros(3),
            args=p,
            stepsize_controller=controller,
            saveat=diffrax.SaveAt(t1=True),
            max_steps=4096,
            throw=False,
        )
        ys = jnp.stack(sol.ys, axis=-1) if scalar_leaves else sol.ys
        return ys[-1], sol.stats["num_steps"]

    run = jax.jit(lambda P: jax.lax.map(jax.vmap(one), P.reshape(-1, CHUNK, V, 2)))
    return lambda: jax.block_until_ready(run(verts))


def jaxroll_route(data):
    """bench_lift's jaxroll route (`jr.lift_many`) at this benchmark's settings."""

    def run():
        _, steps, _ = jaxroll_run(
            "polygons",
            data,
            rtol=TOL,
            atol=TOL,
            solver=diffrax.Dopri8(),
            chunk_size=CHUNK,
        )
        return None, steps

    return run


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="small smoke run")
    args = ap.parse_args()
    B = 512 if args.quick else 4096
    repeats = 1 if args.quick else args.repeats
    data = make_polygons(B, 0)
    fns = {
        "jaxroll": jaxroll_route(data),
        "bare_diffrax": bare_diffrax(jnp.asarray(data), B),
        "bare_diffrax_scalar_leaves": bare_diffrax(
            jnp.asarray(data), B, scalar_leaves=True
        ),
    }
    first = {}
    for name, fn in fns.items():
        t = time.perf_counter()
        fn()
        first[name] = time.perf_counter() - t
    timings = interleaved(fns, repeats)
    routes = {}
    for name in fns:
        med, times, out = timings[name]
        steps = np.asarray(out[1])
        routes[name] = {
            "first_call_s": first[name],
            "median_s": med,
            "times_s": times,
            "loops_per_s": B / med,
            "steps_mean": float(steps.mean()),
            "steps_max": int(steps.max()),
        }
        print(f"{name:27s} {B / med:8.0f} loops/s  steps mean {steps.mean():.1f}")
    routes["ratio"] = {
        "jaxroll_over_bare": routes["jaxroll"]["loops_per_s"]
        / routes["bare_diffrax"]["loops_per_s"],
        "jaxroll_over_bare_scalar_leaves": routes["jaxroll"]["loops_per_s"]
        / routes["bare_diffrax_scalar_leaves"]["loops_per_s"],
    }
    out = {
        "machine": machine_info(),
        "benchmark": "4096 plane polygons, unit ball on plane, Dopri8 rtol=atol=1e-8, "
        f"chunks of {CHUNK}",
        "routes": routes,
    }
    out["machine"]["loadavg_end"] = os.getloadavg()
    if args.quick:
        print(f"jaxroll / bare = {routes['ratio']['jaxroll_over_bare']:.2f} (quick)")
        return
    os.makedirs(RESULTS_DIR, exist_ok=True)
    path = os.path.join(RESULTS_DIR, "lift_floor.json")
    with open(path, "w") as f:
        json.dump(out, f, indent=2)
    r = routes["ratio"]
    print(
        f"wrote {path}; jaxroll / bare = {r['jaxroll_over_bare']:.2f}, "
        f"jaxroll / bare with scalar leaves = {r['jaxroll_over_bare_scalar_leaves']:.2f}"
    )


if __name__ == "__main__":
    main()
