"""The `jaxroll` command line (also `python -m jaxroll`).

    jaxroll demo                       plan a unit ball on the plane, save a picture
    jaxroll plan --obj1 ... --pf ...   plan between two configurations of any pair
    jaxroll rank --obj1 ... --obj2 ... controllability report (Algorithm 3.1)
    jaxroll holonomy --radius 0.5      delta psi of a small loop (Proposition 4.2)
    jaxroll bench [--quick]            run bench/ and print its table

Every error is one line on stderr and a non-zero exit code (2: bad arguments or
input files, 1: the computation failed, e.g. an unreachable target). Set
`JAXROLL_DEBUG=1` for the full traceback.

JAX's persistent compilation cache is on (in `$JAXROLL_CACHE_DIR`, default
`~/.cache/jaxroll/jax`; `--no-cache` or `JAXROLL_CACHE_DIR=off` turns it off), so only
the first run of a command pays for compilation.
"""

import argparse
import ast
import importlib.util
import json
import math
import operator
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

EXIT_FAILED = 1
EXIT_USAGE = 2

DEMO_P0 = (0.0, 0.0, 0.0, 0.0, 0.0)
DEMO_PF = (0.5, 1.0, 2.0, -1.0, 0.3)


class CLIError(Exception):
    """An error reported as one line on stderr with exit code `code`."""

    def __init__(self, message: str, code: int = EXIT_USAGE):
        super().__init__(message)
        self.code = code


# ------------------------------------------------------------------ set-up


def cache_dir() -> str | None:
    """Where the CLI keeps JAX's persistent compilation cache (None: off)."""
    env = os.environ.get("JAXROLL_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "none", "no") else env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(
        os.path.expanduser("~"), ".cache"
    )
    return os.path.join(base, "jaxroll", "jax")


def configure_jax(use_cache: bool = True) -> None:
    """float64, and JAX's persistent compilation cache (what a library user can do
    too: see the README)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    directory = cache_dir() if use_cache else None
    if directory is not None and "EQX_ON_ERROR" not in os.environ:
        # JAX does not cache executables with host callbacks, and equinox's runtime
        # checks (in every diffrax solve) are host callbacks unless EQX_ON_ERROR=nan.
        # The command never relies on them raising: it validates its inputs first and
        # reads the result codes of lifts and plans (throw=False). Setting the
        # environment variable now is too late (equinox read it on import), so set
        # the value it was read into.
        try:
            import equinox._errors as eqx_errors

            if getattr(eqx_errors, "EQX_ON_ERROR", None) == "raise":
                eqx_errors.EQX_ON_ERROR = "nan"
        except ImportError:
            pass
    if directory is not None:
        try:
            os.makedirs(directory, exist_ok=True)
        except OSError:
            return  # a read-only home: run without the cache
        jax.config.update("jax_compilation_cache_dir", directory)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def _say(msg: str = "", *, quiet: bool = False) -> None:
    """Human-readable output: stdout, or stderr when stdout carries JSON."""
    if not quiet:
        print(msg, flush=True)


def _note(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ---------------------------------------------------------------- numbers


_BINOPS = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}
_NAMES = {"pi": math.pi, "tau": math.tau, "e": math.e}


def _eval_number(node):
    if isinstance(node, ast.Expression):
        return _eval_number(node.body)
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
        return float(node.value)
    if isinstance(node, ast.Name) and node.id in _NAMES:
        return _NAMES[node.id]
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _eval_number(node.operand)
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        return _BINOPS[type(node.op)](_eval_number(node.left), _eval_number(node.right))
    raise ValueError


def number(text: Any, what: str) -> float:
    """A float from a number or a small expression (`pi/2`, `-0.3`, `2*pi/3`)."""
    if isinstance(text, bool):
        raise CLIError(f"{what}: expected a number, got {text!r}.")
    if isinstance(text, (int, float)):
        value = float(text)
    else:
        s = str(text).strip()
        try:
            value = _eval_number(ast.parse(s, mode="eval"))
        except (SyntaxError, ValueError, ZeroDivisionError, OverflowError, TypeError):
            raise CLIError(
                f"{what}: expected a number (e.g. 0.5, -1e-3, pi/2), got {s!r}."
            ) from None
    if not math.isfinite(value):
        raise CLIError(f"{what}: expected a finite number, got {text!r}.")
    return value


def numbers(text: Any, what: str, count: int | None = None) -> list[float]:
    """A list of floats from `"a,b,c"` (or a list, from a config file)."""
    if isinstance(text, (list, tuple)):
        items = list(text)
    else:
        s = str(text).strip().strip("()[]")
        items = [x for x in re.split(r"[,\s]+", s) if x] if s else []
    values = [number(x, what) for x in items]
    if count is not None and len(values) != count:
        raise CLIError(f"{what}: expected {count} numbers, got {len(values)}.")
    return values


def _ints(text: Any, what: str, count: int) -> list[int]:
    vals = numbers(text, what, count)
    if any(v != int(v) or v < 0 for v in vals):
        raise CLIError(f"{what}: expected {count} chart indices (0, 1, ...).")
    return [int(v) for v in vals]


# --------------------------------------------------------------- surfaces


# name -> (constructor name in jaxroll, parameters with defaults, description)
SURFACES: dict[str, tuple[str, dict[str, float], str]] = {
    "sphere": ("Sphere", {"radius": 1.0}, "ball of the given radius"),
    "ellipsoid": ("Ellipsoid", {"a": 1.0, "b": 1.0, "c": 1.0}, "semi-axes a, b, c"),
    "football": ("Ellipsoid", {"c": 2.0}, "x^2 + y^2 + z^2/c^2 = 1 (Example 2.2)"),
    "plane": ("Plane", {}, "the plane z = 0"),
    "torus": (
        "Torus",
        {"R": 2.0, "r": 1.0},
        "tube radius r around a circle of radius R",
    ),
    "cylinder": ("Cylinder", {"radius": 1.0}, "infinite circular cylinder"),
    "disk": ("Disk", {"radius": 1.0}, "upright disk, obj1 on a plane (Example 2.5)"),
}

SURFACE_HELP = (
    "Surfaces are given as NAME or NAME:key=value,key=value: "
    + "; ".join(
        f"{n}" + (":" + ",".join(f"{k}={v:g}" for k, v in p.items()) if p else "")
        for n, (_, p, _) in SURFACES.items()
    )
    + ". Or FILE.py:NAME for a surface defined in your own Python file (a jaxroll "
    "surface, or a function of no arguments returning one)."
)


def _build_surface(name: str, params: dict[str, Any], what: str = "surface"):
    import jaxroll as jr

    cls_name, defaults, _ = SURFACES[name]
    kwargs = dict(defaults)
    kwargs.update(params)
    if name == "football":
        kwargs = {"a": 1.0, "b": 1.0, "c": kwargs["c"]}
    cls = getattr(jr, cls_name)
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as e:
        raise CLIError(f"{what}: {e}") from None


def parse_spec(spec: Any, what: str = "surface") -> tuple[str, dict[str, Any]]:
    """`"name:key=val,key=val"` (or a config-file table `{type = name, key = val}`)
    -> `(name, params)` with params checked against the name's parameters."""
    if isinstance(spec, dict):
        spec = dict(spec)
        name = spec.pop("type", spec.pop("name", None))
        if not isinstance(name, str):
            raise CLIError(
                f"{what}: a surface table needs a 'type' (e.g. type = \"sphere\")."
            )
        raw = list(spec.items())
    elif isinstance(spec, str):
        text = spec.strip()
        name, _, rest = text.partition(":")
        raw = []
        for item in filter(None, (x.strip() for x in rest.split(","))):
            key, eq, val = item.partition("=")
            if not eq or not key.strip():
                raise CLIError(
                    f"{what}: malformed parameter {item!r} in {text!r}; write "
                    "key=value (e.g. sphere:radius=2)."
                )
            raw.append((key.strip(), val.strip()))
    else:
        raise CLIError(
            f"{what}: expected a surface such as 'sphere:radius=1', got {spec!r}."
        )
    name = name.strip().lower()
    if name not in SURFACES:
        known = ", ".join(SURFACES)
        raise CLIError(
            f"{what}: unknown surface {name!r} (known: {known}; or FILE.py:NAME)."
        )
    allowed = SURFACES[name][1]
    params = {}
    for key, val in raw:
        if key not in allowed:
            expected = ", ".join(allowed) if allowed else "no parameters"
            raise CLIError(
                f"{what}: unknown parameter {key!r} for {name} (expected: {expected})."
            )
        params[key] = number(val, f"{what}: parameter {key} of {name}")
    return name, params


def _is_file_spec(spec: Any) -> bool:
    return isinstance(spec, str) and (spec.strip().endswith(".py") or ".py:" in spec)


def _load_file_surface(spec: str, what: str):
    import jaxroll as jr

    text = spec.strip()
    if text.endswith(".py"):
        path, attr = text, None
    else:
        path, _, attr = text.rpartition(":")
        attr = attr.strip() or None
    file = Path(path).expanduser()
    if not file.is_file():
        raise CLIError(f"{what}: surface file {path!r} not found.")
    mod_name = "jaxroll_user_" + re.sub(r"\W", "_", file.stem)
    module_spec = importlib.util.spec_from_file_location(mod_name, file)
    if module_spec is None or module_spec.loader is None:
        raise CLIError(f"{what}: cannot load {path!r} as a Python file.")
    module = importlib.util.module_from_spec(module_spec)
    try:
        module_spec.loader.exec_module(module)
    except Exception as e:  # noqa: BLE001 - the user's code: report it in one line
        raise CLIError(
            f"{what}: error while running {path}: {type(e).__name__}: {e}"
        ) from None
    kinds = (jr.AbstractSurface, jr.Disk)
    found = {
        k: v
        for k, v in vars(module).items()
        if not k.startswith("_") and isinstance(v, kinds)
    }
    if attr is None:
        if len(found) != 1:
            names = ", ".join(sorted(found)) or "none"
            raise CLIError(
                f"{what}: {path} defines {len(found)} surfaces ({names}); name one as "
                f"{path}:NAME."
            )
        attr = next(iter(found))
    if not hasattr(module, attr):
        names = ", ".join(sorted(found)) or "none"
        raise CLIError(
            f"{what}: {path} has no name {attr!r} (surfaces there: {names})."
        )
    obj = getattr(module, attr)
    if not isinstance(obj, kinds) and callable(obj):
        try:
            obj = obj()
        except Exception as e:  # noqa: BLE001
            raise CLIError(
                f"{what}: {path}:{attr}() failed: {type(e).__name__}: {e}"
            ) from None
    if not isinstance(obj, kinds):
        raise CLIError(
            f"{what}: {path}:{attr} is a {type(obj).__name__}, not a jaxroll surface "
            "(e.g. jr.ParametricSurface(...))."
        )
    return obj


def make_surface(spec: Any, what: str = "surface", params: dict | None = None):
    """A jaxroll surface from a spec string, a config table or a file spec."""
    if _is_file_spec(spec):
        if params:
            raise CLIError(
                f"{what}: parameters cannot be swept for a surface from a file."
            )
        return _load_file_surface(spec, what)
    name, p = parse_spec(spec, what)
    if params:
        p = {**p, **params}
    return _build_surface(name, p, what)


def spec_text(spec: Any) -> str:
    if isinstance(spec, dict):
        d = dict(spec)
        name = d.pop("type", d.pop("name", "?"))
        return name + (":" + ",".join(f"{k}={v}" for k, v in d.items()) if d else "")
    return str(spec)


def make_pair(spec1: Any, spec2: Any):
    import jaxroll as jr

    obj1 = make_surface(spec1, "--obj1")
    obj2 = make_surface(spec2, "--obj2")
    if isinstance(obj2, jr.Disk):
        raise CLIError("--obj2: the disk can only be obj1 (it rolls on a plane).")
    try:
        return jr.ContactPair(obj1, obj2)
    except (ValueError, TypeError) as e:
        raise CLIError(str(e)) from None


# ------------------------------------------------------------ config files


_FILE_KEYS = {
    "obj1",
    "obj2",
    "p0",
    "pf",
    "charts0",
    "chartsf",
    "name",
    "out",
    "options",
}
_OPTION_KEYS = {
    "seed": int,
    "restarts": int,
    "n_vertices": int,
    "n_save": int,
    "max_steps": int,
    "tol": float,
    "rtol": float,
    "atol": float,
}


def read_config_file(path: str) -> dict:
    """A plan configuration from a JSON or TOML file (see `jaxroll plan --help`)."""
    file = Path(path).expanduser()
    if not file.is_file():
        raise CLIError(f"--file: {path!r} not found.")
    suffix = file.suffix.lower()
    try:
        text = file.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise CLIError(f"{path}: cannot read: {e}") from None
    if suffix == ".toml":
        import tomllib

        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise CLIError(f"{path}: not valid TOML: {e}.") from None
    elif suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise CLIError(f"{path}: not valid JSON: {e}.") from None
    else:
        raise CLIError(f"{path}: expected a .json or .toml file.")
    if not isinstance(data, dict):
        raise CLIError(f"{path}: expected a table of keys (obj1, obj2, p0, pf, ...).")
    unknown = sorted(set(data) - _FILE_KEYS)
    if unknown:
        raise CLIError(
            f"{path}: unknown key {unknown[0]!r} (expected: "
            f"{', '.join(sorted(_FILE_KEYS))})."
        )
    for key in ("p0", "pf"):
        v = data.get(key)
        if isinstance(v, dict):
            extra = sorted(set(v) - {"coords", "charts"})
            if extra or "coords" not in v:
                raise CLIError(
                    f"{path}: {key} must be a list of numbers or a table "
                    "with 'coords' (and 'charts')."
                )
            data[key] = v["coords"]
            if "charts" in v:
                data["charts0" if key == "p0" else "chartsf"] = v["charts"]
        elif v is not None and not isinstance(v, (list, str)):
            raise CLIError(f"{path}: {key} must be a list of numbers, got {v!r}.")
    opts = data.get("options", {})
    if not isinstance(opts, dict):
        raise CLIError(f"{path}: 'options' must be a table.")
    for k, v in opts.items():
        if k not in _OPTION_KEYS:
            raise CLIError(
                f"{path}: unknown option {k!r} (expected: {', '.join(sorted(_OPTION_KEYS))})."
            )
        kind = _OPTION_KEYS[k]
        if (
            isinstance(v, bool)
            or not isinstance(v, (int, float))
            or (kind is int and v != int(v))
        ):
            raise CLIError(
                f"{path}: option {k} must be {'an integer' if kind is int else 'a number'}, got {v!r}."
            )
        opts[k] = kind(v)
    data["options"] = opts
    for key in ("obj1", "obj2"):
        if key in data and not isinstance(data[key], (str, dict)):
            raise CLIError(
                f'{path}: {key} must be a surface such as "sphere:radius=1".'
            )
    return data


# ---------------------------------------------------------------- configs


def make_config(pair, coords_text, charts_text, what: str):
    import jaxroll as jr

    coords = numbers(coords_text, what, pair.dim)
    charts = [0, 0] if charts_text is None else _ints(charts_text, f"{what} charts", 2)
    for c, obj, label in (
        (charts[0], pair.obj1, "obj1"),
        (charts[1], pair.obj2, "obj2"),
    ):
        n = getattr(obj, "num_charts", 1)
        if c >= n:
            raise CLIError(
                f"{what}: chart {c} of {label} does not exist (charts 0..{n - 1})."
            )
    return jr.Config(coords, charts)


def _fmt_vec(v) -> str:
    import numpy as np

    return "(" + ", ".join(f"{float(x):.6g}" for x in np.asarray(v).reshape(-1)) + ")"


# ------------------------------------------------------------------ plans


def _segment_lengths(pair, plan) -> list[float]:
    import numpy as np

    from ._viz import _curve_samples, _surface_length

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
        from . import _viz as viz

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


def cmd_demo(args) -> int:
    import jaxroll as jr

    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    p0, pf = jr.Config(DEMO_P0), jr.Config(DEMO_PF)
    return _run_plan(
        pair,
        ("sphere:radius=1", "plane"),
        p0,
        pf,
        {},
        Path(args.out or "."),
        "jaxroll-demo",
        as_json=args.json,
        gif=args.gif,
        picture=not args.no_picture,
        fmt="json",
        heading="jaxroll demo: a unit ball rolling on the plane, from p0 to pf "
        "(Li & Canny 1990, Algorithm 4.1)",
    )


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
    """`jr.rank_sweep` in chunks (for the progress bar), then each interior minimum
    of the measure zoomed into by `jr.rank_sweep`'s refinement."""
    import jax.numpy as jnp
    import numpy as np

    import jaxroll as jr

    from ._progress import Progress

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
    opts = dict(depth=depth, num_samples=args.samples, seed=args.seed)
    size = 8
    ranks, measure = [], []
    t0 = time.perf_counter()
    with Progress(len(values), f"sweep {body}.{key}", "pairs") as bar:
        for i in range(0, len(values), size):
            vs = values[i : i + size]
            pad = np.concatenate([vs, np.full(size - len(vs), vs[-1])])
            rep = jr.rank_sweep(family, pad, refine=False, **opts)
            ranks.append(np.asarray(rep.generic_ranks)[: len(vs)])
            measure.append(np.asarray(rep.measure)[: len(vs)])
            bar.update(len(vs))
    ranks, measure = np.concatenate(ranks), np.concatenate(measure)
    top = int(ranks.max())
    drops = [(float(values[i]), int(ranks[i])) for i in np.nonzero(ranks < top)[0]]
    for i in range(1, len(values) - 1):
        m = measure
        if ranks[i] == top and m[i] <= m[i - 1] and m[i] <= m[i + 1]:
            rep = jr.rank_sweep(
                family, np.linspace(values[i - 1], values[i + 1], 5), **opts
            )
            for p, r in zip(rep.drop_params, rep.drop_ranks, strict=True):
                drops.append((float(p), int(r)))
    drops = sorted(set((round(p, 9), r) for p, r in drops))
    elapsed = time.perf_counter() - t0
    files = {}
    if not args.no_picture:
        try:
            from . import _viz as viz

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


# ---------------------------------------------------------------- holonomy


def _holonomy_loop(pair, q0, chart: int, radius: float, clockwise: bool):
    """The loop on obj1 and its name: a geodesic circle of radius `radius` on a
    sphere, else the chart-coordinate ellipse `q0 + radius M^-1 (cos a, sin a)` (a
    circle of geodesic radius `radius` to first order). Counter-clockwise seen from
    outside unless `clockwise`."""
    import jax.numpy as jnp

    import jaxroll as jr
    from jaxroll import curves

    obj1 = pair.obj1
    # Counter-clockwise in (u, v) is counter-clockwise seen from outside in a chart
    # whose f_u x f_v points outward (orientation +1).
    sign = (-1.0 if clockwise else 1.0) * obj1.orientation(chart)
    q0 = jnp.asarray(q0)
    g = jr.geometry(obj1, q0, chart)
    if isinstance(obj1, jr.Sphere):
        rho = obj1.radius
        centre, ex, ey = g.point / rho, g.x, g.y

        def fn(t):
            a = sign * 2 * jnp.pi * t
            d = jnp.cos(a) * ex + jnp.sin(a) * ey
            x = rho * (jnp.cos(radius / rho) * centre + jnp.sin(radius / rho) * d)
            return obj1.inverse(x, chart)

        return curves.UserCurve(fn), "geodesic circle"
    Minv = jnp.linalg.inv(g.metric)

    def fn(t):
        a = sign * 2 * jnp.pi * t
        return q0 + radius * (Minv @ jnp.stack([jnp.cos(a), jnp.sin(a)]))

    return curves.UserCurve(fn), "chart ellipse (a geodesic circle to first order)"


def cmd_holonomy(args) -> int:
    import jax.numpy as jnp
    import numpy as np

    import jaxroll as jr

    from ._misc import wrap_angle

    pair = make_pair(args.obj1, args.obj2)
    if pair.is_disk:
        raise CLIError("holonomy: needs a surface for obj1 (not the disk).")
    if not args.radius > 0:
        raise CLIError("holonomy: --radius must be positive.")
    at = numbers(args.at, "--at", 2) if args.at is not None else [0.0, 0.0]
    u2 = numbers(args.u2, "--u2", 2) if args.u2 is not None else [0.0, 0.0]
    chart = args.chart
    if not 0 <= chart < pair.obj1.num_charts:
        raise CLIError(f"holonomy: obj1 has charts 0..{pair.obj1.num_charts - 1}.")
    if pair.obj2.num_charts > 1 or not isinstance(pair.obj2, jr.Plane):
        u2_ok = bool(pair.obj2.in_domain(jnp.asarray(u2), 0))
        if not u2_ok:
            raise CLIError("--u2: outside chart 0 of obj2.")
    q0 = np.asarray(at, dtype=float)
    if not bool(pair.obj1.in_domain(jnp.asarray(q0), chart)):
        raise CLIError(f"--at: the centre is outside chart {chart} of obj1.")
    loop, kind = _holonomy_loop(pair, q0, chart, args.radius, args.clockwise)
    start = np.asarray(loop(jnp.zeros(())))
    p0 = jr.Config(np.concatenate([start, u2, [args.psi]]), (chart, 0))
    if int(pair.status(p0)) != 0 or not np.all(np.isfinite(start)):
        raise CLIError(
            "holonomy: the loop starts at an invalid contact point (a singular chart "
            "or singular relative curvature); move --at or change --radius."
        )
    t0 = time.perf_counter()
    traj = jr.lift(pair, p0, loop, on="obj1", n_save=2, throw=False)
    if traj.result != jr.RESULTS.successful:
        raise CLIError(
            f"holonomy: the lift failed: {jr.RESULTS[traj.result]}", EXIT_FAILED
        )
    final = jr.rechart(pair, traj.final, p0.charts)
    dpsi = float(wrap_angle(final.psi - p0.psi))
    gap = float(np.linalg.norm(np.asarray(final.u2) - np.asarray(p0.u2)))
    flat = isinstance(pair.obj2, jr.Plane)
    record = {
        "obj1": spec_text(args.obj1),
        "obj2": spec_text(args.obj2),
        "loop": kind,
        "radius": args.radius,
        "center": [float(x) for x in at],
        "chart": chart,
        "clockwise": bool(args.clockwise),
        "delta_psi": dpsi,
        "trace_gap": gap,
        "rolled_length": float(traj.rolled_length),
    }
    if flat:
        integral = float(jr.curvature_integral(pair.obj1, loop, chart, center=q0))
        record["gauss_bonnet"] = float(wrap_angle(jnp.asarray(-integral)))
        record["difference"] = float(wrap_angle(jnp.asarray(dpsi + integral)))
        if isinstance(pair.obj1, jr.Sphere):
            rho = float(pair.obj1.radius)
            closed = -2 * math.pi * (1 - math.cos(args.radius / rho))
            closed = -closed if args.clockwise else closed
            record["closed_form"] = float(wrap_angle(jnp.asarray(closed)))
    record["wall_time_s"] = round(time.perf_counter() - t0, 3)
    if args.json:
        print(json.dumps(record), flush=True)
        return 0
    turn = "clockwise" if args.clockwise else "counter-clockwise"
    print(f"pair         {spec_text(args.obj1)} rolling on {spec_text(args.obj2)}")
    print(
        f"loop         {kind} of radius {args.radius:g} on obj1 about u1 = "
        f"{_fmt_vec(at)} (chart {chart}), {turn} seen from outside"
    )
    print(f"delta psi    {dpsi:+.9f}  (the lift of the loop)")
    if flat:
        print(
            f"-iint k dA   {record['gauss_bonnet']:+.9f}  (Proposition 4.2, "
            "Gauss-Bonnet, by quadrature)"
        )
        if "closed_form" in record:
            print(
                f"closed form  {record['closed_form']:+.9f}  (-2 pi (1 - cos(r/rho)))"
            )
        print(f"difference   {record['difference']:+.2e}")
    else:
        print(
            "note         obj2 is curved, so Proposition 4.2 (delta psi = -iint k dA, "
            "obj2 flat) does not apply; no comparison."
        )
    print(
        f"trace gap    {gap:.6f}  (the trace on obj2 of this closed loop on obj1 "
        "does not close)"
    )
    return 0


# ------------------------------------------------------------------ bench


def find_bench_dir(given: str | None) -> Path:
    if given:
        d = Path(given)
        if not d.is_dir():
            raise CLIError(f"bench: {given!r} is not a folder.")
        return d
    for d in (Path.cwd() / "bench", Path(__file__).resolve().parent.parent / "bench"):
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
    from ._progress import Progress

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
        with Progress(len(scripts), "benchmarks", "scripts", enabled=True) as bar:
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


# ------------------------------------------------------------------ parser


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (raised, so `main` reports them)."""

    def error(self, message):
        where = self.prog.removeprefix("jaxroll").strip()
        raise CLIError(
            (f"{where}: " if where else "") + f"{message} (see '{self.prog} --help')"
        )


_NUMERIC_OPTIONS = ("--p0", "--pf", "--at", "--u2", "--charts0", "--chartsf", "--psi")


def _merge_negative_values(argv: list[str]) -> list[str]:
    """`--p0 -1,0,0,0,0` -> `--p0=-1,0,0,0,0` (argparse would read `-1,...` as an
    option)."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if (
            a in _NUMERIC_OPTIONS
            and i + 1 < len(argv)
            and re.match(r"-(\d|\.\d|pi|tau|e\b)", argv[i + 1])
        ):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _add_common(p, *, pictures: bool = True, out: bool = True) -> None:
    p.add_argument(
        "--json",
        action="store_true",
        help="print the result as one JSON object on stdout (messages go to stderr)",
    )
    if out:
        p.add_argument(
            "--out",
            metavar="DIR",
            default=None,
            help="folder for the files written (default: the current one)",
        )
    if pictures:
        p.add_argument("--no-picture", action="store_true", help="write no pictures")


_PLAN_EPILOG = """\
Configurations are u1,v1,u2,v2,psi (u1,u2,v2,psi for the disk): the contact point
on obj1 and on obj2 in their charts and the contact angle; numbers or expressions
such as pi/2. Example:

  jaxroll plan --obj1 sphere:radius=1 --obj2 plane --pf 0.5,1,2,-1,0.3

A --file holds the same settings (flags override it), in TOML:

  obj1 = "ellipsoid:a=1,b=0.8,c=1.3"     # or [obj1] type = "ellipsoid" a = 1 ...
  obj2 = "plane"
  p0 = [0, 0, 0, 0, 0]
  pf = [0.3, 0.2, 1.0, -0.5, 0.2]
  charts0 = [0, 0]                       # optional, also chartsf, name, out
  [options]                              # optional
  seed = 0                               # also restarts, n_vertices, n_save,
                                         # max_steps, tol, rtol, atol

or the same keys in JSON. Exit code 1 if the target is unreachable or planning
fails, 2 for bad arguments or files.
"""


def _wrap(text: str) -> str:
    import textwrap

    return textwrap.fill(" ".join(text.split()), 79)


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _Parser(
        prog="jaxroll",
        description="Kinematics and planning of two rigid bodies in rolling contact "
        "(Li & Canny 1990), in JAX.",
        epilog="Start with 'jaxroll demo'. Each command has --help. Exit codes: 0 ok, "
        "1 the computation failed (e.g. unreachable target), 2 bad arguments or input.",
    )
    parser.add_argument("--version", action="version", version=f"jaxroll {__version__}")
    parser.add_argument(
        "--no-cache",
        action="store_true",
        help="do not use JAX's persistent compilation cache",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    demo = sub.add_parser(
        "demo",
        help="plan a unit ball rolling on a plane; write a picture and the plan",
        description="Plan a unit ball rolling on the plane from p0 = "
        f"{DEMO_P0} to pf = {DEMO_PF} (configurations (u1, v1, u2, v2, psi): contact "
        "point on the ball in its chart, contact point on the plane, contact angle) "
        "with Algorithm 4.1; print a summary and write jaxroll-demo.png (the picture) "
        "and jaxroll-demo.json (the plan; jr.load_plan reads it).",
    )
    demo.add_argument(
        "--gif", action="store_true", help="also write an animation (GIF)"
    )
    _add_common(demo)
    demo.set_defaults(func=cmd_demo)

    plan = sub.add_parser(
        "plan",
        help="plan a rolling motion between two configurations",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=_wrap(
            "Plan a rolling path of obj1 on obj2 from --p0 to --pf (jr.plan) and "
            "write the plan (NAME.json) and a picture (NAME.png). " + SURFACE_HELP
        ),
        epilog=_PLAN_EPILOG,
    )
    plan.add_argument(
        "--obj1", metavar="SURFACE", help="the rolling body, e.g. sphere:radius=1"
    )
    plan.add_argument(
        "--obj2", metavar="SURFACE", help="the body rolled on (default: plane)"
    )
    plan.add_argument(
        "--p0", metavar="CONFIG", help="start configuration (default: all 0)"
    )
    plan.add_argument("--pf", metavar="CONFIG", help="target configuration")
    plan.add_argument("--charts0", metavar="C1,C2", help="charts of p0 (default 0,0)")
    plan.add_argument("--chartsf", metavar="C1,C2", help="charts of pf (default 0,0)")
    plan.add_argument(
        "--file", metavar="CONFIG.toml|.json", help="read the settings from a file"
    )
    plan.add_argument("--name", help="base name of the files written (default: plan)")
    plan.add_argument(
        "--format",
        choices=("json", "npz"),
        default="json",
        help="plan file format (default json)",
    )
    plan.add_argument("--seed", type=int, help="seed of the random restarts")
    plan.add_argument("--restarts", type=int, help="candidates refined in parallel")
    plan.add_argument("--tol", type=float, help="accepted final error")
    plan.add_argument(
        "--gif", action="store_true", help="also write an animation (GIF)"
    )
    _add_common(plan)
    plan.set_defaults(func=cmd_plan)

    rank = sub.add_parser(
        "rank",
        help="controllability report: rank of the rolling distribution",
        description="Growth vector of the rolling distribution (X1, X2 and their Lie "
        "brackets, Algorithm 3.1) at sampled configurations, and whether every "
        "configuration is reachable. With --sweep, the rank and smallest singular "
        "value over a family of pairs (and rank-map.png). " + SURFACE_HELP,
    )
    rank.add_argument(
        "--obj1",
        metavar="SURFACE",
        default="sphere:radius=1",
        help="the rolling body (default sphere:radius=1)",
    )
    rank.add_argument(
        "--obj2",
        metavar="SURFACE",
        default="plane",
        help="the body rolled on (default plane)",
    )
    rank.add_argument(
        "--at", metavar="CONFIG", help="one configuration instead of samples"
    )
    rank.add_argument("--charts", metavar="C1,C2", help="charts of --at (default 0,0)")
    rank.add_argument(
        "--samples",
        type=int,
        default=16,
        help="random configurations per pair of charts (default 16)",
    )
    rank.add_argument("--seed", type=int, default=0, help="seed of the samples")
    rank.add_argument("--depth", type=int, help="largest bracket degree (default 3)")
    rank.add_argument(
        "--sweep",
        metavar="OBJ.PARAM=START:STOP:COUNT",
        help="sweep a surface parameter, e.g. obj2.radius=0.2:3:40",
    )
    _add_common(rank)
    rank.set_defaults(func=cmd_rank)

    hol = sub.add_parser(
        "holonomy",
        help="delta psi of a small loop on obj1 (Proposition 4.2)",
        description="Roll obj1 on obj2 along a closed loop on obj1 (a circle of the "
        "given radius) and report the holonomy delta psi, compared with -iint k dA "
        "over the enclosed region (Proposition 4.2, obj2 flat) and, for a ball, the "
        "closed form -2 pi (1 - cos(r / rho)). " + SURFACE_HELP,
    )
    hol.add_argument(
        "--obj1",
        metavar="SURFACE",
        default="sphere:radius=1",
        help="the rolling body (default sphere:radius=1)",
    )
    hol.add_argument(
        "--obj2",
        metavar="SURFACE",
        default="plane",
        help="the body rolled on (default plane)",
    )
    hol.add_argument(
        "--radius",
        type=float,
        default=0.5,
        help="(geodesic) radius of the loop (default 0.5)",
    )
    hol.add_argument(
        "--at", metavar="U,V", help="centre of the loop in obj1's chart (default 0,0)"
    )
    hol.add_argument("--chart", type=int, default=0, help="obj1's chart (default 0)")
    hol.add_argument("--u2", metavar="U,V", help="start point on obj2 (default 0,0)")
    hol.add_argument(
        "--psi", type=float, default=0.0, help="start contact angle (default 0)"
    )
    hol.add_argument(
        "--clockwise", action="store_true", help="traverse the loop clockwise"
    )
    _add_common(hol, pictures=False, out=False)
    hol.set_defaults(func=cmd_holonomy)

    bench = sub.add_parser(
        "bench",
        help="run the benchmarks in bench/ and print their table",
        description="Run each bench/*.py script (from a source checkout) and print "
        "the table of bench/results/*.json (bench/make_table.py).",
    )
    bench.add_argument("names", nargs="*", metavar="NAME", help="only these benchmarks")
    bench.add_argument(
        "--quick", action="store_true", help="small sizes (a smoke test)"
    )
    bench.add_argument(
        "--dir", metavar="DIR", help="the bench folder (default: ./bench)"
    )
    bench.add_argument(
        "--table-only",
        action="store_true",
        help="print the table of the existing results, run nothing",
    )
    bench.set_defaults(func=cmd_bench)
    return parser


# -------------------------------------------------------------------- main


def _one_line(exc: BaseException) -> str:
    """The message of an exception on one line (the user-facing part of an
    equinox runtime error)."""
    text = str(exc)
    m = re.search(r"EquinoxRuntimeError: (.*?)(?:\n\s*\n|-{5,}|$)", text, re.S)
    if m:
        text = m.group(1)
    text = " ".join(text.split())
    if len(text) > 400:
        text = text[:397] + "..."
    return text or type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    """Run the `jaxroll` command with `argv` (default `sys.argv[1:]`); returns the
    exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = os.environ.get("JAXROLL_DEBUG", "") not in ("", "0")
    try:
        parser = build_parser()
        args = parser.parse_args(_merge_negative_values(argv))
        if args.command is None:
            parser.print_help()
            return EXIT_USAGE
        from ._progress import set_progress

        set_progress(True)
        configure_jax(use_cache=not args.no_cache)
        return int(args.func(args) or 0)
    except SystemExit as e:  # --help, --version
        return e.code if isinstance(e.code, int) else 0
    except CLIError as e:
        if debug:
            raise
        print(f"jaxroll: error: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        print("jaxroll: interrupted", file=sys.stderr)
        return 130
    except (ValueError, TypeError, OSError, ImportError) as e:
        if debug:
            raise
        print(f"jaxroll: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_USAGE if isinstance(e, (ValueError, TypeError)) else EXIT_FAILED
    except Exception as e:  # noqa: BLE001 - the contract: one line, no traceback
        if debug:
            raise
        print(
            f"jaxroll: error: {type(e).__name__}: {_one_line(e)} (set JAXROLL_DEBUG=1 "
            "for the traceback)",
            file=sys.stderr,
        )
        return EXIT_FAILED
    finally:
        try:
            from ._progress import set_progress

            set_progress(False)
        except ImportError:
            pass


if __name__ == "__main__":
    sys.exit(main())
