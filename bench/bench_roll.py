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

A third row runs the same plain solve as `jax.lax.map` over chunks of 256 vmapped
solves (`roll_many`'s default `chunk_size`): it separates the cost of jaxroll's
bookkeeping from the effect of the batch layout (on the 2-core CPU of
bench/results/roll.json, 256-wide chunks run faster than one 4096-wide vmap).

Reported: trajectories/s (wall clock, median of `--repeat` rounds after the first
call, each round calling every engine once in turn), the process CPU time of a
call (median; steadier than wall time on a loaded machine), compile time (first
call minus the median call), the mean and largest `num_steps`, the size of the
optimised HLO (`as_text()` of a separate compile), the machine load. Run:
`python bench/bench_roll.py` (4096 trajectories; `--quick`: 256) ->
bench/results/roll.json.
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


def plain_program(pair, chunk=None):
    """`jax.vmap(diffrax.diffeqsolve)` of `pair.velocity` in charts (0, 0) (or
    `jax.lax.map` over chunks of `chunk` of it). Returns `(end states, num_steps)`."""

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
        return sol.ys[-1], sol.stats["num_steps"]

    if chunk is None:
        return eqx.filter_jit(eqx.filter_vmap(one))

    def chunked(p0, omega, slip):
        return jax.lax.map(lambda a: one(*a), (p0, omega, slip), batch_size=chunk)

    return eqx.filter_jit(chunked)


def hlo_chars(fn, *args) -> int:
    """Characters of the optimised HLO of `jax.jit(fn)` (a compile of its own)."""
    return len(jax.jit(fn).lower(*args).compile().as_text())


def timed(fns, repeat):
    """First call of each engine (compile + run), then `repeat` rounds that call
    every engine once in turn (so that a change of the machine's load falls on all
    of them alike). Returns `{name: (output, first s, median wall s, median CPU
    s)}`."""
    out, first = {}, {}
    for name, fn in fns.items():
        t = time.perf_counter()
        out[name] = jax.block_until_ready(fn())
        first[name] = time.perf_counter() - t
    wall = {name: [] for name in fns}
    cpu = {name: [] for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            t, c = time.perf_counter(), time.process_time()
            jax.block_until_ready(fn())
            wall[name].append(time.perf_counter() - t)
            cpu[name].append(time.process_time() - c)
    return {
        name: (
            out[name],
            first[name],
            statistics.median(wall[name]),
            statistics.median(cpu[name]),
        )
        for name in fns
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="256 trajectories")
    ap.add_argument("--n", type=int, default=None)
    ap.add_argument("--repeat", type=int, default=9)
    ap.add_argument(
        "--no-hlo", action="store_true", help="skip the HLO sizes (3 more compiles)"
    )
    ap.add_argument(
        "--out", default=os.path.join(os.path.dirname(__file__), "results", "roll.json")
    )
    args = ap.parse_args(argv)
    n = args.n or (256 if args.quick else 4096)
    pair = jr.ContactPair(jr.Sphere(0.5), jr.Ellipsoid(1.0, 0.8, 1.3))
    p0, omega, slip = commands(n)
    load0 = os.getloadavg()

    def ours(p0, omega, slip):
        traj = jr.roll_many(pair, p0, omega, slip, rtol=RTOL, atol=ATOL, throw=False)
        return traj.final_state, traj.num_steps

    engines = {
        "jr.roll_many": ours,
        "jax.vmap(diffrax.diffeqsolve)": plain_program(pair),
        "lax.map(256 x vmap(diffeqsolve))": plain_program(pair, chunk=256),
    }
    rows, ends = {}, {}
    calls = {name: (lambda fn=fn: fn(p0, omega, slip)) for name, fn in engines.items()}
    for name, ((end, steps), first, second, cpu) in timed(calls, args.repeat).items():
        ends[name] = np.asarray(end)
        steps = np.asarray(steps)
        rows[name] = {
            "trajectories_per_s": n / second,
            "seconds": second,
            "cpu_seconds": cpu,
            "compile_s": first - second,
            "num_steps_mean": float(steps.mean()),
            "num_steps_max": int(steps.max()),
        }
    load1 = os.getloadavg()
    if not args.no_hlo:
        for name, fn in engines.items():
            rows[name]["optimised_hlo_chars"] = hlo_chars(fn, p0, omega, slip)
    traj = jr.roll_many(pair, p0, omega, slip, rtol=RTOL, atol=ATOL, throw=False)
    ok = int(np.sum(np.asarray(traj.result == jr.RESULTS.successful)))
    charts_moved = int(np.sum(np.asarray(traj.final_charts) != 0))
    end = ends["jr.roll_many"]
    diff = float(
        max(np.max(np.abs(end - e)) for k, e in ends.items() if k != "jr.roll_many")
    )
    plain_name = "jax.vmap(diffrax.diffeqsolve)"
    chunked_name = "lax.map(256 x vmap(diffeqsolve))"
    record = {
        "benchmark": "jr.roll_many vs plain vmap(diffeqsolve), ball 0.5 on ellipsoid "
        "(1, 0.8, 1.3), piecewise-constant omega (4 pieces) + constant slip, t1 = 1, "
        f"Dopri8 rtol = atol = {RTOL}, float64, end state only",
        "n_trajectories": n,
        "quick": bool(args.quick),
        "results": rows,
        "speed_ratio_roll_over_plain": rows[plain_name]["seconds"]
        / rows["jr.roll_many"]["seconds"],
        "cpu_ratio_roll_over_plain": rows["jr.roll_many"]["cpu_seconds"]
        / rows[plain_name]["cpu_seconds"],
        "cpu_ratio_roll_over_chunked_plain": rows["jr.roll_many"]["cpu_seconds"]
        / rows[chunked_name]["cpu_seconds"],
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
    print(
        f"{'engine':34s} {'traj/s':>10s} {'run s':>8s} {'cpu s':>8s} "
        f"{'compile s':>10s} {'steps':>6s} {'HLO kchar':>10s}"
    )
    for name, r in rows.items():
        hlo = r.get("optimised_hlo_chars")
        hlo = "-" if hlo is None else f"{hlo / 1e3:.0f}"
        print(
            f"{name:34s} {r['trajectories_per_s']:10.0f} {r['seconds']:8.3f} "
            f"{r['cpu_seconds']:8.3f} {r['compile_s']:10.1f} "
            f"{r['num_steps_mean']:6.2f} {hlo:>10s}"
        )
    print(f"max |end state difference| {diff:.2e}; successful {ok}/{n}")
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(record, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
