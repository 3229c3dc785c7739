"""Surface methods called eagerly (no `jit` around them): first call and later calls.

A researcher's first lines are often `jr.Ellipsoid(1, 0.8, 1.3).local_geometry(q)` or
`jax.vmap(surface.embed)(qs)` at the prompt. Op by op, each of the ~50 operations
of such a call is an XLA program compiled on first use and dispatched at every call;
since `jaxroll._stored.eager_program` the method runs as one compiled program (as
`jnp`'s functions do), batched as one call under an eager `jax.vmap`.

Every (tree, round) is a fresh process (float64, CPU, no persistent cache); rows:

- `first_s`: the first call of the method in the process (trace + compile + run;
  the process has already run nothing but the import and a warm-up `jnp` op);
- `later_ms`: the median of 30 later calls with new coordinates (each `q + k * 1e-3`,
  or the point scaled by `1 + k * 1e-3`, computed beforehand).

Rows: `local_geometry(q, 0)`, `transition(q, 0, last chart)` and
`jax.vmap(local_geometry)` over 256 points (eager vmap) on a sphere, an ellipsoid, a
torus and a superquadric; every other method `eager_program` wraps on the ellipsoid
(`embed`, `jet`, `frame`, `forms`, `edge_distance`, `in_domain`, `best_chart` at
`(q, 0)`; `inverse`, `every_chart` of a point in R^3), and the implicit surface's
`value` and `project` on the superquadric.

    python bench/bench_eager.py [--repeat 3] [--tree /tmp/before=before --tree .=after]
        [--out bench/results/eager.json]
"""

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

from startup import _commit  # bench/ is on the path of `python bench/...`

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

SURFACES = {
    "sphere": "jr.Sphere(1.0)",
    "ellipsoid": "jr.Ellipsoid(1.0, 0.8, 1.3)",
    "torus": "jr.Torus(2.0, 0.7)",
    "superquadric": "jr.Superquadric(1.0, 0.8, 1.2, 0.6, 0.6)",
}
# (surface, method) rows: three methods on every surface, and every other method that
# `eager_program` wraps on the ellipsoid (`value` and `project` on the superquadric,
# the implicit surface)
METHODS = ("local_geometry", "transition", "vmap_local_geometry")
OTHERS = {
    "ellipsoid": (
        "embed",
        "jet",
        "frame",
        "forms",
        "edge_distance",
        "in_domain",
        "inverse",
        "best_chart",
        "every_chart",
    ),
    "superquadric": ("value", "project"),
}
ROWS = [(s, m) for s in SURFACES for m in METHODS] + [
    (s, m) for s, ms in OTHERS.items() for m in ms
]


def _child(surface: str, method: str) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import jaxroll as jr

    s = eval(SURFACES[surface], {"jr": jr})
    q = jnp.array([0.3, -0.2])
    qs = [q + k * 1e-3 for k in range(31)]
    Q = jnp.asarray(np.random.default_rng(0).uniform(-0.5, 0.5, (256, 2)))
    Qs = [Q + k * 1e-3 for k in range(31)]
    jax.block_until_ready((qs, Qs))
    # points in R^3 for the methods that take one (built without jaxroll, so that no
    # method has run before the first timed call)
    point = jnp.array([0.5, 0.4, 0.6])
    points = [point * (1 + k * 1e-3) for k in range(31)]
    jax.block_until_ready(points)
    if method == "transition":
        call = lambda k: s.transition(qs[k], 0, s.num_charts - 1)
    elif method == "vmap_local_geometry":
        call = lambda k: jax.vmap(s.local_geometry, (0, None))(Qs[k], 0)
    elif method in ("inverse", "value", "project"):
        call = lambda k: getattr(s, method)(points[k])
    elif method == "every_chart":
        call = lambda k: s.every_chart(points[k])
    else:  # embed, jet, frame, local_geometry, forms, edge_distance, in_domain,
        # best_chart: (q, chart)
        call = lambda k: getattr(s, method)(qs[k], 0)
    t = time.perf_counter()
    jax.block_until_ready(call(0))
    first = time.perf_counter() - t
    later = []
    for k in range(1, 31):
        t = time.perf_counter()
        jax.block_until_ready(call(k))
        later.append(time.perf_counter() - t)
    return {"first_s": first, "later_ms": 1e3 * statistics.median(later)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--tree", action="append", default=[], help="PATH[=LABEL]")
    ap.add_argument("--out", default=str(HERE / "results" / "eager.json"))
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(_child(*args.child)))
        return
    trees = [t.split("=", 1) if "=" in t else (t, t) for t in args.tree] or [
        (str(ROOT), "this tree")
    ]
    runs: dict = {}
    for _ in range(args.repeat):
        for surface, method in ROWS:
            for path, label in trees:
                env = dict(os.environ, PYTHONPATH=str(Path(path).resolve()))
                env.pop("JAX_COMPILATION_CACHE_DIR", None)
                out = subprocess.run(
                        [sys.executable, __file__, "--child", surface, method],
                        env=env, capture_output=True, text=True, timeout=600,
                    )  # fmt: skip
                if out.returncode != 0:
                    raise SystemExit(out.stderr[-2000:])
                r = json.loads(out.stdout.strip().splitlines()[-1])
                runs.setdefault((surface, method, label), []).append(r)
    rows = []
    for (surface, method, label), rs in runs.items():
        rows.append(
            {
                "surface": surface,
                "method": method,
                "tree": label,
                "first_s": round(statistics.median(r["first_s"] for r in rs), 3),
                "later_ms": round(statistics.median(r["later_ms"] for r in rs), 3),
            }
        )
    git = "; ".join(f"{label} {_commit(Path(path))}" for path, label in trees)
    result = {
        "title": "Surface methods called eagerly: first call and later calls",
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count(),
            "load_after": os.getloadavg()[0],
        },
        "float": "float64",
        "git": git,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "repeat": args.repeat,
        "results": rows,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print("| surface | method | tree | first call | later calls |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['surface']} | `{r['method']}` | {r['tree']} | {r['first_s']:.3f} s "
            f"| {r['later_ms']:.2f} ms |"
        )


if __name__ == "__main__":
    main()
