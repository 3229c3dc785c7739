"""Stored programs: jaxroll's heavy programs kept on disk as exported StableHLO, so a
fresh process skips their tracing.

JAX's persistent compilation cache (`jr.enable_compilation_cache`) stores XLA's
output, but a fresh process still traces and lowers every program before it can look
the compiled one up: for the planners' search refinements that is most of a warm
first call (about 7 s of tracing per refinement program on a 2-core CPU). With the
cache on, a program wrapped here is exported once (`jax.export`), serialized next to
the compilation cache (`<cache>/programs/`) and, in later processes, deserialized and
called instead of being traced again; its XLA compile is then found in the
compilation cache as before.

A call is stored only when it is safe to recall it in another process:

- the cache is on (`jr.enable_compilation_cache`);
- no argument is a tracer (a call inside the user's `jit`, `vmap` or `grad` runs the
  program as written, differentiable and batchable);
- every static part of the arguments (the pytree structure, its auxiliary data, the
  non-array leaves) is made of plain values: numbers, strings, tuples, and classes of
  jaxroll, JAX, NumPy and the JAX libraries jaxroll depends on. A user function or a
  user class in the arguments (an `Atlas` of user charts, an `ImplicitSurface` of a
  user function) could change between processes under the same name, so such calls
  are never stored;
- the program exports: one with a host callback (an `eqx.error_if` on a traced value)
  cannot be, and runs as written from then on.

The key of a stored program hashes the program's name, jaxroll's source files, the
versions of jax, jaxlib and the libraries, the JAX options that change programs
(`jax_enable_x64`, rank promotion, the backend), the static parts above and every
array argument's shape, dtype and weak type. Anything that cannot be stored or read
back falls back to the program as written: a stored program can make a call faster,
never different.
"""

import dataclasses
import enum
import functools
import gc
import hashlib
import importlib.metadata
import inspect
import logging
import os
import pickle
import re
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import numpy as np

from ._misc import static_int

__all__ = [
    "CPU_COMPILE",
    "ONE_SHOT_COMPILE",
    "backend_compile_options",
    "eager_program",
    "one_shot_program",
    "stored_program",
]

_SUBDIR = "programs"
_FORMAT = 1
# The libraries whose versions are part of the key, and (with jaxroll's own source,
# also in the key, and Python's builtins) the modules whose classes and values are the
# same in every process with those versions installed.
_LIBRARIES = (
    "jax",
    "jaxlib",
    "numpy",
    "equinox",
    "diffrax",
    "optimistix",
    "lineax",
    "optax",
    "flatbuffers",
)
_SAFE_MODULES = frozenset(_LIBRARIES) - {"flatbuffers"} | {"jaxroll", "builtins"}


class _Unsafe(Exception):
    """A static part that another process could not be trusted to rebuild."""


class _NotExportable(Exception):
    """A program that can never be stored (a host callback in it)."""


class _Slot:
    """Placeholder for the i-th array output in a pickled output structure."""

    __slots__ = ("i",)

    def __init__(self, i: int):
        self.i = i

    def __reduce__(self):
        return (_Slot, (self.i,))


def _store_dir() -> Path | None:
    folder = jax.config.jax_compilation_cache_dir
    if not folder:
        return None
    return Path(folder) / _SUBDIR


@functools.cache
def _environment_digest() -> str:
    """jaxroll's source files and the libraries' versions."""
    h = hashlib.sha256(f"format {_FORMAT}".encode())
    for lib in _LIBRARIES:
        try:
            h.update(f"{lib}={importlib.metadata.version(lib)};".encode())
        except importlib.metadata.PackageNotFoundError:
            h.update(f"{lib}=?;".encode())
    root = Path(__file__).resolve().parent
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _safe_module(obj) -> bool:
    module = getattr(obj, "__module__", None) or ""
    return module.split(".")[0] in _SAFE_MODULES


def _canon(x) -> str:
    """A text that names `x` the same way in every process, or `_Unsafe`."""
    if x is None or isinstance(x, (bool, int, str, bytes)):
        return repr(x)
    if isinstance(x, (float, complex)):
        return f"{type(x).__name__}({x!r})"
    if isinstance(x, enum.Enum):
        if not _safe_module(type(x)):
            raise _Unsafe(x)
        return f"{type(x).__module__}.{type(x).__qualname__}.{x.name}"
    if isinstance(x, (tuple, list)):
        inner = ",".join(_canon(y) for y in x)
        return f"{type(x).__name__}({inner})"
    if isinstance(x, frozenset):
        return "frozenset(" + ",".join(sorted(_canon(y) for y in x)) + ")"
    if isinstance(x, dict):
        items = sorted((_canon(k), _canon(v)) for k, v in x.items())
        return "dict(" + ",".join(f"{k}:{v}" for k, v in items) + ")"
    if isinstance(x, np.dtype):
        return f"dtype({x.str})"
    if isinstance(x, type):
        if not _safe_module(x) or "<locals>" in x.__qualname__:
            raise _Unsafe(x)
        return f"type({x.__module__}.{x.__qualname__})"
    if isinstance(x, np.ndarray | np.generic):
        # A NumPy array held as static data (e.g. a tuple of constants).
        arr = np.asarray(x)
        return f"ndarray({arr.dtype.str},{arr.shape},{arr.tobytes().hex()})"
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        # Static Modules (e.g. planner options) and dataclasses of plain fields.
        cls = type(x)
        if not _safe_module(cls) or "<locals>" in cls.__qualname__:
            raise _Unsafe(x)
        fields = ",".join(
            f"{f.name}={_canon(getattr(x, f.name, None))}"
            for f in dataclasses.fields(x)
        )
        return f"{cls.__module__}.{cls.__qualname__}({fields})"
    if type(x).__name__ == "_Missing" or repr(x) == "Missing":
        # equinox's sentinel for a field without a value, in Modules' aux data
        if _safe_module(type(x)):
            return "Missing"
    raise _Unsafe(x)


def _canon_treedef(treedef) -> str:
    data = treedef.node_data()
    if data is None:
        return "*"
    node_type, aux = data
    children = ",".join(_canon_treedef(c) for c in treedef.children())
    return f"{_canon(node_type)}[{_canon(aux)}]({children})"


def _is_array(x) -> bool:
    return isinstance(x, jax.Array | np.ndarray | np.generic)


class _Recall(eqx.Module):
    """One stored program ready to call: the deserialized export, compiled on first
    use, and the output structure.

    Two `jit`s of the export: `placed`, for calls whose arrays are all on the
    default device (`sharding`), which states that placement (`in_shardings`), and
    `call` for any other. A `jit` without `in_shardings` compiles once per pattern
    of committed arguments, and a stored program's outputs are committed where the
    user's fresh arrays are not: `placed` runs one program for both (and for a
    `prepare`d compile, made from fresh arrays)."""

    call: Callable = eqx.field(static=True)
    placed: Callable = eqx.field(static=True)
    sharding: Any = eqx.field(static=True)
    out_structure: Any = eqx.field(static=True)

    def program_for(self, arrays) -> Callable:
        if all(
            isinstance(a, jax.Array) and a.sharding == self.sharding for a in arrays
        ):
            return self.placed
        return self.call

    def __call__(self, arrays):
        outs = self.program_for(arrays)(*arrays)
        return jax.tree.map(
            lambda s: outs[s.i] if isinstance(s, _Slot) else s,
            self.out_structure,
            is_leaf=lambda s: isinstance(s, _Slot),
        )


_MEMORY: dict[tuple, "_Pending"] = {}  # each holds a `_Recall` or None (not stored)
_LOCK = threading.RLock()


class _Pending:
    """A `_MEMORY` entry being exported or read by one thread; others wait for it."""

    __slots__ = ("_done", "_value")

    def __init__(self):
        self._done = threading.Event()
        self._value = None

    def set(self, value) -> None:
        self._value = value
        self._done.set()

    def get(self):
        self._done.wait()
        return self._value


# ---------------------------------------------------------------- compile ahead
#
# A public call that runs several programs one after another (a planner: candidates,
# refinement, final lift) can have the later ones compiled while the earlier ones
# trace, compile and run: XLA's compile releases the GIL, so on a machine with two or
# more cores it runs beside the caller's work. Two background threads: the programs
# prepared are traced one at a time, in order (tracing is Python, under the GIL),
# and each compiles while the next one is traced.

_AHEAD_ENV = "JAXROLL_COMPILE_AHEAD"
_EXECUTOR = None
_TRACING = threading.Lock()


def compile_ahead() -> bool:
    """Whether jaxroll compiles a call's later programs in a background thread while
    the earlier ones run (`$JAXROLL_COMPILE_AHEAD`: `1`/`0`; default: on where this
    process may use two or more CPU cores). The programs and results are the same
    either way; only first calls get shorter."""
    value = os.environ.get(_AHEAD_ENV, "").strip().lower()
    if value in ("1", "on", "true", "yes"):
        return True
    if value in ("0", "off", "false", "no"):
        return False
    if value:
        raise ValueError(
            f"${_AHEAD_ENV}={os.environ[_AHEAD_ENV]!r}: expected 1 (compile "
            "a call's later programs in a background thread) or 0 (do not); unset "
            "it for the default (on with two or more CPU cores)."
        )
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return cores > 1


def _no_wait() -> None:
    return None


def _submit(task: Callable[[], None]) -> Callable[[], None]:
    global _EXECUTOR
    import concurrent.futures

    with _LOCK:
        if _EXECUTOR is None:
            # Not a daemon thread: the interpreter waits for a compile in progress at
            # exit instead of killing the thread inside XLA.
            _EXECUTOR = concurrent.futures.ThreadPoolExecutor(
                max_workers=2, thread_name_prefix="jaxroll-compile"
            )
        future = _EXECUTOR.submit(task)

    def wait() -> None:
        concurrent.futures.wait([future])

    return wait


def _write(path: Path, payload: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _recall_from(payload: bytes, compiler_options: dict | None) -> _Recall:
    record = pickle.loads(payload)
    if record.get("format") != _FORMAT:
        raise ValueError("stored program of another format")
    exported = jax.export.deserialize(bytearray(record["exported"]))
    call = jax.jit(exported.call, compiler_options=compiler_options)
    device = jax.config.jax_default_device or jax.devices()[0]
    if isinstance(device, str):  # a platform name: its first device
        device = jax.devices(device)[0]
    sharding = jax.sharding.SingleDeviceSharding(device)
    placed = call
    if exported.nr_devices == 1:
        placed = jax.jit(
            exported.call, in_shardings=sharding, compiler_options=compiler_options
        )
    return _Recall(call, placed, sharding, record["out_structure"])


def _export(fn, treedef, statics, arrays):
    """Trace and export `fn` at these arguments: returns the serialized export and the
    output structure (arrays replaced by `_Slot`s)."""
    is_array_leaf = [s is _ARRAY for s in statics]
    holder = {}

    def flat(*arrs):
        it = iter(arrs)
        leaves = [
            next(it) if a else s for a, s in zip(is_array_leaf, statics, strict=True)
        ]
        args, kwargs = jax.tree.unflatten(treedef, leaves)
        out = fn(*args, **kwargs)
        out_leaves, out_def = jax.tree.flatten(out)
        out_arrays = []
        structure_leaves = []
        for leaf in out_leaves:
            if _is_array(leaf):
                structure_leaves.append(_Slot(len(out_arrays)))
                out_arrays.append(leaf)
            else:
                structure_leaves.append(leaf)
        holder["structure"] = jax.tree.unflatten(out_def, structure_leaves)
        return tuple(out_arrays)

    specs = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=_weak(a)) for a in arrays]
    jitted = jax.jit(flat)
    # A stored program is only recalled by the same jaxlib (its version is in the
    # key), so custom calls without cross-version guarantees (LAPACK's QR, for
    # example) are safe here: allow those that export names, and try again.
    allowed = set(_KNOWN_CUSTOM_CALLS)
    for _ in range(8):
        checks = [jax.export.DisabledSafetyCheck.custom_call(t) for t in allowed]
        try:
            exported = jax.export.export(jitted, disabled_checks=checks)(*specs)
            return exported.serialize(), holder["structure"]
        except NotImplementedError as e:
            if "callback" in str(e):
                # a host callback (e.g. an `eqx.error_if` on a traced value) points
                # into this process: never stored
                raise _NotExportable(f"host callback: {e}") from None
            raise
        except ValueError as e:
            targets = set(_CUSTOM_CALL.findall(str(e))) - allowed
            if "custom calls" not in str(e) or not targets:
                raise
            if any("callback" in t for t in targets):
                # a host callback (e.g. an `eqx.error_if` on a traced value) points
                # into this process: never stored
                raise _NotExportable(f"host callback ({sorted(targets)})") from None
            allowed |= targets
    raise _NotExportable("too many custom call targets")


_CUSTOM_CALL = re.compile(r"custom_call @([\w.$-]+)")
# jaxlib's CPU LAPACK kernels, allowed from the start: each target that export names
# otherwise costs a second export (lowering again) of the whole program.
_KNOWN_CUSTOM_CALLS = frozenset(
    f"lapack_{t}{op}_ffi"
    for t in "sdcz"
    for op in (
        "geqrf", "geqp3", "orgqr", "ungqr", "ormqr", "unmqr", "getrf", "potrf",
        "gesdd", "gesvd", "syevd", "heevd", "geev", "gees", "gehrd", "sytrd",
        "hetrd", "trsm", "gtsv", "tridiagonal_solve",
    )
)  # fmt: skip


_ARRAY = object()
_LOG = logging.getLogger("jaxroll.stored")

# Why a stored program's call pauses the cyclic garbage collector. Tracing and
# lowering allocate hundreds of thousands of Python objects (a first ellipsoid plan:
# about 5·10^5 net), so the collector's gen-0 threshold (700 allocations) fires
# thousands of times, and each older-generation pass walks every live object of the
# process (JAX, jaxroll and the user's, 2-3·10^5 after `import jaxroll`). Paused
# for the call and enabled again after it, first calls took 5-13 % less (first
# ball-plane plan 3.31 -> 3.13 s, ellipsoid 14.5 -> 12.6 s, medians of 3 side by
# side, 2-core CPU); with the collector off for a whole ellipsoid plan the peak
# memory was 763 -> 773 MB: a trace leaves little cyclic garbage,
# and what it leaves is collected by the first pass after the call. A compiled
# program's run allocates next to nothing, so later calls are unaffected. The
# collector is only re-enabled by the call that paused it (nested programs and
# callers that disabled it themselves are left as they are).


def _weak(a) -> bool:
    return bool(getattr(a, "weak_type", False))


def _load_or_export(name, fn, path: Path, treedef, statics, arrays, options):
    """The `_Recall` of one call: read from `path`, else exported now and written
    there; None where the program cannot be stored (then `path.none` records it, so
    that later processes do not try to export it again)."""
    marker = path.with_suffix(".none")
    if marker.exists():
        return None
    if path.exists():
        try:
            return _recall_from(path.read_bytes(), options)
        except Exception as e:  # a file of another version, or damaged
            _LOG.debug("%s: cannot read %s: %r", name, path, e)
    try:
        exported, structure = _export(fn, treedef, statics, arrays)
        payload = pickle.dumps(
            {
                "format": _FORMAT,
                "program": name,
                "exported": bytes(exported),
                "out_structure": structure,
            }
        )
        recall = _recall_from(payload, options)
    except _NotExportable as e:
        _LOG.debug("%s: not stored: %s", name, e)
        try:
            _write(marker, f"{name}: {e}".encode())
        except OSError:
            pass
        return None
    except Exception as e:
        # e.g. a trace-time error for bad input: running as written raises it again
        _LOG.debug("%s: not stored: %r", name, e)
        return None
    try:
        _write(path, payload)
    except OSError as e:
        _LOG.debug("%s: cannot write %s: %r", name, path, e)
    return recall


# XLA's options for every jaxroll program compiled on the CPU: the classic elemental
# emitter of fused loops instead of the MLIR fusion emitters, which in jaxlib 0.10
# run a pass pipeline per fused loop and were the largest single part of a first
# call's compile (20 % of a first ellipsoid plan's process time, by perf). Measured
# in fresh processes, 2-core CPU, cache off, default -> this option, 2 rounds
# interleaved: first ellipsoid plan 16.0 / 15.9 -> 10.1 / 10.3 s (later plans 0.24
# -> 0.22 s); first `jr.controllability` 2.60 / 3.37 -> 1.90 / 2.14 s; first
# `jr.lift_many` of 256 polylines, ellipsoid-plane 9.7 / 8.1 -> 7.4 / 6.9 s and
# ball-ball 8.9 / 11.6 -> 6.5 / 9.2 s, with later runs within the noise (41 -> 39 ms,
# 38 / 32 -> 29 / 38 ms). The same operations, so the same results to rounding.
# Applied where the backend is the CPU and the jaxlib knows the option (older ones
# do not: then programs compile with XLA's defaults); only to jaxroll's own
# programs at the top level, never to the user's `jit`.
CPU_COMPILE = {"xla_cpu_use_fusion_emitters": False}
_BACKEND_OPTIONS: dict | None = None


try:  # JAX's own test for "no trace is active" (private, present since jax 0.4)
    from jax._src.core import trace_state_clean as _trace_state_clean
except ImportError:  # pragma: no cover

    def _trace_state_clean() -> bool:
        return True


def _inside_trace(leaves) -> bool:
    """Whether a call is inside another trace: a tracer among its arguments, or an
    outer `jit`/`vmap`/`grad`/`eval_shape` whose function calls a program with
    concrete arguments (constants, a pair closed over)."""
    return any(isinstance(x, jax.core.Tracer) for x in leaves) or not (
        _trace_state_clean()
    )


def backend_compile_options() -> dict:
    """The XLA options (`CPU_COMPILE` or none) that jaxroll's programs compile with on
    the default backend; probed once per process with a one-operation program."""
    global _BACKEND_OPTIONS
    if _BACKEND_OPTIONS is None:
        options = {}
        if jax.default_backend() == "cpu":
            try:
                probe = jax.jit(lambda x: x + 1, compiler_options=CPU_COMPILE)
                probe.lower(np.float32(0)).compile()
                options = dict(CPU_COMPILE)
            except Exception as e:  # an older jaxlib: "No such compile option"
                _LOG.debug("XLA options %s not used: %r", CPU_COMPILE, e)
        _BACKEND_OPTIONS = options
    return _BACKEND_OPTIONS


def stored_program(
    fn: Callable | None = None,
    *,
    compiler_options: dict | None = None,
    store: bool = True,
) -> Callable:
    """Wrap an `eqx.filter_jit`-ed jaxroll program so that, with the compilation cache
    on, it is exported and stored on its first call and recalled without tracing in
    later processes (see the module docstring for when a call is stored). The wrapper
    returns what `fn` returns, computed by the same XLA program.

    `fn` is the program without compiler options: it runs inside another trace (the
    user's `jit`, `vmap`, `grad`, and the export here), where JAX takes options on
    the outermost `jit` only. A top-level call, and the recalled program, compile
    with `compiler_options` (`one_shot_program`'s) added to the backend's
    (`backend_compile_options`). `store=False`: never stored (a program whose
    arguments hold the user's functions, or that runs in a tight loop of calls),
    compiled with the same options."""
    if fn is None:
        return functools.partial(
            stored_program, compiler_options=compiler_options, store=store
        )
    if not isinstance(fn, eqx.Module) or not hasattr(fn, "__wrapped__"):
        raise TypeError("stored_program wraps an `eqx.filter_jit`-ed function.")
    name = f"{fn.__module__}.{getattr(fn, '__qualname__', fn.__name__)}"
    own = dict(compiler_options) if compiler_options else {}
    # The program for top-level calls, with the backend's options added to `own`:
    # built at the first call, when the backend is known.
    top: dict = {}

    def top_level():
        if not top:
            options = {**backend_compile_options(), **own}
            top.update(
                program=(
                    eqx.filter_jit(fn.__wrapped__, compiler_options=options)
                    if options
                    else fn
                ),
                options=options or None,
                text=repr(sorted(options.items())) if options else "",
            )
        return top

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        # the cyclic garbage collector paused for the call: why, after `_LOG` above
        if not gc.isenabled():
            return _call(*args, **kwargs)
        gc.disable()
        try:
            return _call(*args, **kwargs)
        finally:
            gc.enable()

    def _call(*args, **kwargs):
        route = _route(args, kwargs)
        if route is None:  # inside another trace
            return fn(*args, **kwargs)
        program, recall, arrays = route
        if recall is None:  # not stored, or cannot be: run as written
            return program(*args, **kwargs)
        return recall(arrays)

    def _route(args, kwargs):
        """How a call runs: None inside another trace (then `fn` as written: it
        differs from the top-level program only in compiler options, which JAX takes
        on the outermost `jit` alone), else `(program, recall, arrays)`: the
        top-level program, the stored program (None if the call is not stored) and
        the call's array leaves as JAX arrays (None if not stored). Concurrent first
        calls with one key (a `prepare`d compile and the call) export or read the
        stored program once."""
        folder = _store_dir() if store else None
        if folder is None or jax.config.jax_disable_jit:
            if _inside_trace(jax.tree.leaves((args, kwargs))):
                return None
            return top_level()["program"], None, None
        leaves, treedef = jax.tree.flatten((args, kwargs))
        if _inside_trace(leaves):
            return None
        arrays = [x for x in leaves if _is_array(x)]
        statics = [_ARRAY if _is_array(x) else x for x in leaves]
        program = top_level()
        try:
            static_text = (
                _canon_treedef(treedef)
                + "|"
                + _canon([None if s is _ARRAY else s for s in statics])
            )
        except _Unsafe as e:
            _LOG.debug("%s: not stored, static part %r", name, e.args[0])
            return program["program"], None, None
        avals = tuple((np.shape(a), np.dtype(a.dtype).str, _weak(a)) for a in arrays)
        config = (
            bool(jax.config.jax_enable_x64),
            str(jax.config.jax_numpy_rank_promotion),
            jax.default_backend(),
        )
        mem_key = (name, static_text, avals, config, program["text"], str(folder))
        with _LOCK:
            entry = _MEMORY.get(mem_key)
            owner = entry is None
            if owner:
                entry = _MEMORY[mem_key] = _Pending()
        if owner:
            digest = hashlib.sha256(
                repr((name, static_text, avals, config, _environment_digest())).encode()
            ).hexdigest()
            try:
                entry.set(
                    _load_or_export(
                        name,
                        fn,  # traced inside the export's own `jax.jit`
                        folder / f"{digest}.bin",
                        treedef,
                        statics,
                        arrays,
                        program["options"],
                    )
                )
            except BaseException:
                entry.set(None)
                with _LOCK:
                    del _MEMORY[mem_key]
                raise
        recall = entry.get()
        if recall is None:
            return program["program"], None, None
        return program["program"], recall, [jax.numpy.asarray(a) for a in arrays]

    def prepare(*args, **kwargs) -> Callable[[], None]:
        """Start compiling the program for a call with arguments like these (same
        static parts, array shapes and dtypes; any values) in jaxroll's background
        compile thread, so that it compiles while the caller does other work; the
        call itself then finds the program compiled. Returns `wait()`, which blocks
        until the compile has ended (call it right before the call, so the two do
        not compile the same program twice). Nothing runs, and nothing is raised
        here: a compile that fails is left to the call, which raises its own error.
        A no-op (`wait` returns at once) with `compile_ahead()` false, under
        `jax.disable_jit()` or inside a trace."""
        if not compile_ahead() or jax.config.jax_disable_jit:
            return _no_wait
        if _inside_trace(jax.tree.leaves((args, kwargs))):
            return _no_wait
        return _submit(functools.partial(_compile_only, args, kwargs))

    def _compile_only(args, kwargs):
        try:
            # Tracing holds the GIL: one background trace at a time, in the order
            # the programs were prepared, each compile (without the GIL) beside the
            # next one's trace.
            with _TRACING:
                route = _route(args, kwargs)
                if route is None:
                    return
                program, recall, arrays = route
                if recall is None:
                    lowered = program.lower(*args, **kwargs)
                else:
                    lowered = recall.program_for(arrays).lower(*arrays)
            lowered.compile()
        except Exception as e:  # the call raises its own error
            _LOG.debug("%s: not compiled ahead: %r", name, e)

    # As `eqx.filter_jit`'s wrapper: `__wrapped__` is the function as written (to
    # inline it in another program), `lower` lowers the program as written.
    wrapper.__wrapped__ = getattr(fn, "__wrapped__", fn)
    wrapper.prepare = prepare
    if hasattr(fn, "lower"):
        wrapper.lower = fn.lower
    wrapper.program = fn
    # The program's own options (`one_shot_program`'s); top-level calls on the CPU
    # add `backend_compile_options()` to them.
    wrapper.compiler_options = own or None
    return wrapper


# XLA's options for a program that a call runs once, or a few times, and whose run
# is short next to its compile: the CPU backend's LLVM optimisation level 0. Measured
# in fresh processes (2-core CPU, cache off), default level -> level 0:
#
#   program                        first call (trace + compile + run)   later runs
#   `_ball_plan` (ball-plane plan)       4.28 -> 3.69 s            3.4 -> 3.8 ms
#   `_polyline_plan` (ellipsoid)         4.90 -> 3.98 s             11 -> 18 ms
#   `_polyline_plan` (ball on ball)      4.16 -> 3.57 s            7.2 -> 9.9 ms
#   `_leaf_search` (equal balls)         4.08 -> 2.40 s             97 -> 115 ms
#   `equivalent_ball_candidates`         2.39 -> 1.84 s            0.4 -> 0.6 ms
#   `middle_radius`                      0.38 -> 0.29 s            0.2 -> 0.2 ms
#
# Not for the programs whose runs are what users wait for: the refinement ran 7x
# slower (0.22 -> 1.64 s per ellipsoid plan), the batched growth vectors and lifts
# 2-3x. The option is a compile-time choice of the program's machine code only:
# the same operations, the same results to rounding (tests/test_one_shot.py runs
# each of these programs at both levels on the inputs of real plans and compares).
# Not for differentiated programs: on jaxlib 0.10.2 a whole process at level 0 gave
# a reverse-mode gradient of the chart lift 36 % off where the lift switched chart
# (forward mode, the primal and a loop within one chart right); inside another
# trace, a `jax.grad` included, a program runs without options (`fn` as written).
ONE_SHOT_COMPILE = {"xla_backend_optimization_level": 0}


def one_shot_program(fn: Callable) -> Callable:
    """`stored_program(eqx.filter_jit(fn))`, compiled with `ONE_SHOT_COMPILE`: for a
    program that each public call runs once, where the compile is most of the time."""
    return stored_program(eqx.filter_jit(fn), compiler_options=ONE_SHOT_COMPILE)


def eager_program(
    fn: Callable | None = None, *, arrays: tuple[str, ...] = (), nested: bool = True
):
    """`fn` (a function or method written to be traced, as jaxroll's are) run as one
    compiled program when it is called outside any trace, as JAX's own `jnp`
    functions are: eagerly, `fn` would run operation by operation, each operation an
    XLA program compiled on its first use (a sphere's `local_geometry` is ~50 of
    them) and dispatched at every call. The same holds under an eager `jax.vmap`,
    `jax.grad` or `jax.jvp` (no `jit` around them): there the program is batched or
    differentiated as one call.

    Inside a staged trace (a `jit`, jaxroll's own programs, a `lax` loop's body),
    `fn` is a nested `eqx.filter_jit` call (`nested=True`, the default): JAX traces
    it once per argument structure and keeps the jaxpr, and its derivatives and
    batched forms once per transformation, so the many traces of one vector field
    inside a program (diffrax's step, its adjoint, optimistix's Jacobians, the
    region and pose terms of a planner) and later programs of the same surfaces
    reuse them instead of tracing the chart formulas again. XLA inlines the call, so
    the compiled program is the same computation up to how JAX's transformations
    split the nested call (the optimised HLO of a reverse-mode ball-ball lift grew
    by 1.3 %, the values moved at rounding level). With `nested=False` `fn` runs
    as written inside the outer trace: for a small closed form whose nested call
    compiled to a slower program (`AbstractSurface.forms`).

    The program is `stored_program(eqx.filter_jit(fn), store=False)`: array
    arguments are traced, everything else is static. So that one program serves
    every value, the arguments named in `arrays` are made arrays first when given as
    Python lists, tuples or numbers (a list `[0.1, 0.2]` would otherwise be two
    static floats, compiled into the program), and a concrete integer scalar array
    (a chart index) becomes a Python int, as jaxroll's static chart dispatch reads
    it anyway. Arguments that do not match the signature, or that do not convert, go
    to `fn` as given, so that its own error is the one raised.

    Used on the surfaces' public methods (`jaxroll/_surface.py`, `_implicit.py`);
    `python bench/bench_eager.py` measures them."""
    if fn is None:
        return functools.partial(eager_program, arrays=arrays, nested=nested)
    # Inside a trace `stored_program` calls its `eqx.filter_jit` as it is: the nested
    # call, with one trace cache for the eager transforms and the staged traces.
    program = stored_program(eqx.filter_jit(fn), store=False)
    signature = inspect.signature(fn)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if jax.config.jax_disable_jit or (not nested and _staged()):
            return fn(*args, **kwargs)
        try:
            bound = signature.bind(*args, **kwargs)
            for name, value in bound.arguments.items():
                if name in arrays and isinstance(value, (list, tuple, float, int)):
                    bound.arguments[name] = jax.numpy.asarray(value)
                elif (k := static_int(value)) is not None:
                    bound.arguments[name] = k
        except (TypeError, ValueError):
            return fn(*args, **kwargs)
        return program(*bound.args, **bound.kwargs)

    return wrapper


try:  # whether a `jit` (a staged trace) is among the active traces (private)
    from jax._src.core import unsafe_am_i_under_a_jit as _under_jit
except ImportError:  # pragma: no cover

    def _under_jit() -> bool:
        return True


def _staged() -> bool:
    """Whether a call runs inside a staged trace (any `jit`): then an
    `eager_program` inlines its function. Without JAX's own test, any active trace
    counts as staged (the function then runs as written under eager transforms)."""
    return not _trace_state_clean() and _under_jit()
