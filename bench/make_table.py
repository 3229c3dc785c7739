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


_SKIP = ("machine", "git", "date", "title", "float")


def _scalar(v) -> bool:
    return v is None or isinstance(v, (int, float, str, bool))


def _clean(row: dict) -> dict:
    """A row's printable cells: scalars, and short lists of scalars."""
    return {
        k: v
        for k, v in row.items()
        if _scalar(v) or (isinstance(v, list) and len(v) <= 3 and all(map(_scalar, v)))
    }


def _groups(data) -> list[tuple[str, list[dict]]]:
    """`(caption, rows)` tables of one results file: a list of rows (`results`,
    `rows`, or the file itself), else one table per entry whose value maps names to
    objects of numbers (rows named by that entry), else the flat numbers as one row."""
    if isinstance(data, list):
        return [("", [_clean(r) for r in data if isinstance(r, dict)])]
    if not isinstance(data, dict):
        return []
    for key in ("results", "rows"):
        if isinstance(data.get(key), list):
            return [("", [_clean(r) for r in data[key] if isinstance(r, dict)])]
    groups = []
    for key, value in data.items():
        if key in _SKIP or not isinstance(value, dict) or not value:
            continue
        if all(isinstance(v, dict) for v in value.values()):
            name = key[:-1] if key.endswith("s") and len(key) > 3 else key
            rows = [{name: k, **_clean(v)} for k, v in value.items()]
            groups.append((key, rows))
    flat = _clean({k: v for k, v in data.items() if k not in _SKIP})
    if groups:
        if flat:
            caption = ", ".join(f"{k} = {_fmt(k, v)}" for k, v in flat.items())
            groups = [(f"{g} ({caption})" if g else caption, r) for g, r in groups]
        return groups
    return [("", [flat])] if flat else []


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
        cpu = m.get("cpu") or m.get("cpu_model")
        if cpu:
            parts.append(str(cpu))
        if m.get("nproc"):
            parts.append(f"{m['nproc']} cores")
        if m.get("device"):
            parts.append(str(m["device"]))
        elif m.get("backend"):
            parts.append(f"JAX backend {m['backend']}")
        if m.get("jax"):
            parts.append(f"jax {m['jax']}")
        load = m.get("load_average_at_start", m.get("loadavg_start"))
        if isinstance(load, list) and load:
            load = load[0]
        if isinstance(load, (int, float)):
            parts.append(f"load average {load:.1f}")
    elif isinstance(m, str):
        parts.append(m)
    if isinstance(data.get("float"), str):
        parts.append(data["float"])
    if data.get("git"):
        parts.append(f"commit {data['git']}")
    if data.get("date"):
        parts.append(str(data["date"]))
    return "; ".join(parts)


def _markdown(rows: list[dict]) -> list[str]:
    columns: list[str] = []
    for r in rows:
        for k in r:
            if k not in columns:
                columns.append(k)
    lines = ["| " + " | ".join(columns) + " |"]
    lines.append("|" + "|".join("---" for _ in columns) + "|")
    for r in rows:
        lines.append("| " + " | ".join(_fmt(c, r.get(c)) for c in columns) + " |")
    return lines


def table_for(name: str, data) -> str:
    """The Markdown tables (under one heading) of one results file."""
    title = data.get("title") if isinstance(data, dict) else None
    head = f"**{title or name}**"
    groups = [(c, r) for c, r in _groups(data) if r]
    if not groups:
        return f"{head}: no rows."
    lines = [head, ""]
    machine = _machine_line(data)
    if machine:
        lines += [f"_{machine}_", ""]
    for i, (caption, rows) in enumerate(groups):
        if i:
            lines.append("")
        if caption:
            lines += [caption, ""]
        lines += _markdown(rows)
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


def startup_table(results_dir=HERE / "results") -> str:
    """The start-up latency table of `bench/startup.py` (its file's `markdown`,
    every row it measured, each tree it compared), with the machine, date, trees
    and load underneath."""
    path = Path(results_dir) / "startup.json"
    try:
        data = json.loads(path.read_text())
        table = data["markdown"]
        if not isinstance(table, str) or not table.strip():
            raise ValueError("no table")
    except (OSError, ValueError, KeyError, TypeError):
        return "_Not measured yet: run `python bench/startup.py`._"
    notes = []
    trees = data.get("trees")
    if isinstance(trees, dict) and trees:
        notes.append(
            "trees: "
            + ", ".join(
                f"`{label}` = {t.get('commit', '?')}"
                for label, t in trees.items()
                if isinstance(t, dict)
            )
        )
    if data.get("rounds"):
        notes.append(f"{data['rounds']} round(s), every cell a fresh process")
    machine = _machine_line(data)
    if machine:
        notes.append(machine)
    end = data.get("load_average_at_end")
    if isinstance(end, list) and end and isinstance(end[0], (int, float)):
        notes.append(f"load average at the end {end[0]:.2f}")
    return table.rstrip() + ("\n\n_" + "; ".join(notes) + "._" if notes else "")


def _replace_block(text: str, name: str, content: str) -> str | None:
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    i, j = text.find(start), text.find(end)
    if i < 0 or j < i:
        return None
    return text[: i + len(start)] + "\n" + content + "\n" + text[j:]


def update_readme(readme, table: str, results_dir=HERE / "results") -> bool:
    """Replace the README's `bench-table` block by `table` (and its `startup` block,
    if any, by the start-up times). Returns False when the `bench-table` markers
    are missing (the README is left alone)."""
    path = Path(readme)
    text = path.read_text()
    new = _replace_block(text, "bench-table", table)
    if new is None:
        return False
    new = _replace_block(new, "startup", startup_table(results_dir)) or new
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
        if not update_readme(args.readme, table, args.results):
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
