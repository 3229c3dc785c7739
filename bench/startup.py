"""Start-up latency table: how long a researcher waits for the first answer.

Every row runs in a FRESH process (float64, CPU), once with an EMPTY persistent
compilation cache and once with a WARM one (the cache the empty-cache run of the same
row just filled), and reports the first and the second call of the row's function,
wall time and CPU time (user + sys, all threads: less sensitive to other load on a
shared machine), medians over `--repeat N` rounds, the load average before and after
each row, and the git commit of the tree measured.

Rows (the table of issue 13):

| key | call |
|---|---|
| `import` | `import jaxroll` (and how much of it is beyond `import jax`) |
| `lift` | `jr.lift`, unit ball on the plane, 3-segment `jr.curves.Polyline`; second call the same curve, third call (row `lift_new_curve`) a new polyline of the same structure |
| `growth_vector` | `jr.growth_vector`, unit ball on the plane |
| `controllability` | `jr.controllability`, unit ball on a ball of radius 2 |
| `plan_ball_plane` | `jr.plan`, unit ball on the plane |
| `plan_ellipsoid_plane` | `jr.plan`, ellipsoid (1, 0.8, 1.3) on the plane |
| `plan_ball_ball` | `jr.plan`, unit ball on a ball of radius 2 |
| `equal_balls` | `jr.reachability` of two unit balls to a target off the rank-2 leaf: the "unreachable" verdict |
| `lie_frame` | the public-API bracket frame of `bench/bench_lie.py` (X1..X5 from `pair.rolling_fields` and `jr.lie_bracket`, singular values; ball on a ball of radius 2, jit + vmap over 32768 configurations): first = lower + compile, second = one run of the batch |
| `cli_demo` | `jaxroll demo` (whole process) |
| `cli_plan` | `jaxroll plan --obj1 ellipsoid:a=1,b=0.8,c=1.3 --pf 0.3,0.2,1,-0.5,0.2` (whole process) |

The library rows point JAX's persistent cache at a temporary folder through
`jax.config` in the child (minimum compile time 0, so every program is written), which
works on any commit (`jr.enable_compilation_cache` is not required); the CLI rows use
`JAXROLL_CACHE_DIR`. For the library rows "first"/"second" are the two calls inside
one process; for the CLI rows (one call per process) only the whole process counts.

`--tree PATH[=LABEL]` (repeatable) measures the rows against other checkouts (e.g.
`git worktree add /tmp/before 950f949`) by putting PATH first on `PYTHONPATH`
(the child reports which `jaxroll` it imported); with two trees every round runs each
row on both, alternately, so before and after see the same load. Default: the tree
this script lives in.

    python bench/startup.py [--quick] [--repeat 3] [--rows lift,plan_ball_plane]
        [--tree /tmp/before=before --tree .=after] [--out bench/results/startup.json]

Writes the JSON (default bench/results/startup.json) and prints a markdown table.
`--quick`: one round, the batch of the `lie_frame` row 4096.
"""

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

PF = [0.3, 0.2, 1.0, -0.5, 0.2]
CLI_PLAN = ["plan", "--obj1", "ellipsoid:a=1,b=0.8,c=1.3", "--pf", "0.3,0.2,1,-0.5,0.2"]

# key: (label in the table, kind); kind "api" runs `_child`, "cli" runs `jaxroll ...`.
ROWS = {
    "import": ("`import jaxroll`", "api"),
    "lift": ("`jr.lift` ball-plane, 3-segment polyline", "api"),
    "growth_vector": ("`jr.growth_vector` ball-plane", "api"),
    "controllability": ("`jr.controllability` ball-ball (1, 2)", "api"),
    "plan_ball_plane": ("`jr.plan` ball-plane", "api"),
    "plan_ellipsoid_plane": ("`jr.plan` ellipsoid (1, 0.8, 1.3)-plane", "api"),
    "plan_ball_ball": ("`jr.plan` ball-ball (1, 2)", "api"),
    "equal_balls": ("equal balls: `jr.reachability` unreachable verdict", "api"),
    "lie_frame": ("bench_lie public-API bracket frame (compile / run)", "api"),
    "cli_demo": ("`jaxroll demo`", "cli"),
    "cli_plan": ("`jaxroll plan --obj1 ellipsoid:a=1,b=0.8,c=1.3 --pf ...`", "cli"),
}


# ------------------------------------------------------------------ the child


def _child(row: str, cache: str | None, n_lie: int) -> dict:
    """Runs in a fresh process: imports, configures the cache, times the calls."""
    t0, c0 = time.perf_counter(), time.process_time()
    import jax

    t_jax = time.perf_counter() - t0
    jax.config.update("jax_enable_x64", True)
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    import jax.numpy as jnp
    import numpy as np

    import jaxroll as jr

    out = {
        "jaxroll_file": jr.__file__,
        "import_jax_s": t_jax,
        "import_s": time.perf_counter() - t0,
        "import_cpu_s": time.process_time() - c0,
    }
    if row == "import":
        return out

    def timed(fn):
        t, c = time.perf_counter(), time.process_time()
        value = jax.block_until_ready(fn())
        return value, {
            "wall_s": time.perf_counter() - t,
            "cpu_s": time.process_time() - c,
        }

    calls = {}
    check = ""
    p0 = jnp.array([0.1, 0.2, 0.0, 0.0, 0.3])
    pf = jnp.array(PF)
    if row == "lift":
        pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
        a = jr.curves.Polyline(
            jnp.array([[0.0, 0.0], [0.8, 0.1], [0.7, 0.9], [-0.2, 0.6]])
        )
        b = jr.curves.Polyline(
            jnp.array([[0.0, 0.0], [0.5, -0.3], [0.9, 0.4], [0.1, 0.8]])
        )
        start = jnp.array([0.0, 0.0, 0.0, 0.0, 0.3])
        ta, calls["first"] = timed(lambda: jr.lift(pair, start, a).final_state)
        _, calls["second"] = timed(lambda: jr.lift(pair, start, a).final_state)
        tb, calls["new_curve"] = timed(lambda: jr.lift(pair, start, b).final_state)
        check = f"final states {np.asarray(ta).round(4)} {np.asarray(tb).round(4)}"
    elif row == "growth_vector":
        pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
        gv, calls["first"] = timed(lambda: jr.growth_vector(pair, p0))
        _, calls["second"] = timed(lambda: jr.growth_vector(pair, p0))
        check = f"growth {gv.growth}"
    elif row == "controllability":
        pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))
        rep, calls["first"] = timed(lambda: jr.controllability(pair))
        _, calls["second"] = timed(lambda: jr.controllability(pair))
        check = f"verdict {rep.verdict}, growth {rep.generic_growth}"
    elif row.startswith("plan_"):
        obj1 = jr.Ellipsoid(1.0, 0.8, 1.3) if "ellipsoid" in row else jr.Sphere(1.0)
        obj2 = jr.Sphere(2.0) if row == "plan_ball_ball" else jr.Plane()
        pair = jr.ContactPair(obj1, obj2)
        res, calls["first"] = timed(lambda: jr.plan(pair, p0, pf))
        _, calls["second"] = timed(lambda: jr.plan(pair, p0, pf))
        check = f"status {res.status}, error {float(res.error):.2e}"
    elif row == "equal_balls":
        pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(1.0))
        rea, calls["first"] = timed(lambda: jr.reachability(pair, p0, pf))
        _, calls["second"] = timed(lambda: jr.reachability(pair, p0, pf))
        check = f"reachable {bool(rea.reachable)}, leaf {rea.leaf_dim}"
        if bool(rea.reachable):
            raise SystemExit("startup: equal balls reported reachable")
    elif row == "lie_frame":
        pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))
        X1 = lambda p: pair.rolling_fields(p, check=False)[:, 0]
        X2 = lambda p: pair.rolling_fields(p, check=False)[:, 1]
        X3 = jr.lie_bracket(X1, X2)
        X4, X5 = jr.lie_bracket(X1, X3), jr.lie_bracket(X2, X3)

        # The public API's singular values (`jr.singular_values`, since 2026-12-24;
        # a tree from before it has only `jnp.linalg.svd`).
        svals = getattr(jr, "singular_values", None) or (
            lambda F: jnp.linalg.svd(F, compute_uv=False)
        )

        def frame(p):
            F = jnp.stack([X(p) for X in (X1, X2, X3, X4, X5)], axis=1)
            return F, svals(F)

        lo, hi = np.array([-1.4, -3, -1.4, -3, -3]), np.array([1.4, 3, 1.4, 3, 3])
        P = jnp.asarray(np.random.default_rng(0).uniform(lo, hi, (n_lie, 5)))
        compiled, calls["first"] = timed(
            lambda: jax.jit(jax.vmap(frame)).lower(P).compile()
        )
        _, calls["second"] = timed(lambda: compiled(P))
        # The rate: the median of 5 more runs (a single run varies by 30 % here).
        runs = [timed(lambda: compiled(P))[1]["wall_s"] for _ in range(5)]
        sv = np.asarray(compiled(P)[1])
        out["configs_per_s"] = n_lie / float(np.median(runs))
        check = f"{n_lie} configs, median smallest singular value {np.median(sv[:, -1]):.3g}"
    else:
        raise SystemExit(f"startup: unknown row {row!r}")
    out["calls"] = calls
    out["check"] = check
    return out


# ------------------------------------------------------------------ the parent


def _env(tree: Path) -> dict:
    env = dict(os.environ)
    env.pop("EQX_ON_ERROR", None)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(tree)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    )
    return env


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_row(row: str, tree: Path, cache: Path, work: Path, n_lie: int) -> dict:
    """One fresh process for `row` against `tree` with the cache folder `cache`."""
    env = _env(tree)
    if ROWS[row][1] == "cli":
        env["JAXROLL_CACHE_DIR"] = str(cache)
        args = [sys.executable, "-m", "jaxroll"] + (
            ["demo"] if row == "cli_demo" else CLI_PLAN
        )
        cwd = work
    else:
        args = [sys.executable, str(Path(__file__).resolve()), "--child", row]
        args += ["--cache", str(cache), "--n-lie", str(n_lie)]
        cwd = tree
    load0 = os.getloadavg()[0]
    c, t = _cpu_children(), time.perf_counter()
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t, _cpu_children() - c
    if proc.returncode != 0:
        raise SystemExit(
            f"startup: row {row} failed in {tree}:\n{proc.stdout[-3000:]}\n"
            f"{proc.stderr[-3000:]}"
        )
    rec = {
        "process_wall_s": wall,
        "process_cpu_s": cpu,
        "load_before": load0,
        "load_after": os.getloadavg()[0],
    }
    if ROWS[row][1] == "api":
        rec.update(json.loads(proc.stdout.strip().splitlines()[-1]))
        if not rec["jaxroll_file"].startswith(str(tree)):
            raise SystemExit(
                f"startup: the child imported {rec['jaxroll_file']}, not from {tree}"
            )
    elif row == "cli_demo" and not (work / "jaxroll-demo.png").is_file():
        raise SystemExit("startup: jaxroll demo wrote no picture")
    return rec


def _commit(tree: Path) -> str:
    try:
        sha = subprocess.check_output(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=tree,
            text=True,
            stderr=subprocess.DEVNULL,
        ).strip()
        dirty = subprocess.check_output(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=tree,
            text=True,
            stderr=subprocess.DEVNULL,
        ).strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> dict:
    cpu = ""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(l.split(":", 1)[1].strip() for l in f if "model name" in l)
    except (OSError, StopIteration):
        pass
    try:
        import jax

        jax_version = jax.__version__
    except ImportError:
        jax_version = ""
    return {
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "python": platform.python_version(),
        "jax": jax_version,
        "load_average_at_start": os.getloadavg(),
    }


def _median(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def summarise(runs: list[dict], row: str) -> dict:
    """Medians over rounds of one (tree, row, cache) cell."""
    out = {
        "process_wall_s": _median([r["process_wall_s"] for r in runs]),
        "process_cpu_s": _median([r["process_cpu_s"] for r in runs]),
        "load": [[r["load_before"], r["load_after"]] for r in runs],
    }
    if row == "import":
        out["first"] = {
            "wall_s": _median([r["import_s"] for r in runs]),
            "cpu_s": _median([r["import_cpu_s"] for r in runs]),
        }
        out["beyond_import_jax_s"] = _median(
            [r["import_s"] - r["import_jax_s"] for r in runs]
        )
    elif ROWS[row][1] == "api":
        for call in runs[0]["calls"]:
            out[call] = {
                k: _median([r["calls"][call][k] for r in runs])
                for k in ("wall_s", "cpu_s")
            }
        out["check"] = runs[-1]["check"]
        if row == "lie_frame":
            out["configs_per_s"] = _median([r["configs_per_s"] for r in runs])
    else:
        out["first"] = {"wall_s": out["process_wall_s"], "cpu_s": out["process_cpu_s"]}
    return out


def flat_rows(results: dict, several_trees: bool) -> list[dict]:
    """One row per (tree, row, cache state): the layout bench/make_table.py reads
    (`jaxroll demo` rows carry `command` and `wall_s` for the README's start-up
    block)."""
    out = []
    for row, (name, kind) in ROWS.items():
        for label, per in results.items():
            for state, cell in per.get(row, {}).items():
                cache = f"{state}, {label}" if several_trees else state
                r = {"command": name.strip("`") if kind == "cli" else name}
                r.update(tree=label, cache=cache)
                for call in ("first", "second", "new_curve"):
                    if call in cell:
                        r[f"{call}_s"] = cell[call]["wall_s"]
                        r[f"{call}_cpu_s"] = cell[call]["cpu_s"]
                if kind == "cli":
                    r["wall_s"] = cell["process_wall_s"]
                if "configs_per_s" in cell:
                    r["configs_per_s"] = cell["configs_per_s"]
                r["process_s"] = cell["process_wall_s"]
                r["load"] = cell["load"][-1]
                out.append(r)
    return out


def _fmt(cell: dict | None) -> str:
    if not cell or cell.get("wall_s") is None:
        return ""
    wall, cpu = cell["wall_s"], cell["cpu_s"]
    if wall < 0.1:  # the second calls: milliseconds matter (target 5 ms)
        return f"{wall * 1e3:.1f} ms ({cpu * 1e3:.1f} ms CPU)"
    return f"{wall:.2f} s ({cpu:.1f} s CPU)"


def markdown(results: dict, labels: list[str]) -> str:
    lines = [
        "| call | tree | empty cache: first | second | warm cache: first | second |",
        "|---|---|---|---|---|---|",
    ]
    for row in ROWS:
        for label in labels:
            cells = results.get(label, {}).get(row)
            if not cells:
                continue
            e, w = cells.get("empty", {}), cells.get("warm", {})
            calls = [("first", "second")]
            if row == "lift":
                calls.append(("first", "new_curve"))
            for i, (c1, c2) in enumerate(calls):
                name = ROWS[row][0]
                if i == 1:
                    name = "second `jr.lift`, new curve of the same structure"
                extra = ""
                if row == "lie_frame" and w.get("configs_per_s"):
                    extra = f"; {w['configs_per_s']:.3g} configs/s"
                if row == "import" and e.get("beyond_import_jax_s") is not None:
                    extra = f" ({e['beyond_import_jax_s']:.2f} s beyond `import jax`)"
                if ROWS[row][1] == "cli":
                    extra = " (whole process)"
                s1 = "" if c2 == "new_curve" else _fmt(e.get(c1))
                w1 = "" if c2 == "new_curve" else _fmt(w.get(c1))
                lines.append(
                    f"| {name}{extra} | {label} | {s1} | {_fmt(e.get(c2))} | {w1} "
                    f"| {_fmt(w.get(c2))} |"
                )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="one round, small batch")
    ap.add_argument("--repeat", type=int, default=3, help="rounds (medians)")
    ap.add_argument("--rows", default=",".join(ROWS), help="comma-separated keys")
    ap.add_argument(
        "--tree",
        action="append",
        default=[],
        help="PATH[=LABEL] of a checkout to measure (repeatable; default: this one)",
    )
    ap.add_argument("--out", default=str(HERE / "results" / "startup.json"))
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--cache", help=argparse.SUPPRESS)
    ap.add_argument("--n-lie", type=int, default=32768, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(_child(args.child, args.cache, args.n_lie)))
        return 0

    rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        ap.error(f"unknown rows {unknown}; choose from {', '.join(ROWS)}")
    trees = []
    for spec in args.tree or [str(ROOT)]:
        path, _, label = spec.partition("=")
        path = Path(path).resolve()
        if not (path / "jaxroll" / "__init__.py").is_file():
            ap.error(f"--tree {path}: no jaxroll/__init__.py there")
        trees.append((label or _commit(path), path))
    labels = [label for label, _ in trees]
    if len(set(labels)) != len(labels):
        ap.error(f"--tree labels must differ: {labels}")
    repeat = 1 if args.quick else max(1, args.repeat)
    n_lie = 4096 if args.quick else args.n_lie

    info = machine()
    raw: dict = {
        label: {row: {"empty": [], "warm": []} for row in rows} for label in labels
    }

    def write(complete: bool) -> str:
        """The JSON of every cell measured so far (after each row: an interrupted
        run keeps what it measured)."""
        results = {
            label: {
                row: {
                    state: summarise(runs, row) for state, runs in cells.items() if runs
                }
                for row, cells in per.items()
                if cells["empty"] or cells["warm"]
            }
            for label, per in raw.items()
        }
        table = markdown(results, labels)
        out = {
            "title": "Start-up latency: first and second call, empty and warm cache",
            "complete": complete,
            "machine": info,
            "float": "float64",
            "quick": args.quick,
            "rounds": repeat,
            "lie_frame_batch": n_lie,
            "trees": {
                label: {"path": str(p), "commit": _commit(p)} for label, p in trees
            },
            "rows": {row: ROWS[row][0] for row in rows},
            "git": trees[-1][0] if len(trees) == 1 else None,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            # flat rows (bench/make_table.py's layout); "cells" holds them by tree,
            # row and cache state
            "results": flat_rows(results, len(labels) > 1),
            "cells": results,
            "raw": raw,
            "failed": failures,
            "markdown": table,
            "load_average_at_end": os.getloadavg(),
        }
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(out, indent=2))
        return table

    failures: dict = {}
    with tempfile.TemporaryDirectory(prefix="jaxroll-startup-") as tmp:
        tmp = Path(tmp)
        for rnd in range(repeat):
            for row in rows:
                for label, path in trees:
                    cache, work = tmp / "cache", tmp / "work"
                    for d in (cache, work):
                        shutil.rmtree(d, ignore_errors=True)
                        d.mkdir()
                    for state in ("empty", "warm"):
                        try:
                            rec = run_row(row, path, cache, work, n_lie)
                        except SystemExit as e:  # a row that fails in one tree is
                            # recorded as failed there; the others still run
                            failures.setdefault(label, {})[row] = str(e)[-2000:]
                            print(f"round {rnd} {label} {row}: FAILED", flush=True)
                            break
                        raw[label][row][state].append(rec)
                        print(
                            f"round {rnd} {label:10s} {row:22s} {state:5s} "
                            f"process {rec['process_wall_s']:6.1f} s "
                            f"({rec['process_cpu_s']:.1f} CPU) "
                            f"load {rec['load_before']:.2f}->{rec['load_after']:.2f}",
                            flush=True,
                        )
                    write(complete=False)
    table = write(complete=True)
    print()
    print(table)
    print(
        f"\nload average at start {info['load_average_at_start']}, at end "
        f"{os.getloadavg()}; wrote {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
