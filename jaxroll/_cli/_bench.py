"""`jaxroll bench`: run bench/ and print its table."""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

from ._common import (
    EXIT_FAILED,
    CLIError,
    _note,
)

# ------------------------------------------------------------------ bench


def find_bench_dir(given: str | None) -> Path:
    if given:
        d = Path(given)
        if not d.is_dir():
            raise CLIError(f"bench: {given!r} is not a folder.")
        return d
    for d in (Path.cwd() / "bench", Path(__file__).resolve().parents[2] / "bench"):
        if d.is_dir():
            return d
    raise CLIError(
        "bench: no bench/ folder found; run from a source checkout of jaxroll "
        "(git clone ...; cd jaxroll) or pass --dir."
    )


def bench_scripts(d: Path, only: list[str] | None = None) -> list[Path]:
    scripts = sorted(
        p
        for p in d.glob("*.py")
        if not p.name.startswith("_") and p.name != "make_table.py"
    )
    if only:
        names = {n.removesuffix(".py") for n in only}
        missing = names - {p.stem for p in scripts}
        if missing:
            raise CLIError(
                f"bench: no benchmark {sorted(missing)[0]!r} in {d} "
                f"(have: {', '.join(p.stem for p in scripts) or 'none'})."
            )
        scripts = [p for p in scripts if p.stem in names]
    return scripts


def _load_make_table(d: Path):
    path = d / "make_table.py"
    if not path.is_file():
        raise CLIError(f"bench: {path} not found.")
    spec = importlib.util.spec_from_file_location("jaxroll_bench_make_table", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def cmd_bench(args) -> int:
    from .._progress import Progress, default_meter

    d = find_bench_dir(args.dir)
    scripts = [] if args.table_only else bench_scripts(d, args.names)
    failed = []
    if scripts:
        _note(
            f"running {len(scripts)} benchmark(s) from {d}"
            + (" (--quick)" if args.quick else "")
        )
        env = dict(os.environ)
        env.setdefault("JAXROLL_BENCH_QUICK", "1" if args.quick else "0")
        with Progress(default_meter(), len(scripts)) as bar:
            for script in scripts:
                _note(f"-- {script.name}")
                cmd = [sys.executable, str(script)] + (
                    ["--quick"] if args.quick else []
                )
                rc = subprocess.run(cmd, cwd=d.parent, env=env).returncode
                if rc != 0:
                    failed.append(f"{script.name} (exit {rc})")
                bar.update(1)
    elif not args.table_only:
        _note(f"no benchmark scripts in {d}; printing the table of {d / 'results'}")
    table = _load_make_table(d).make_table(d / "results")
    print(table)
    if failed:
        raise CLIError(
            f"bench: {len(failed)} of {len(scripts)} benchmarks failed: "
            + ", ".join(failed),
            EXIT_FAILED,
        )
    return 0
