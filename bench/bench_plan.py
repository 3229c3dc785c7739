"""Planning benchmark (issue 5): plans per second and time per plan.

Ball on plane: batched (`jr.plan_many`, one vmapped program) and one at a time
(`jr.plan`, compiled once). Ellipsoid on plane and ball on ball: one at a time
(`jr.plan`: batched search + refinement inside each plan). All after compile; the
compile time is reported separately. Success rate (error <= 1e-9 for the ball,
1e-8 for the others) and the error distribution. Writes bench/results/plan.json.

    python bench/bench_plan.py [--quick] [--shortening-only [--n-ellipsoid N]]
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def machine():
    cpu = ""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(l.split(":", 1)[1].strip() for l in f if "model name" in l)
    except (OSError, StopIteration):
        pass
    return {
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "load_average_at_start": os.getloadavg()[0],
    }


def configs(seed, n, u2_scale):
    rng = np.random.default_rng(seed)
    u1 = rng.uniform(-1, 1, (n, 2)) * np.array([1.3, 3.0])
    u2 = rng.normal(0, u2_scale, (n, 2))
    psi = rng.uniform(-np.pi, np.pi, (n, 1))
    return jnp.asarray(np.concatenate([u1, u2, psi], 1))


def stats(errors, tol):
    e = np.asarray(errors, dtype=float)
    return {
        "success_rate": float(np.mean(e <= tol)),
        "error_median": float(np.median(e)),
        "error_p95": float(np.percentile(e, 95)),
        "error_max": float(np.max(e)),
    }


def bench_ball(n_batch, n_single, repeats):
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    p0s, pfs = configs(1, n_batch, 1.0), configs(2, n_batch, 1.0)
    t = time.perf_counter()
    plans = jr.plan_many(pair, p0s, pfs)
    plans.error.block_until_ready()
    compile_batched = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        plans = jr.plan_many(pair, p0s, pfs)
        plans.error.block_until_ready()
        times.append(time.perf_counter() - t)
    batched = float(np.median(times))
    t = time.perf_counter()
    jr.plan(pair, p0s[0], pfs[0]).error.block_until_ready()
    compile_single = time.perf_counter() - t
    single = []
    for i in range(n_single):
        t = time.perf_counter()
        jr.plan(pair, p0s[i], pfs[i]).error.block_until_ready()
        single.append(time.perf_counter() - t)
    ok = np.asarray(plans.result._value) == 0
    errs = np.where(ok, np.asarray(plans.error), np.inf)
    return {
        "pair": "unit ball on plane",
        "n_batch": n_batch,
        "compile_batched_s": compile_batched,
        "batched_s": batched,
        "batched_plans_per_s": n_batch / batched,
        "compile_single_s": compile_single,
        "single_median_s": float(np.median(single)),
        "single_plans_per_s": 1.0 / float(np.median(single)),
        **stats(errs, 1e-9),
    }


def bench_general(name, pair, n, u2_scale, tol):
    p0s, pfs = configs(5, n + 1, u2_scale), configs(6, n + 1, u2_scale)
    t = time.perf_counter()
    jr.plan(pair, p0s[n], pfs[n])
    compile_s = time.perf_counter() - t
    times, errs = [], []
    for i in range(n):
        t = time.perf_counter()
        res = jr.plan(pair, p0s[i], pfs[i])
        times.append(time.perf_counter() - t)
        errs.append(float(res.error) if res.status == "converged" else np.inf)
    return {
        "pair": name,
        "n": n,
        "compile_and_first_s": compile_s,
        "single_median_s": float(np.median(times)),
        "single_max_s": float(np.max(times)),
        "single_plans_per_s": 1.0 / float(np.median(times)),
        **stats(errs, tol),
    }


def _element(tree, i):
    """Element `i` of a batched plan."""
    return jax.tree_util.tree_map(lambda x: x[i] if hasattr(x, "ndim") else x, tree)


def bench_shorten(name, pair, n, u2_scale, batched):
    """`jr.shorten` on `n` random plans: rolled length after / before (median and
    worst ratio), the share that reach the target to 1e-9, and the time per plan
    (after compile: the first plan's time is reported separately)."""
    p0s, pfs = configs(11, n, u2_scale), configs(12, n, u2_scale)
    if batched:
        plans = jr.plan_many(pair, p0s, pfs)
        t = time.perf_counter()
        short = jr.shorten(pair, plans)
        short.error.block_until_ready()
        total = time.perf_counter() - t
        before, after = np.asarray(plans.length), np.asarray(short.length)
        ok = np.asarray(short.result._value == 0) & (np.asarray(short.error) <= 1e-9)
        timing = {"batched_s_with_compile": total}
        checks = [
            jr.pose_check(
                pair, _element(short, i).trajectory, _element(short, i).corner_ts
            )
            for i in range(n)
        ]
    else:
        before, after, ok, times, checks = [], [], [], [], []
        for i in range(n):
            res = jr.plan(pair, p0s[i], pfs[i])
            t = time.perf_counter()
            short = jr.shorten(pair, res)
            float(short.error)
            times.append(time.perf_counter() - t)
            before.append(float(res.length))
            after.append(float(short.length))
            ok.append(short.status == "converged" and float(short.error) <= 1e-9)
            checks.append(jr.pose_check(pair, short.trajectory, short.corner_ts))
        before, after, ok = np.array(before), np.array(after), np.array(ok)
        timing = {
            "first_shorten_s_with_compile": times[0],
            "shorten_median_s": float(np.median(times[1:] or times)),
        }
    ratio = after / before
    slip = np.array([float(c.max_slip) for c in checks])
    spin = np.array([float(c.max_spin) for c in checks])
    return {
        "pair": name,
        "n": n,
        "length_before_median": float(np.median(before)),
        "length_after_median": float(np.median(after)),
        "ratio_median": float(np.median(ratio)),
        "ratio_worst": float(np.max(ratio)),
        "reach_1e-9_rate": float(np.mean(ok)),
        # jr.pose_check of every shortened plan (slip and spin from the poses alone,
        # by finite differences of the saved samples; the tests accept 2e-4)
        "pose_check_max_slip": float(slip.max()),
        "pose_check_max_spin": float(spin.max()),
        "pose_check_pass_rate_2e-4": float(np.mean((slip < 2e-4) & (spin < 2e-4))),
        "load_average_at_end": os.getloadavg()[0],
        **timing,
    }


def shortening_rows(quick, n_ball, n_ellipsoid):
    ball = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    ell = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane())
    rows = [bench_shorten("unit ball on plane", ball, n_ball, 1.0, True)]
    if n_ellipsoid:
        rows.append(
            bench_shorten(
                "ellipsoid(1, 0.8, 1.3) on plane", ell, n_ellipsoid, 0.5, False
            )
        )
    print(
        f"{'shortened':34s} {'n':>4s} {'median ratio':>13s} {'worst':>7s} {'reach':>7s}"
        f" {'max slip':>9s} {'max spin':>9s}"
    )
    for r in rows:
        print(
            f"{r['pair']:34s} {r['n']:4d} {r['ratio_median']:13.3f} "
            f"{r['ratio_worst']:7.3f} {r['reach_1e-9_rate']:7.1%}"
            f" {r['pose_check_max_slip']:9.1e} {r['pose_check_max_spin']:9.1e}"
        )
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument("--n", type=int, default=20, help="plans per general pair")
    ap.add_argument(
        "--shortening-only",
        action="store_true",
        help="only the jr.shorten rows (100 ball-plane, 20 ellipsoid-plane plans; "
        "--quick: 8 and 0), merged into bench/results/plan.json",
    )
    ap.add_argument(
        "--n-ellipsoid", type=int, default=None, help="ellipsoid plans shortened"
    )
    args = ap.parse_args(argv)
    q = args.quick
    n_ell = args.n_ellipsoid if args.n_ellipsoid is not None else (0 if q else 20)
    if args.shortening_only:
        rows = shortening_rows(q, 8 if q else 100, n_ell)
        path = os.path.join(HERE, "results", "plan.json")
        if not q:
            try:
                with open(path) as f:
                    out = json.load(f)
            except (OSError, json.JSONDecodeError):
                out = {"machine": machine(), "float": "float64", "results": []}
            out["shortening"] = {"machine": machine(), "rows": rows}
            with open(path, "w") as f:
                json.dump(out, f, indent=2)
        return 0
    n_general = 2 if q else args.n
    out = {"machine": machine(), "float": "float64", "results": []}
    out["results"].append(bench_ball(16 if q else 256, 3 if q else 10, 2 if q else 5))
    out["results"].append(
        bench_general(
            "ellipsoid(1, 0.8, 1.3) on plane",
            jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane()),
            n_general,
            0.5,
            1e-8,
        )
    )
    out["results"].append(
        bench_general(
            "unit ball on ball of radius 2",
            jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0)),
            n_general,
            0.5,
            1e-8,
        )
    )
    try:
        out["git"] = subprocess.check_output(
            ["git", "rev-parse", "--short", "HEAD"], cwd=HERE, text=True
        ).strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    print(
        f"{'pair':34s} {'plans/s':>10s} {'median s/plan':>14s} {'success':>8s} {'max err':>10s}"
    )
    for r in out["results"]:
        rate = r.get("batched_plans_per_s", r["single_plans_per_s"])
        print(
            f"{r['pair']:34s} {rate:10.2f} {r['single_median_s']:14.3f} "
            f"{r['success_rate']:8.2%} {r['error_max']:10.2e}"
        )
    if not q:
        os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
        with open(os.path.join(HERE, "results", "plan.json"), "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
