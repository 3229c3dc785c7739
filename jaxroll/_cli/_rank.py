"""`jaxroll rank`: controllability reports and rank sweeps."""

import json
import math
import re
import time
from pathlib import Path
from typing import Any

from ._common import (
    EXIT_FAILED,
    SURFACES,
    CLIError,
    _build_surface,
    _fmt_vec,
    _is_file_spec,
    _note,
    make_config,
    make_pair,
    number,
    parse_spec,
    spec_text,
)

# ------------------------------------------------------------------- rank


def cmd_rank(args) -> int:
    import numpy as np

    import jaxroll as jr

    pair = make_pair(args.obj1, args.obj2)
    depth = 3 if args.depth is None else args.depth
    if not 1 <= depth <= 6:
        raise CLIError("rank: --depth must be between 1 and 6.")
    if args.sweep:
        return _rank_sweep(args, pair, depth)
    if args.samples < 1:
        raise CLIError("rank: --samples must be at least 1.")
    t0 = time.perf_counter()
    dim = pair.dim
    if args.at is not None:
        p = make_config(pair, args.at, args.charts, "--at")
        if int(pair.status(p)) != 0:
            raise CLIError(
                "--at: not a valid configuration (a singular chart, outside its chart "
                "or singular relative curvature there)."
            )
        gv = jr.growth_vector(pair, p, depth, throw=False)
        growth = gv.growth
        sv = np.asarray(gv.singular_values[-1])
        record = {
            "rank": int(growth[-1]),
            "growth_vectors": [list(growth)],
            "smallest": float(sv[dim - 1] / sv[0]) if sv.shape[0] >= dim else 0.0,
            "configurations": 1,
            "verdict": "controllable" if growth[-1] == dim else "rank-deficient here",
        }
        text = [
            f"growth     {growth} at p = {_fmt_vec(p.coords)}",
        ]
        controllable_here = growth[-1] == dim
    else:
        try:
            report = jr.controllability(
                pair, depth=depth, num_samples=args.samples, seed=args.seed
            )
        except ValueError as e:
            raise CLIError(f"rank: {e}", EXIT_FAILED) from None
        growths = sorted({tuple(int(x) for x in r) for r in np.asarray(report.ranks)})
        record = {
            "rank": int(report.generic_rank),
            "growth_vectors": [list(g) for g in growths],
            "smallest": float(np.min(report.smallest)),
            "configurations": int(report.ranks.shape[0]),
            "skipped": int(report.num_skipped),
            "verdict": report.verdict,
        }
        text = [str(report)]
        controllable_here = report.controllable
    rank = record["rank"]
    record.update(
        obj1=spec_text(args.obj1),
        obj2=spec_text(args.obj2),
        dim=dim,
        depth=depth,
        controllable=bool(controllable_here),
        wall_time_s=round(time.perf_counter() - t0, 3),
    )
    if args.json:
        print(json.dumps(record), flush=True)
        return 0
    print(
        f"pair       {spec_text(args.obj1)} rolling on {spec_text(args.obj2)} "
        f"(dim P = {dim}), Lie brackets of X1, X2 up to degree {depth}"
    )
    for line in text:
        print(line)
    if controllable_here:
        print(f"result     controllable: rank {rank} = dim P.")
    elif args.at is not None:
        print(f"result     rank {rank} < dim P = {dim} at this configuration.")
    else:
        print(
            f"result     not controllable: rank {rank} < dim P = {dim}; the reachable "
            f"set is a {rank}-dimensional leaf."
        )
    return 0


def _parse_sweep(text: str, pair_specs) -> tuple[str, str, Any]:
    import numpy as np

    m = re.fullmatch(r"\s*(obj[12])\.(\w+)\s*=\s*(.+)", text)
    if not m:
        raise CLIError(
            "--sweep: expected objN.param=start:stop:count, e.g. obj2.radius=0.2:3:40."
        )
    body, key, rng = m.groups()
    parts = rng.split(":")
    if len(parts) != 3:
        raise CLIError("--sweep: the range must be start:stop:count, e.g. 0.2:3:40.")
    a, b = number(parts[0], "--sweep start"), number(parts[1], "--sweep stop")
    count = number(parts[2], "--sweep count")
    if count != int(count) or not 3 <= count <= 100_000:
        raise CLIError("--sweep: count must be an integer from 3 to 100000.")
    spec = pair_specs[0 if body == "obj1" else 1]
    if _is_file_spec(spec):
        raise CLIError("--sweep: surfaces from files cannot be swept.")
    name, _ = parse_spec(spec, f"--{body}")
    if key not in SURFACES[name][1]:
        raise CLIError(
            f"--sweep: {name} has no parameter {key!r} (parameters: "
            f"{', '.join(SURFACES[name][1]) or 'none'})."
        )
    return body, key, np.linspace(a, b, int(count))


def _rank_sweep(args, pair, depth: int) -> int:
    """`jr.rank_sweep` over the family that `--sweep` names, printed."""
    import jax.numpy as jnp
    import numpy as np

    import jaxroll as jr

    from .._progress import default_meter

    body, key, values = _parse_sweep(args.sweep, (args.obj1, args.obj2))
    n1, p1 = parse_spec(args.obj1, "--obj1")
    n2, p2 = parse_spec(args.obj2, "--obj2")

    def family(v):
        o1 = _build_surface(n1, {**p1, key: v} if body == "obj1" else p1)
        o2 = _build_surface(n2, {**p2, key: v} if body == "obj2" else p2)
        return jr.ContactPair(o1, o2)

    try:
        family(jnp.asarray(values[0]))
        family(jnp.asarray(values[-1]))
    except CLIError as e:
        raise CLIError(f"--sweep: {e}") from None
    t0 = time.perf_counter()
    _note(f"sweep {body}.{key} over {len(values)} values")
    rep = jr.rank_sweep(
        family,
        values,
        depth=depth,
        num_samples=args.samples,
        seed=args.seed,
        progress_meter=default_meter(),
    )
    ranks, measure = np.asarray(rep.generic_ranks), np.asarray(rep.measure)
    top = int(rep.rank)
    drops = [
        (round(float(p), 9), int(r))
        for p, r in zip(rep.drop_params, rep.drop_ranks, strict=True)
    ]
    elapsed = time.perf_counter() - t0
    files = {}
    if not args.no_picture:
        try:
            from .. import _viz as viz

            plt = viz._pyplot()
            out = Path(args.out or ".")
            out.mkdir(parents=True, exist_ok=True)
            path = out / "rank-map.png"
            fig = viz.rank_map(
                values,
                measure,
                ranks=ranks,
                dim=pair.dim,
                xlabel=f"{body}.{key}",
                marks=[p for p, _ in drops if values[0] < p < values[-1]][:5],
                path=path,
            )
            plt.close(fig)
            files["picture"] = str(path)
        except ImportError as e:
            _note(f"jaxroll: warning: no picture: {e}")
    if args.json:
        rec = {
            "parameter": f"{body}.{key}",
            "values": values.tolist(),
            "ranks": ranks.tolist(),
            "measure": [float(x) if math.isfinite(x) else None for x in measure],
            "rank": top,
            "dim": pair.dim,
            "drops": [{"value": p, "rank": r} for p, r in drops],
            "files": files,
            "wall_time_s": round(elapsed, 3),
        }
        print(json.dumps(rec), flush=True)
        return 0
    print(
        f"rank sweep of {body}.{key} over [{values[0]:g}, {values[-1]:g}] "
        f"({len(values)} pairs, {args.samples} configurations each per chart pair), "
        f"brackets to degree {depth}"
    )
    print(f"  {key:>10}  rank  measure")
    step = max(1, len(values) // 12)
    for i in sorted(set(range(0, len(values), step)) | {len(values) - 1}):
        print(f"  {values[i]:10.4g}  {int(ranks[i]):>4}  {measure[i]:.3g}")
    print(f"generic rank {top} (dim P = {pair.dim})")
    if drops:
        print(
            "rank drops at "
            + ", ".join(f"{key} = {p:.8g} (rank {r})" for p, r in drops[:10])
        )
    else:
        print("no rank drop found")
    for path in files.values():
        print(f"wrote {path}  (measure and rank against {body}.{key})")
    return 0
