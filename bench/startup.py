"""Start-up benchmark: wall time of `jaxroll demo` with an empty and with a warm
persistent compilation cache (the README's cold and warm times).

Each run is a fresh process (`python -m jaxroll demo`) in a temporary folder, with
`JAXROLL_CACHE_DIR` pointing at a temporary cache: the first run compiles everything
and fills it (cold), the next ones read it (warm; the median of `--warm` runs).
Writes bench/results/startup.json (not with --quick, which runs it once each).

    python bench/startup.py [--quick] [--warm 3]
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def machine() -> dict:
    cpu = ""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(l.split(":", 1)[1].strip() for l in f if "model name" in l)
    except (OSError, StopIteration):
        pass
    try:
        import jax

        jax_version, backend = jax.__version__, jax.default_backend()
    except ImportError:
        jax_version, backend = "", ""
    return {
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "python": platform.python_version(),
        "jax": jax_version,
        "backend": backend,
        "load_average_at_start": os.getloadavg()[0],
    }


def run_demo(workdir: Path, cache: Path, extra=()) -> float:
    env = dict(os.environ, JAXROLL_CACHE_DIR=str(cache))
    env.pop("EQX_ON_ERROR", None)
    t = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "jaxroll", "demo", *extra],
        cwd=workdir,
        env=env,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise SystemExit(f"startup: jaxroll demo failed:\n{proc.stderr}")
    if not (workdir / "jaxroll-demo.png").is_file():
        raise SystemExit("startup: jaxroll demo wrote no picture")
    return wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="one cold and one warm run")
    ap.add_argument("--warm", type=int, default=3, help="number of warm runs")
    args = ap.parse_args(argv)
    warm_runs = 1 if args.quick else max(1, args.warm)
    info = machine()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cache, work = tmp / "cache", tmp / "work"
        work.mkdir()
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import jaxroll"], check=True)
        import_s = time.perf_counter() - t
        cold = run_demo(work, cache)
        warm = sorted(run_demo(work, cache) for _ in range(warm_runs))
        cache_mb = sum(f.stat().st_size for f in cache.rglob("*") if f.is_file()) / 1e6
    median = warm[len(warm) // 2]
    rows = [
        {"command": "python -c 'import jaxroll'", "cache": "-", "wall_s": import_s},
        {"command": "jaxroll demo", "cache": "cold (empty)", "wall_s": cold},
        {
            "command": "jaxroll demo",
            "cache": f"warm (median of {warm_runs})",
            "wall_s": median,
        },
    ]
    out = {
        "title": "Start-up: jaxroll demo, cold and warm compilation cache",
        "machine": info,
        "float": "float64",
        "cache_size_mb": round(cache_mb, 2),
        "results": rows,
    }
    try:
        out["git"] = subprocess.check_output(
            ["git", "rev-parse", "--short", "HEAD"], cwd=HERE, text=True
        ).strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    for r in rows:
        print(f"{r['command']:28s} {r['cache']:22s} {r['wall_s']:8.1f} s")
    print(f"cache size {cache_mb:.1f} MB")
    if not args.quick:
        (HERE / "results").mkdir(exist_ok=True)
        (HERE / "results" / "startup.json").write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
