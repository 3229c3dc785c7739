"""Benchmark: the Lie frame {X1, X2, [X1,X2], [X1,[X1,X2]], [X2,[X1,X2]]} and its
singular values for a unit ball rolling on a ball of radius 2, float64, CPU.

Routes, all measured in one run on the same configurations:
- `compose`: the public API as a user writes it, `pair.rolling_fields(check=False)`
  columns composed with `jr.lie_bracket`, then `jr.singular_values`; jit + vmap.
- `compose_lapack_svd`: the same frame with `jnp.linalg.svd` (one LAPACK `gesdd` call
  per matrix on the CPU) instead of `jr.singular_values` (Jacobi rotations,
  elementwise over the batch).
- `compose_checked`: the same with `rolling_fields`' default `check=True`
  (`eqx.error_if` inside the nested jvps); `--no-checked` skips it (slow compile).
- `lie_frame`: `jr.lie_frame(pair.rolling_fields)` (one vmapped jvp per degree),
  then `jr.singular_values`; jit + vmap.
- `growth_vector`: `jr.growth_vector` (the frame of `jr.lie_frame` with the
  configuration's charts passed as static arguments, so no chart switch inside the
  jvps and the surfaces' own closed forms, the scaled singular values of all three
  spans, and the validity status).
- `sympy`: the same frame derived symbolically (chart 0 forms in closed form,
  brackets by symbolic Jacobians), common-subexpression elimination, lambdified to
  NumPy and evaluated on whole arrays, then `np.linalg.svd`. Its "compile" is the
  symbolic derivation + CSE + lambdify time.

Each timing is the median of `--repeats` runs (default 5) of the whole batch; the
throughput is configurations per second. Writes `bench/results/lie.json`.

Run: `.venv/bin/python bench/bench_lie.py [--n 32768] [--repeats 5] [--no-checked]`.
"""

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import sympy as sp  # noqa: E402

import jaxroll as jr  # noqa: E402

RHO = 2.0


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _composed(pair, check: bool, svals=jr.singular_values):
    X1 = lambda p: pair.rolling_fields(p, check=check)[:, 0]
    X2 = lambda p: pair.rolling_fields(p, check=check)[:, 1]
    X3 = jr.lie_bracket(X1, X2)
    X4 = jr.lie_bracket(X1, X3)
    X5 = jr.lie_bracket(X2, X3)

    def frame(p):
        F = jnp.stack([X(p) for X in (X1, X2, X3, X4, X5)], axis=1)
        return F, svals(F)

    return jax.jit(jax.vmap(frame))


def _lapack_svd(F):
    return jnp.linalg.svd(F, compute_uv=False)


def _lie_frame(pair):
    def frame(p):
        F, _ = jr.lie_frame(lambda q: pair.rolling_fields(q, check=False), p, 3)
        return F, jr.singular_values(F)

    return jax.jit(jax.vmap(frame))


def _growth_vector(pair):
    def frame(p):
        gv = jr.growth_vector(pair, p, 3, throw=False)
        return gv.frame, gv.singular_values[-1]

    return jax.jit(jax.vmap(frame))


def _sympy_frame():
    """Frame of the unit ball on a ball of radius RHO in chart 0 (MATH.md sections 1
    and 3: sphere of radius r, M = diag(r, r cos u), K = I/r, T = (0, -tan u / r))."""
    u1, v1, u2, v2, psi = sp.symbols("u1 v1 u2 v2 psi", real=True)
    p = sp.Matrix([u1, v1, u2, v2, psi])
    r2 = sp.nsimplify(RHO)
    M1, K1, T1 = sp.diag(1, sp.cos(u1)), sp.eye(2), sp.Matrix([[0, -sp.tan(u1)]])
    M2 = sp.diag(r2, r2 * sp.cos(u2))
    K2, T2 = sp.eye(2) / r2, sp.Matrix([[0, -sp.tan(u2) / r2]])
    R = sp.Matrix([[sp.cos(psi), -sp.sin(psi)], [-sp.sin(psi), -sp.cos(psi)]])
    J = sp.Matrix([[0, -1], [1, 0]])
    AJ = (K1 + R * K2 * R).inv() * J
    F = sp.Matrix.vstack(M1.inv() * AJ, M2.inv() * R * AJ, T1 * AJ + T2 * R * AJ)

    def br(X, Y):
        return Y.jacobian(p) * X - X.jacobian(p) * Y

    X1, X2 = F[:, 0], F[:, 1]
    X3 = br(X1, X2)
    X4, X5 = br(X1, X3), br(X2, X3)
    frame = sp.Matrix.hstack(X1, X2, X3, X4, X5)
    fn = sp.lambdify([u1, v1, u2, v2, psi], frame.tolist(), "numpy", cse=True)

    def evaluate(P):
        cols = P.T
        out = fn(*cols)
        # lambdify returns a nested list of arrays and scalars.
        n = P.shape[0]
        F = np.empty((n, 5, 5))
        for i in range(5):
            for j in range(5):
                F[:, i, j] = out[i][j]
        return F, np.linalg.svd(F, compute_uv=False)

    return evaluate


def _time(fn, args, repeats, block=jax.block_until_ready):
    block(fn(*args))
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        block(fn(*args))
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), [float(t) for t in ts]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=32768)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-checked", action="store_true")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results/lie.json"))
    args = ap.parse_args()

    pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(RHO))
    rng = np.random.default_rng(0)
    lo, hi = np.array([-1.4, -3, -1.4, -3, -3]), np.array([1.4, 3, 1.4, 3, 3])
    P_np = rng.uniform(lo, hi, (args.n, 5))
    P = jnp.asarray(P_np)
    load0 = os.getloadavg()
    rows = {}
    routes = [
        ("lie_frame", lambda: _lie_frame(pair)),
        ("growth_vector", lambda: _growth_vector(pair)),
        ("compose", lambda: _composed(pair, False)),
        ("compose_lapack_svd", lambda: _composed(pair, False, _lapack_svd)),
    ]
    if not args.no_checked:
        routes.append(("compose_checked", lambda: _composed(pair, True)))
    reference = None
    for name, make in routes:
        f = make()
        t = time.perf_counter()
        compiled = f.lower(P).compile()
        compile_s = time.perf_counter() - t
        med, ts = _time(compiled, (P,), args.repeats)
        F, sv = compiled(P)
        if reference is None:
            reference = np.asarray(F)
        rows[name] = dict(
            compile_s=compile_s,
            median_s=med,
            runs_s=ts,
            us_per_config=med / args.n * 1e6,
            configs_per_s=args.n / med,
            max_abs_diff_vs_lie_frame=float(np.max(np.abs(np.asarray(F) - reference))),
        )
        if name != "growth_vector":  # (its values are of the column-scaled frame)
            ref_sv = np.linalg.svd(np.asarray(F), compute_uv=False)
            rows[name]["max_sv_diff_vs_numpy_rel_to_largest"] = float(
                np.max(np.abs(np.asarray(sv) - ref_sv) / ref_sv[:, :1])
            )
        print(
            f"{name:18s} compile {compile_s:7.2f} s   {med / args.n * 1e6:7.3f} us/config"
            f"   {args.n / med:10.0f} config/s",
            flush=True,
        )
    t = time.perf_counter()
    sym = _sympy_frame()
    derive_s = time.perf_counter() - t
    med, ts = _time(sym, (P_np,), args.repeats, block=lambda x: x)
    F, _ = sym(P_np)
    rows["sympy_numpy"] = dict(
        compile_s=derive_s,
        median_s=med,
        runs_s=ts,
        us_per_config=med / args.n * 1e6,
        configs_per_s=args.n / med,
        max_abs_diff_vs_lie_frame=float(np.max(np.abs(F - reference))),
    )
    print(
        f"{'sympy_numpy':18s} derive  {derive_s:7.2f} s   {med / args.n * 1e6:7.3f} us/config"
        f"   {args.n / med:10.0f} config/s",
        flush=True,
    )
    out = dict(
        benchmark="Lie frame X1..X5 + singular values, unit ball on ball of radius 2",
        n_configs=args.n,
        repeats=args.repeats,
        dtype="float64",
        device=str(jax.devices()[0]),
        machine=dict(
            nproc=os.cpu_count(),
            cpu_model=_cpu_model(),
            python=platform.python_version(),
            jax=jax.__version__,
            jaxlib=jax.lib.__version__ if hasattr(jax, "lib") else None,
            numpy=np.__version__,
            sympy=sp.__version__,
            loadavg_start=load0,
            loadavg_end=os.getloadavg(),
        ),
        targets=dict(compile_s=5.0, configs_per_s=2.5e5),  # issue 13, compose route
        routes=rows,
    )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
