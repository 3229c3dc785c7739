"""Where the test suite's time goes: tracing, lowering and XLA compiles, per file,
per test and per program.

Runs `pytest ARGS` (default: the plain suite, as the README says) with
`JAXROLL_TEST_PROFILE` set (tests/conftest.py: every worker process records, for each
test, its wall time and the seconds `jax.monitoring` reports for tracing to a jaxpr,
lowering to MLIR and XLA's backend compile, by program name), then sums the workers'
records. `--from DIR` reads the records of an earlier run instead of running pytest.

The sums are process seconds: with pytest-xdist's workers on a 2-core machine, the
suite's wall time is about their total over the cores. Writes the JSON (default
bench/results/suite_profile.json) and prints markdown tables.

    python bench/suite_profile.py [--from DIR] [--out PATH] [-- PYTEST ARGS]
"""

import argparse
import collections
import glob
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
KEYS = ("wall", "trace", "lower", "compile")


def _records(folder: str) -> dict:
    rows = {}
    for path in sorted(glob.glob(os.path.join(folder, "profile-*.json"))):
        with open(path) as f:
            rows.update(json.load(f))
    if not rows:
        raise SystemExit(f"suite_profile: no profile-*.json records in {folder}")
    return rows


def summarise(rows: dict) -> dict:
    """Totals, per-file sums, the 25 tests with the most compile time and the 25
    program names with the most compile time (with how many tests compiled one)."""
    total = collections.Counter()
    files: dict = collections.defaultdict(collections.Counter)
    programs = collections.Counter()
    program_tests = collections.Counter()
    for nodeid, row in rows.items():
        name = nodeid.split("::")[0]
        for key in KEYS:
            total[key] += row.get(key, 0.0)
            files[name][key] += row.get(key, 0.0)
        files[name]["tests"] += 1
        for program, seconds in row["programs"].items():
            programs[program] += seconds
            program_tests[program] += 1
    tests = sorted(rows.items(), key=lambda kv: -kv[1].get("compile", 0.0))[:25]

    def rounded(counter) -> dict:
        return {k: round(v, 1) for k, v in counter.items()}

    return {
        "total": rounded(total) | {"tests": len(rows)},
        "files": {
            name: rounded(c)
            for name, c in sorted(files.items(), key=lambda kv: -kv[1]["wall"])
        },
        "tests_by_compile": [
            {"test": nodeid, **{k: round(row.get(k, 0.0), 1) for k in KEYS}}
            for nodeid, row in tests
        ],
        "programs_by_compile": [
            {"program": p, "compile": round(s, 1), "tests": program_tests[p]}
            for p, s in programs.most_common(25)
        ],
    }


def _table(summary: dict) -> str:
    t = summary["total"]
    lines = [
        f"Total over {t['tests']} tests (process seconds): wall {t['wall']:.0f}, "
        f"trace {t['trace']:.0f}, lower {t['lower']:.0f}, XLA compile "
        f"{t['compile']:.0f}",
        "",
        "| file | tests | wall | trace | lower | compile |",
        "|---|---|---|---|---|---|",
    ]
    for name, c in summary["files"].items():
        lines.append(
            f"| {name} | {c['tests']:.0f} | {c['wall']:.0f} | {c['trace']:.0f} | "
            f"{c['lower']:.0f} | {c['compile']:.0f} |"
        )
    lines += ["", "| program | XLA compile s | tests |", "|---|---|---|"]
    for row in summary["programs_by_compile"]:
        lines.append(f"| `{row['program']}` | {row['compile']} | {row['tests']} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--from", dest="source", help="records of an earlier run")
    parser.add_argument("--out", default=str(ROOT / "bench/results/suite_profile.json"))
    parser.add_argument("--note", default="", help="conditions, for the JSON")
    parser.add_argument("pytest_args", nargs="*")
    args = parser.parse_args()
    run: dict = {}
    if args.source:
        folder = args.source
        run["records"] = folder
    else:
        folder = tempfile.mkdtemp(prefix="jaxroll-profile-")
        env = dict(os.environ, JAXROLL_TEST_PROFILE=folder)
        load0 = os.getloadavg()
        t = time.perf_counter()
        rc = subprocess.call(
            [sys.executable, "-m", "pytest", "-q", *args.pytest_args],
            cwd=ROOT,
            env=env,
        )
        run = {
            "pytest_args": args.pytest_args,
            "returncode": rc,
            "wall_s": round(time.perf_counter() - t, 1),
            "loadavg_start": load0,
            "loadavg_end": os.getloadavg(),
        }
    summary = summarise(_records(folder))
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    ).stdout.strip()
    report = {
        "machine": {
            "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
        },
        "commit": commit,
        "run": run,
        "note": args.note,
        **summary,
    }
    Path(args.out).write_text(json.dumps(report, indent=1) + "\n")
    print(_table(summary))


if __name__ == "__main__":
    main()
