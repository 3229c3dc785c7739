"""The cost of the implicit route: geometry evaluations/s of the same ellipsoid
`x^2 + (y/0.8)^2 + (z/1.3)^2 <= 1` given three ways,

- `parametric`: `jr.Ellipsoid(1, 0.8, 1.3)` (two charts, closed-form jets);
- `superquadric`: `jr.Superquadric(1, 0.8, 1.3, 1, 1)` (six central-projection
  charts, the ray's root in closed form, jets by the implicit function theorem);
- `implicit`: `jr.ImplicitSurface(F)` with the same `F` (the ray's root by
  optimistix bisection + Newton, then the same jets),

at the same `n` random points of R^3 on the body (each surface in its own best chart,
the chart index traced). Timed: `local_geometry` (frame and forms) and `frame`
(first order) under `jit(vmap(...))`, float64 and float32. For each case: compile time
(trace + lower + compile of a fresh function), run time after compilation (median of
`--repeats`, cases interleaved round by round so all see the same background load;
the fastest run too), and the slowdown against the parametric ellipsoid. JAX's
persistent compilation cache is off.

Prints a table and writes bench/results/implicit.json.

    python bench/bench_implicit.py [--n 100000] [--repeats 5] [--quick]
"""

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_enable_compilation_cache", False)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_geometry import git_revision, machine  # noqa: E402

AXES = (1.0, 0.8, 1.3)


def _F(x):
    a, b, c = AXES
    return (x[0] / a) ** 2 + (x[1] / b) ** 2 + (x[2] / c) ** 2 - 1


def surfaces() -> dict:
    return {
        "parametric": jr.Ellipsoid(*AXES),
        "superquadric": jr.Superquadric(*AXES, 1.0, 1.0),
        "implicit": jr.ImplicitSurface(_F, bound=3.0),
    }


def inputs(surfs: dict, n: int, dtype, seed: int = 0) -> dict:
    """The same n points of the body for every surface: (q, chart) of each."""
    rng = np.random.default_rng(seed)
    q = np.stack([rng.uniform(-1.3, 1.3, n), rng.uniform(-3.0, 3.0, n)], -1)
    chart = rng.integers(0, 2, n).astype(np.int32)
    q, chart = jnp.asarray(q, dtype), jnp.asarray(chart)
    points = jax.jit(jax.vmap(surfs["parametric"].embed))(q, chart)
    out = {"parametric": (q, chart)}
    for name in ("superquadric", "implicit"):
        c, qi = jax.jit(jax.vmap(lambda x, s=surfs[name]: s.locate(x)))(points)
        out[name] = (qi.astype(dtype), c)
    return out


def make(surf, fn: str):
    if fn == "local_geometry":

        def f(q, chart):
            g = jax.vmap(surf.local_geometry)(q, chart)
            return g.curvature, g.torsion, g.metric, g.frame

    else:

        def f(q, chart):
            return jax.vmap(surf.frame)(q, chart).frame

    return f


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="n=2000, 2 repeats")
    parser.add_argument("--out", type=Path, default=HERE / "results" / "implicit.json")
    args = parser.parse_args(argv)
    n, repeats = (2000, 2) if args.quick else (args.n, args.repeats)

    info = machine()
    surfs = surfaces()
    compiled, data, compile_s, ref = {}, {}, {}, {}
    for dtype in (jnp.float64, jnp.float32):
        fl = jnp.dtype(dtype).name
        ins = inputs(surfs, n, dtype)
        for fn in ("local_geometry", "frame"):
            for name, surf in surfs.items():
                key = (fn, fl, name)
                times = []
                for _ in range(repeats):
                    t = time.perf_counter()
                    exe = jax.jit(make(surf, fn)).lower(*ins[name]).compile()
                    times.append(time.perf_counter() - t)
                out = jax.tree.leaves(exe(*ins[name]))
                assert out[0].dtype == dtype and all(
                    bool(jnp.all(jnp.isfinite(x))) for x in out
                ), key
                compiled[key], data[key] = exe, ins[name]
                compile_s[key] = statistics.median(times)
                print(f"  compiled {key}: {compile_s[key]:.2f} s", flush=True)
                # same geometry as the parametric ellipsoid (chart-independent parts)
                if fn == "local_geometry":
                    K = out[0]
                    gauss = K[:, 0, 0] * K[:, 1, 1] - K[:, 0, 1] * K[:, 1, 0]
                    if name == "parametric":
                        ref[fl] = gauss
                    else:
                        err = float(jnp.max(jnp.abs(gauss - ref[fl]) / ref[fl]))
                        assert err < (1e-9 if fl == "float64" else 1e-3), (key, err)

    wall = {k: [] for k in compiled}
    for k, f in compiled.items():
        jax.block_until_ready(f(*data[k]))
    for _ in range(repeats):
        for k, f in compiled.items():
            t = time.perf_counter()
            jax.block_until_ready(f(*data[k]))
            wall[k].append(time.perf_counter() - t)

    rows = []
    for key in compiled:
        fn, fl, name = key
        r = statistics.median(wall[key])
        base = statistics.median(wall[(fn, fl, "parametric")])
        base_min = min(wall[(fn, fl, "parametric")])
        rows.append(
            {
                "function": fn,
                "float": fl,
                "surface": name,
                "n": n,
                "compile_s": round(compile_s[key], 3),
                "run_s": round(r, 5),
                "run_s_min": round(min(wall[key]), 5),
                "evals_per_s": round(n / r),
                "evals_per_s_best": round(n / min(wall[key])),
                "slowdown_vs_parametric": round(r / base, 2),
                "slowdown_vs_parametric_best": round(min(wall[key]) / base_min, 2),
            }
        )

    print(
        f"\n{'function':15s} {'float':8s} {'surface':13s} {'evals/s':>11s} "
        f"{'best':>11s} {'compile (s)':>11s} {'x parametric':>12s} {'(best)':>7s}"
    )
    for r in rows:
        print(
            f"{r['function']:15s} {r['float']:8s} {r['surface']:13s} "
            f"{r['evals_per_s']:11,d} {r['evals_per_s_best']:11,d} "
            f"{r['compile_s']:11.2f} {r['slowdown_vs_parametric']:12.2f} "
            f"{r['slowdown_vs_parametric_best']:7.2f}"
        )
    info["load_average_at_end"] = os.getloadavg()[0]
    result = {
        "benchmark": "implicit",
        "quick": bool(args.quick),
        "revision": git_revision(),
        "machine": info,
        "body": "ellipsoid x^2 + (y/0.8)^2 + (z/1.3)^2 <= 1",
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
