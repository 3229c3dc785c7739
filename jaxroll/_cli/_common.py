"""What every command shares: errors, the JAX set-up, numbers, surfaces, configurations
and configuration files."""

import ast
import importlib.util
import json
import math
import operator
import os
import re
import sys
from pathlib import Path
from typing import Any

EXIT_FAILED = 1
EXIT_USAGE = 2


class CLIError(Exception):
    """An error reported as one line on stderr with exit code `code`."""

    def __init__(self, message: str, code: int = EXIT_USAGE):
        super().__init__(message)
        self.code = code


# ------------------------------------------------------------------ set-up


def cache_dir() -> str | None:
    """Where the CLI keeps JAX's persistent compilation cache (None: off): the
    folder of `jr.enable_compilation_cache()`, unless `$JAXROLL_CACHE_DIR` is `off`
    (or `0`, `none`, `no`, empty)."""
    from .._cache import default_cache_dir

    env = os.environ.get("JAXROLL_CACHE_DIR")
    if env is not None and env.strip().lower() in ("", "0", "off", "none", "no"):
        return None
    return default_cache_dir()


def configure_jax(use_cache: bool = True) -> None:
    """float64, and JAX's persistent compilation cache through
    `jr.enable_compilation_cache` (what a library user does too: see the README)."""
    import jax

    from .._cache import enable_compilation_cache

    jax.config.update("jax_enable_x64", True)
    directory = cache_dir() if use_cache else None
    if directory is not None:
        try:
            enable_compilation_cache(directory)
        except OSError:
            return  # a read-only home: run without the cache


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
