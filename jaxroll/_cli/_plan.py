"""`jaxroll plan` (and the plan runner `jaxroll demo` uses)."""

import json
import time
from pathlib import Path

from ._common import (
    EXIT_FAILED,
    CLIError,
    _fmt_vec,
    _note,
    _say,
    make_config,
    make_pair,
    read_config_file,
    spec_text,
)

# ------------------------------------------------------------------ regions

REGION_HELP = (
    "A region is 'box:chart=C,u=LO:HI,v=LO:HI' (a box in the chart coordinates of "
    "chart C, default 0; a missing u or v, or an empty bound, is unbounded: "
    "'box:u=-0.6:0.6' is the band |u| < 0.6 of the sphere's chart 0) or "
    "'ball:u=U,v=V,chart=C,radius=R[,metric=geodesic]' / "
    "'ball:x=X,y=Y,z=Z,radius=R' (the points within R of a centre given in chart "
    "coordinates or as a point of the body; metric euclidean by default, geodesic "
    "for a plane or a round sphere)."
)


def parse_region(text: str, flag: str):
    """A `jr.ChartBox` or `jr.SurfaceBall` from the command line's region text."""
    import jaxroll as jr

    kind, _, rest = text.partition(":")
    fields = {}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            raise CLIError(f"{flag}: expected key=value, got {item!r}. {REGION_HELP}")
        fields[key.strip()] = value.strip()

    def number(key, value):
        try:
            return float(value)
        except ValueError:
            raise CLIError(f"{flag}: {key}={value!r} is not a number.") from None

    def chart():
        try:
            return int(fields.pop("chart", "0"))
        except ValueError:
            raise CLIError(f"{flag}: chart must be an int.") from None

    try:
        if kind == "box":
            c = chart()
            lo, hi = [-float("inf")] * 2, [float("inf")] * 2
            for i, key in enumerate(("u", "v")):
                if key in fields:
                    a, colon, b = fields.pop(key).partition(":")
                    if not colon:
                        raise CLIError(f"{flag}: {key} must be LO:HI, e.g. -0.6:0.6.")
                    lo[i] = number(key, a) if a else lo[i]
                    hi[i] = number(key, b) if b else hi[i]
            region = jr.ChartBox(c, lo, hi)
        elif kind == "ball":
            metric = fields.pop("metric", "euclidean")
            if "radius" not in fields:
                raise CLIError(f"{flag}: a ball needs radius=R. {REGION_HELP}")
            radius = number("radius", fields.pop("radius"))
            if {"x", "y", "z"} <= set(fields):
                center = [number(k, fields.pop(k)) for k in ("x", "y", "z")]
                region = jr.SurfaceBall(center, radius, metric)
            elif {"u", "v"} <= set(fields):
                c = chart()
                center = [number(k, fields.pop(k)) for k in ("u", "v")]
                region = jr.SurfaceBall(center, radius, metric, chart=c)
            else:
                raise CLIError(f"{flag}: a ball needs u,v or x,y,z. {REGION_HELP}")
        else:
            raise CLIError(f"{flag}: unknown region {kind!r}. {REGION_HELP}")
    except (ValueError, TypeError) as e:
        raise CLIError(f"{flag}: {e}") from None
    if fields:
        raise CLIError(f"{flag}: unknown keys {sorted(fields)}. {REGION_HELP}")
    return region


def add_region_args(plan) -> None:
    """`jaxroll plan`'s --region1, --region2 and --shorten."""
    plan.add_argument(
        "--region1",
        metavar="REGION",
        help="region of obj1 the contact point must stay in. " + REGION_HELP,
    )
    plan.add_argument(
        "--region2", metavar="REGION", help="region of obj2 (same syntax)"
    )
    plan.add_argument(
        "--shorten",
        action="store_true",
        help="shorten the planned path (jr.shorten: same ends, shorter rolled length)",
    )


# ------------------------------------------------------------------ plans


def _segment_lengths(pair, plan) -> list[float]:
    import numpy as np

    from .._viz import _curve_samples, _surface_length

    out = []
    charts0 = np.asarray(plan.p0.charts)
    for seg in plan.segments:
        body = 0 if seg.on == "obj1" else 1
        surface = (pair.obj1, pair.obj2)[body]
        pts = _curve_samples(seg.curve)
        try:
            out.append(_surface_length(surface, int(charts0[body]), pts))
        except Exception:  # noqa: BLE001
            out.append(float("nan"))
    return out


def _print_plan(pair, plan, elapsed: float, say) -> None:
    import numpy as np

    s = plan.summary()
    lengths = _segment_lengths(pair, plan)
    used = [
        (seg.role, ln)
        for seg, ln in zip(plan.segments, lengths, strict=True)
        if not ln == 0.0
    ]
    parts = ", ".join(f"{role} {ln:.3f}" for role, ln in used) or "none"
    final = plan.trajectory.final
    out = say
    if s["status"] == "unreachable":
        out(f"  status    unreachable ({s['message']})")
        out(f"  time      {elapsed:.1f} s")
        return
    out(
        f"  status    {s['status']}"
        + ("" if s["status"] == "converged" else f" ({s['message']})")
    )
    out(f"  error     {s['error']:.3e}  (distance of the end from the target)")
    out(f"  length    {s['length']:.6g}  (rolled)")
    out(f"  segments  {parts}")
    out(
        f"  end       p = {_fmt_vec(final.coords)}, charts {tuple(int(c) for c in np.asarray(final.charts))}"
    )
    out(f"  time      {elapsed:.1f} s")


def _summary_record(pair_specs, plan, files: dict, elapsed: float) -> dict:
    import numpy as np

    rec = dict(plan.summary())
    final = plan.trajectory.final
    rec.update(
        obj1=pair_specs[0],
        obj2=pair_specs[1],
        p0={
            "coords": np.asarray(plan.p0.coords).tolist(),
            "charts": np.asarray(plan.p0.charts).tolist(),
        },
        pf={
            "coords": np.asarray(plan.pf.coords).tolist(),
            "charts": np.asarray(plan.pf.charts).tolist(),
        },
        final={
            "coords": np.asarray(final.coords).tolist(),
            "charts": np.asarray(final.charts).tolist(),
        },
        files=files,
        wall_time_s=round(elapsed, 3),
    )
    return rec


def _pictures(pair, plan, out: Path, name: str, *, gif: bool) -> dict:
    files = {}
    try:
        from .. import _viz as viz

        plt = viz._pyplot()
    except ImportError as e:
        _note(f"jaxroll: warning: no pictures: {e}")
        return files
    png = out / f"{name}.png"
    fig = viz.plan_figure(pair, plan, path=png)
    plt.close(fig)
    files["picture"] = str(png)
    if gif:
        path = out / f"{name}.gif"
        fig = viz.animate(pair, plan, path, frames=30, fps=10)
        plt.close(fig)
        files["animation"] = str(path)
    return files


def _run_plan(
    pair,
    pair_specs,
    p0,
    pf,
    options: dict,
    out: Path,
    name: str,
    *,
    as_json: bool,
    gif: bool,
    picture: bool,
    fmt: str,
    heading: str,
) -> int:
    import jaxroll as jr

    quiet = as_json
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CLIError(f"--out: cannot create {str(out)!r}: {e.strerror}") from None
    say = (lambda m: _note(m)) if quiet else (lambda m: _say(m))
    say(heading)
    say(f"  start     p0 = {_fmt_vec(p0.coords)}")
    say(f"  target    pf = {_fmt_vec(pf.coords)}")
    _note("planning (the first run compiles, about a minute; later runs use the cache)")
    t0 = time.perf_counter()
    try:
        plan = jr.plan(pair, p0, pf, **options)
        float(plan.error)
    except (ValueError, TypeError) as e:
        raise CLIError(str(e)) from None
    elapsed = time.perf_counter() - t0
    _print_plan(pair, plan, elapsed, say)
    files = {}
    plan_path = out / f"{name}.{fmt}"
    if plan.status != "unreachable":
        try:
            plan.save(plan_path)
        except OSError as e:
            raise CLIError(
                f"cannot write {plan_path}: {e.strerror}", EXIT_FAILED
            ) from None
        files["plan"] = str(plan_path)
        if picture:
            files.update(_pictures(pair, plan, out, name, gif=gif))
    for kind, path in files.items():
        what = {
            "plan": "the plan; load it with jr.load_plan",
            "picture": "trace on obj2, contact curve on obj1, psi and inputs",
            "animation": "the rolling body",
        }[kind]
        say(f"wrote {path}  ({what})")
    if as_json:
        print(json.dumps(_summary_record(pair_specs, plan, files, elapsed)), flush=True)
    if plan.status == "unreachable":
        raise CLIError(
            f"the target is not reachable from the start: {plan.message}", EXIT_FAILED
        )
    if plan.status != "converged":
        raise CLIError(
            f"planning failed: {plan.message} (error {float(plan.error):.2e})",
            EXIT_FAILED,
        )
    return 0


def cmd_plan(args) -> int:
    data: dict = {}
    if args.file:
        data = read_config_file(args.file)
    spec1 = args.obj1 if args.obj1 is not None else data.get("obj1")
    spec2 = args.obj2 if args.obj2 is not None else data.get("obj2", "plane")
    if spec1 is None:
        raise CLIError("plan: give --obj1 (e.g. --obj1 sphere:radius=1) or --file.")
    pf_text = args.pf if args.pf is not None else data.get("pf")
    if pf_text is None:
        raise CLIError("plan: give the target --pf u1,v1,u2,v2,psi (or pf in --file).")
    p0_text = args.p0 if args.p0 is not None else data.get("p0")
    pair = make_pair(spec1, spec2)
    if p0_text is None:
        p0_text = [0.0] * pair.dim
    p0 = make_config(
        pair,
        p0_text,
        args.charts0 if args.charts0 is not None else data.get("charts0"),
        "--p0",
    )
    pf = make_config(
        pair,
        pf_text,
        args.chartsf if args.chartsf is not None else data.get("chartsf"),
        "--pf",
    )
    options = dict(data.get("options", {}))
    for key in ("seed", "restarts"):
        v = getattr(args, key)
        if v is not None:
            options[key] = v
    if args.tol is not None:
        options["tol"] = args.tol
    for key in ("region1", "region2"):
        text = getattr(args, key, None) or data.get(key)
        if text:
            options[key] = parse_region(text, f"--{key}")
    if getattr(args, "shorten", False) or data.get("shorten"):
        options["objective"] = "length"
    name = args.name or data.get("name") or "plan"
    out = Path(args.out or data.get("out") or ".")
    return _run_plan(
        pair,
        (spec_text(spec1), spec_text(spec2)),
        p0,
        pf,
        options,
        out,
        name,
        as_json=args.json,
        gif=args.gif,
        picture=not args.no_picture,
        fmt=args.format,
        heading=f"jaxroll plan: {spec_text(spec1)} rolling on {spec_text(spec2)}",
    )
