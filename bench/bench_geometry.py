"""Throughput and compile time of `jr.geometry` and `pair.rolling_fields`.

A unit ball rolling on the ellipsoid (2, 1.5, 1): `n` random configurations (contact
points uniform in u in (-1.3, 1.3), v in (-3, 3), psi in (-pi, pi), each point in a
random chart of its surface, so chart dispatch is traced), evaluated by
`jit(vmap(...))` in float64 and float32, with and without the `check=True` value
checks (`equinox.error_if`). For each case: compile time (trace + lower + compile of
a fresh function) and run time after compilation (output blocked on; wall and
process CPU time), each the median of `--repeats` runs; the timed runs of all cases
are interleaved round by round, so that on a shared machine every case sees the
same background load (the fastest run is reported too). JAX's persistent
compilation cache is off.

Prints a table and writes bench/results/geometry.json.

    python bench/bench_geometry.py [--n 100000] [--repeats 5] [--quick]
"""

import argparse
import json
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_enable_compilation_cache", False)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402

HERE = Path(__file__).resolve().parent


def machine() -> dict:
    cpu = ""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(ln.split(":", 1)[1].strip() for ln in f if "model name" in ln)
    except (OSError, StopIteration):
        pass
    try:
        nproc = int(subprocess.run(["nproc"], capture_output=True, text=True).stdout)
    except (OSError, ValueError):
        nproc = os.cpu_count()
    return {
        "nproc": nproc,
        "cpu": cpu,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib_backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "load_average_at_start": os.getloadavg()[0],
    }


def git_revision() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=HERE,
        )
        return out.stdout.strip()
    except OSError:
        return ""


def inputs(n: int, dtype, seed: int = 0):
    rng = np.random.default_rng(seed)
    lo = np.array([-1.3, -3.0, -1.3, -3.0, -np.pi])
    hi = np.array([1.3, 3.0, 1.3, 3.0, np.pi])
    coords = jnp.asarray(rng.uniform(lo, hi, size=(n, 5)), dtype=dtype)
    charts = jnp.asarray(rng.integers(0, 2, size=(n, 2)), dtype=jnp.int32)
    return coords, charts


def cases(pair: jr.ContactPair):
    """name -> maker of a fresh (un-jitted) batched function of (coords, charts)."""

    def geometry(check):
        def f(coords, charts):
            g = jax.vmap(lambda q, c: jr.geometry(pair.obj2, q, c, check=check))(
                coords[:, 2:4], charts[:, 1]
            )
            return g.curvature, g.torsion, g.metric, g.frame

        return f

    def rolling_fields(check):
        def f(coords, charts):
            return jax.vmap(
                lambda p, c: pair.rolling_fields(jr.Config(p, c), check=check)
            )(coords, charts)

        return f

    return {"geometry": geometry, "rolling_fields": rolling_fields}


def compile_times(make, args, repeats: int):
    """Median compile time of fresh functions (nothing cached in memory), and the
    last compiled executable."""
    times, compiled = [], None
    for _ in range(repeats):
        f = make()
        t = time.perf_counter()
        compiled = jax.jit(f).lower(*args).compile()
        times.append(time.perf_counter() - t)
    return statistics.median(times), compiled


def run_times(compiled: dict, data: dict, repeats: int):
    """Wall and CPU (process) time per call, interleaving the cases round by round so
    that every case sees the same background load (the machine is shared)."""
    wall = {k: [] for k in compiled}
    cpu = {k: [] for k in compiled}
    for k, f in compiled.items():
        jax.block_until_ready(f(*data[k]))  # warm-up
    for _ in range(repeats):
        for k, f in compiled.items():
            t, c = time.perf_counter(), time.process_time()
            jax.block_until_ready(f(*data[k]))
            wall[k].append(time.perf_counter() - t)
            cpu[k].append(time.process_time() - c)
    return wall, cpu


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="n=2000, 2 repeats")
    parser.add_argument("--out", type=Path, default=HERE / "results" / "geometry.json")
    args = parser.parse_args(argv)
    n, repeats = (2000, 2) if args.quick else (args.n, args.repeats)

    info = machine()
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Ellipsoid(2.0, 1.5, 1.0))
    rows, compiled, data, compile_s = [], {}, {}, {}
    for dtype in (jnp.float64, jnp.float32):
        args_ = inputs(n, dtype)
        for name, make_case in cases(pair).items():
            for check in (True, False):
                key = (name, jnp.dtype(dtype).name, check)
                c_s, exe = compile_times(
                    lambda m=make_case, c=check: m(c), args_, repeats
                )
                out = exe(*args_)
                leaf = jax.tree.leaves(out)[0]
                assert leaf.dtype == dtype, (name, leaf.dtype)
                assert bool(jnp.all(jnp.isfinite(leaf))), name
                compiled[key], data[key], compile_s[key] = exe, args_, c_s
                print(f"  compiled {key}: {c_s:.2f} s", flush=True)
    wall, cpu = run_times(compiled, data, repeats)
    for key in compiled:
        name, fl, check = key
        r_s = statistics.median(wall[key])
        rows.append(
            {
                "function": name,
                "float": fl,
                "check": check,
                "n": n,
                "compile_s": round(compile_s[key], 3),
                "run_s": round(r_s, 4),
                "run_s_min": round(min(wall[key]), 4),
                "cpu_s": round(statistics.median(cpu[key]), 4),
                "evals_per_s": round(n / r_s),
                "evals_per_s_best": round(n / min(wall[key])),
            }
        )

    # Cost of the checks: run time with check=True over check=False.
    for row in rows:
        if row["check"]:
            base = next(
                r
                for r in rows
                if r["function"] == row["function"]
                and r["float"] == row["float"]
                and not r["check"]
            )
            row["check_overhead"] = round(row["run_s"] / base["run_s"] - 1.0, 3)
            row["check_overhead_best"] = round(
                row["run_s_min"] / base["run_s_min"] - 1.0, 3
            )

    header = (
        f"{'function':15s} {'float':8s} {'check':6s} {'evals/s':>11s} "
        f"{'best':>11s} {'run (s)':>8s} {'cpu (s)':>8s} {'compile (s)':>11s} "
        f"{'check cost':>10s} {'(best)':>7s}"
    )
    print(
        f"\n{n} configurations, unit ball on ellipsoid (2, 1.5, 1), jit+vmap, "
        f"median of {repeats} (best: fastest of {repeats})"
    )
    print(
        f"{info['cpu']}, nproc={info['nproc']}, jax {info['jax']}, "
        f"load average {info['load_average_at_start']:.2f}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        cost = f"{100 * r['check_overhead']:+.0f}%" if "check_overhead" in r else ""
        best = (
            f"{100 * r['check_overhead_best']:+.0f}%" if "check_overhead" in r else ""
        )
        print(
            f"{r['function']:15s} {r['float']:8s} {r['check']!s:6s} "
            f"{r['evals_per_s']:11,d} {r['evals_per_s_best']:11,d} {r['run_s']:8.4f} "
            f"{r['cpu_s']:8.4f} {r['compile_s']:11.2f} {cost:>10s} {best:>7s}"
        )

    if not args.quick:
        result = {
            "title": "Geometry and rolling fields: evaluations per second (ball on "
            "ellipsoid, jit+vmap)",
            "machine": info,
            "float": "float64 and float32",
            "n": n,
            "repeats": repeats,
            "statistic": "median",
            "results": rows,
            "git": git_revision(),
        }
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
        print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
