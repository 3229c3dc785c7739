"""Throughput of commanded motion: `jr.roll_many` on a batch of commanded trajectories
of a ball (radius 0.5) rolling, sliding and spinning on an ellipsoid (1, 0.8, 1.3),
float64, side by side with a plain `jax.vmap(diffrax.diffeqsolve)` of
`pair.velocity` (what a user writes first: the same Montana right-hand side, the same
solver and tolerances, but no chart switching, no length or contact bookkeeping and no
result codes).

Commands: per trajectory a random piecewise-constant angular velocity (4 pieces,
|omega| <= 0.6) and a constant slip (|v| <= 0.1), over 0 <= t <= 1, from random starts
near chart 0's equator of both bodies (no trajectory needs a chart change, so the
plain solve is a fair reference). Both save only the end state; the end states agree
to the tolerances (reported).

Reported: trajectories/s (second call, median of `--repeat`), compile time (first
call minus a second call), the machine load. Run: `python bench/bench_roll.py`
(4096 trajectories; `--quick`: 256) -> bench/results/roll.json.
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402

RTOL = ATOL = 1e-9


def commands(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    knots = np.broadcast_to(np.linspace(0.0, 0.75, 4), (n, 4))
    values = rng.uniform(-0.35, 0.35, size=(n, 4, 3))
    slip = rng.uniform(-0.07, 0.07, size=(n, 2))
    p0 = np.concatenate(
        [
            rng.uniform(-0.2, 0.2, size=(n, 4)),
            rng.uniform(-np.pi, np.pi, size=(n, 1)),
        ],
        axis=1,
    )
    omega = eqx.filter_vmap(jr.PiecewiseConstant)(
        jnp.asarray(knots), jnp.asarray(values)
    )
    return jnp.asarray(p0), omega, jnp.asarray(slip)


def plain_program(pair):
    """`jax.vmap(diffrax.diffeqsolve)` of `pair.velocity` in charts (0, 0)."""

    def one(p0, omega, slip):
        v = jnp.concatenate([slip, jnp.zeros((1,), slip.dtype)])

        def field(t, y, args):
            return pair.velocity(jr.Config(y), omega(t), v, check=False)

        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(field),
            diffrax.Dopri8(),
            t0=0.0,
            t1=1.0,
            dt0=1.0 / 64,
            y0=p0,
            stepsize_controller=diffrax.ClipStepSizeController(
                diffrax.PIDController(rtol=RTOL, atol=ATOL), jump_ts=omega.ts[1:]
            ),
            saveat=diffrax.SaveAt(t1=True),
            max_steps=4096,
        )
        return sol.ys[-1]

    return eqx.filter_jit(eqx.filter_vmap(one))


def timed(fn, repeat):
    t = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return out, first, statistics.median(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="256 trajectories")
    ap.add_argument("--n", type=int, default=None)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--out", default=os.path.join(os.path.dirname(__file__), "results", "roll.json")
    )
    args = ap.parse_args(argv)
    n = args.n or (256 if args.quick else 4096)
    pair = jr.ContactPair(jr.Sphere(0.5), jr.Ellipsoid(1.0, 0.8, 1.3))
    p0, omega, slip = commands(n)
    load0 = os.getloadavg()

    def ours():
        return jr.roll_many(pair, p0, omega, slip, rtol=RTOL, atol=ATOL).final_state

    plain = plain_program(pair)
    end, first, second = timed(ours, args.repeat)
    end_plain, first_p, second_p = timed(lambda: plain(p0, omega, slip), args.repeat)
    traj = jr.roll_many(pair, p0, omega, slip, rtol=RTOL, atol=ATOL, throw=False)
    ok = int(np.sum(np.asarray(traj.result == jr.RESULTS.successful)))
    charts_moved = int(np.sum(np.asarray(traj.final_charts) != 0))
    diff = float(np.max(np.abs(np.asarray(end) - np.asarray(end_plain))))
    load1 = os.getloadavg()
    rows = {
        "jr.roll_many": {
            "trajectories_per_s": n / second,
            "seconds": second,
            "compile_s": first - second,
        },
        "jax.vmap(diffrax.diffeqsolve)": {
            "trajectories_per_s": n / second_p,
            "seconds": second_p,
            "compile_s": first_p - second_p,
        },
    }
    record = {
        "benchmark": "jr.roll_many vs plain vmap(diffeqsolve), ball 0.5 on ellipsoid "
        "(1, 0.8, 1.3), piecewise-constant omega (4 pieces) + constant slip, t1 = 1, "
        f"Dopri8 rtol = atol = {RTOL}, float64, end state only",
        "n_trajectories": n,
        "quick": bool(args.quick),
        "results": rows,
        "speed_ratio_roll_over_plain": (n / second) / (n / second_p),
        "max_end_state_difference": diff,
        "successful": ok,
        "chart_changes": charts_moved,
        "load_before": load0,
        "load_after": load1,
        "cpu_count": os.cpu_count(),
        "devices": [str(d) for d in jax.devices()],
        "jax": jax.__version__,
        "diffrax": diffrax.__version__,
        "python": sys.version.split()[0],
        "machine": platform.machine(),
    }
    print(f"{n} commanded trajectories, load {load0[0]:.1f} -> {load1[0]:.1f}")
    print(f"{'engine':34s} {'traj/s':>10s} {'run s':>8s} {'compile s':>10s}")
    for name, r in rows.items():
        print(
            f"{name:34s} {r['trajectories_per_s']:10.0f} {r['seconds']:8.3f} "
            f"{r['compile_s']:10.1f}"
        )
    print(f"max |end state difference| {diff:.2e}; successful {ok}/{n}")
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(record, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
