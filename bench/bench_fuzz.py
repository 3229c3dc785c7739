"""Benchmark artefact of the fuzz tests: runs `tests/test_fuzz.py` (at least 10^4 bad
inputs, each of which must end in a clear error) and keeps its summary (cases per
group and outcome, the slowest case, the wall time) in `bench/results/fuzz.json`.

The test writes its summary to `$JAXROLL_FUZZ_SUMMARY`; this script points that at a
temporary file and copies it into `bench/results/` only when the tests pass, so the
test suite itself never writes into `bench/results/`. `--quick` runs the same tests
and writes nothing.

Run: `.venv/bin/python bench/bench_fuzz.py [--quick]`.
"""

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results" / "fuzz.json"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="write nothing")
    args = parser.parse_args(argv)
    quick = args.quick or os.environ.get("JAXROLL_BENCH_QUICK") == "1"
    with tempfile.TemporaryDirectory() as d:
        summary = Path(d) / "fuzz.json"
        env = dict(os.environ, JAXROLL_FUZZ_SUMMARY=str(summary))
        cmd = [sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider"]
        cmd.append(str(ROOT / "tests" / "test_fuzz.py"))
        rc = subprocess.run(cmd, cwd=ROOT, env=env).returncode
        if rc != 0:
            print(f"bench_fuzz: the fuzz tests failed (exit {rc}); nothing written")
            return rc
        if quick:
            print("bench_fuzz: --quick, nothing written")
        else:
            RESULTS.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(summary, RESULTS)
            print(f"wrote {RESULTS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
