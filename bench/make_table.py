"""The performance table of the README, from `bench/results/*.json`.

    python bench/make_table.py                   # print the Markdown tables
    python bench/make_table.py --readme README.md  # rewrite the README's table

Each results file is one JSON object written by a `bench/*.py` script:
`{"title": ..., "machine": {...}, "float": ..., "results": [{column: value}, ...]}`
(`rows` is accepted for `results`; a bare list of rows or a flat object of numbers
also works). Each file becomes one table, in file-name order, with the columns of
its rows in order of first appearance. Missing folders, unreadable files and files
without rows are skipped with a note, so the table is always produced.

In the README the tables go between the lines `<!-- bench-table:start -->` and
`<!-- bench-table:end -->`.
"""

import argparse
import json
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
START = "<!-- bench-table:start -->"
END = "<!-- bench-table:end -->"


def _rows(data) -> list[dict]:
    if isinstance(data, list):
        return [r for r in data if isinstance(r, dict)]
    if isinstance(data, dict):
        for key in ("results", "rows"):
            if isinstance(data.get(key), list):
                return [r for r in data[key] if isinstance(r, dict)]
        flat = {k: v for k, v in data.items() if isinstance(v, (int, float, str, bool))}
        return [flat] if flat else []
    return []


def _fmt(key: str, value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        if key.endswith("_rate") and 0.0 <= value <= 1.0:
            return f"{100 * value:.1f}%"
        if key.startswith("error") or key.endswith("_error") or key.endswith("_err"):
            return f"{value:.1e}"
        if value != 0 and (abs(value) >= 1e5 or abs(value) < 1e-3):
            return f"{value:.2e}"
        if abs(value) >= 100:
            return f"{value:,.0f}"
        return f"{value:.3g}"
    if isinstance(value, (list, tuple)):
        return ", ".join(_fmt(key, v) for v in value)
    if isinstance(value, dict):
        return ", ".join(f"{k}={_fmt(k, v)}" for k, v in value.items())
    return str(value).replace("|", "\\|").replace("\n", " ")


def _machine_line(data) -> str:
    if not isinstance(data, dict):
        return ""
    parts = []
    m = data.get("machine")
    if isinstance(m, dict):
        if m.get("cpu"):
            parts.append(str(m["cpu"]))
        if m.get("nproc"):
            parts.append(f"{m['nproc']} cores")
        if m.get("device"):
            parts.append(str(m["device"]))
        elif m.get("backend"):
            parts.append(f"JAX backend {m['backend']}")
        if m.get("jax"):
            parts.append(f"jax {m['jax']}")
        if "load_average_at_start" in m:
            parts.append(f"load average {_fmt('', m['load_average_at_start'])}")
    elif isinstance(m, str):
        parts.append(m)
    if data.get("float"):
        parts.append(str(data["float"]))
    if data.get("git"):
        parts.append(f"commit {data['git']}")
    if data.get("date"):
        parts.append(str(data["date"]))
    return "; ".join(parts)


def table_for(name: str, data) -> str:
    """One Markdown table (with a heading line) for one results file."""
    rows = _rows(data)
    title = data.get("title") if isinstance(data, dict) else None
    head = f"**{title or name}**"
    if not rows:
        return f"{head}: no rows."
    columns: list[str] = []
    for r in rows:
        for k in r:
            if k not in columns:
                columns.append(k)
    lines = [head, ""]
    machine = _machine_line(data)
    if machine:
        lines += [f"_{machine}_", ""]
    lines.append("| " + " | ".join(columns) + " |")
    lines.append("|" + "|".join("---" for _ in columns) + "|")
    for r in rows:
        lines.append("| " + " | ".join(_fmt(c, r.get(c)) for c in columns) + " |")
    return "\n".join(lines)


def make_table(results_dir=HERE / "results") -> str:
    """All tables of `results_dir/*.json` as Markdown (never raises for missing or
    bad files: they are listed as notes)."""
    d = Path(results_dir)
    if not d.is_dir():
        return f"_No benchmark results yet ({d} does not exist); run `jaxroll bench`._"
    parts, notes = [], []
    for path in sorted(d.glob("*.json")):
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            notes.append(f"{path.name}: unreadable ({type(e).__name__})")
            continue
        parts.append(table_for(path.stem, data))
    if not parts:
        parts.append(f"_No benchmark results in {d.name}/ yet; run `jaxroll bench`._")
    if notes:
        parts.append("_Skipped: " + "; ".join(notes) + "._")
    return "\n\n".join(parts)


def update_readme(readme, table: str) -> bool:
    """Replace the text between the README's markers by `table`. Returns False when
    the markers are missing (the README is left alone)."""
    path = Path(readme)
    text = path.read_text()
    i, j = text.find(START), text.find(END)
    if i < 0 or j < i:
        return False
    new = text[: i + len(START)] + "\n" + table + "\n" + text[j:]
    if new != text:
        path.write_text(new)
    return True


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", default=str(HERE / "results"), help="results folder")
    ap.add_argument("--readme", help="rewrite the table in this README")
    args = ap.parse_args(argv)
    table = make_table(args.results)
    if args.readme:
        if not update_readme(args.readme, table):
            print(
                f"make_table: {args.readme} has no {START} ... {END} markers",
                file=sys.stderr,
            )
            return 1
        print(f"updated {args.readme}")
    else:
        print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
