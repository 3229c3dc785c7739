"""Test configuration: float64 and strict rank promotion for the whole suite.

Set `JAXROLL_TEST_FLOAT32=1` to run the suite in float32 instead (CI runs the core
tests that way too); tests that need float64 tolerances read `FLOAT64`.

`JAXROLL_TYPECHECK=1` runs jaxroll under jaxtyping's import hook with beartype (as
diffrax's suite does), so every annotated shape and dtype in jaxroll is checked at
each call: a wrong shape fails loudly. The hook must be installed before jaxroll is
first imported, hence here and not in a fixture.

`JAXROLL_TEST_CACHE=DIR` turns on JAX's persistent compilation cache in DIR (CI shares
one across its pytest invocations).
"""

import gc
import os
import sys

TYPECHECK = os.environ.get("JAXROLL_TYPECHECK", "0") == "1"
if TYPECHECK:
    if "jaxroll" in sys.modules:
        raise RuntimeError("JAXROLL_TYPECHECK=1: jaxroll was imported before conftest")
    from jaxtyping import install_import_hook

    install_import_hook(
        "jaxroll",
        # is_pep484_tower: an int is a float, as for static type checkers
        "beartype.beartype(conf=beartype.BeartypeConf("
        "strategy=beartype.BeartypeStrategy.On, is_pep484_tower=True))",
    )


# XLA's classic loop emitter for every program of the suite, the tests' own `jit`s
# too (jaxroll's programs use it anyway: `jaxroll._stored.CPU_COMPILE`). The suite is
# compile-bound: a plain run took 8:16 without it and 6:55 with it (2-core CPU, one
# run each, the jaxroll of the later run a fix ahead). Set only where the jaxlib is
# known to have the option (an unknown XLA flag aborts the process);
# `JAXROLL_TEST_XLA_DEFAULTS=1` keeps XLA's defaults.
_EMITTER_FLAG = "--xla_cpu_use_fusion_emitters=false"


def _jaxlib_at_least(major: int, minor: int) -> bool:
    from importlib.metadata import PackageNotFoundError, version

    try:
        parts = version("jaxlib").split(".")
        return (int(parts[0]), int(parts[1])) >= (major, minor)
    except (PackageNotFoundError, ValueError, IndexError):
        return False


if os.environ.get("JAXROLL_TEST_XLA_DEFAULTS", "0") != "1" and _jaxlib_at_least(0, 10):
    _flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" not in _flags:
        os.environ["XLA_FLAGS"] = f"{_flags} {_EMITTER_FLAG}".strip()

import jax  # noqa: E402
import pytest  # noqa: E402

FLOAT64 = os.environ.get("JAXROLL_TEST_FLOAT32", "0") != "1"
jax.config.update("jax_enable_x64", FLOAT64)
jax.config.update("jax_numpy_rank_promotion", "raise")

# `JAXROLL_TEST_CACHE=DIR`: JAX's persistent compilation cache in DIR, every program
# written (no minimum compile time or size), so the pytest invocations of one CI run
# (plain, slow, float32, typecheck) and the tests within one run that rebuild an
# identical program share the XLA compiles. Tracing is not cached.
CACHE = os.environ.get("JAXROLL_TEST_CACHE")
if CACHE:
    os.makedirs(CACHE, exist_ok=True)
    try:
        from jaxroll import enable_compilation_cache
    except ImportError:  # a checkout before jr.enable_compilation_cache
        jax.config.update("jax_compilation_cache_dir", CACHE)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    else:
        enable_compilation_cache(CACHE)

from hypothesis import settings  # noqa: E402

import jaxroll  # noqa: E402, F401

# The objects of the imports (jax, jaxroll and its libraries, pytest, hypothesis:
# ~3·10^5) moved out of the cyclic garbage collector's reach, as `jaxroll`'s console
# command does (`jaxroll._cli.run`): the suite traces thousands of programs, and each
# older-generation collection would walk all of them again. jaxroll's stored programs
# pause the collector during their own calls; this covers the rest of the tests.
gc.freeze()

settings.register_profile("ci", derandomize=True, deadline=None, max_examples=30)
settings.register_profile("dev", deadline=None, max_examples=15)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def raises_structure(exception, match: str):
    """`pytest.raises(exception, match=match)` for one of jaxroll's own structure
    errors. Under the hook, jaxtyping checks each argument against its annotation
    first and raises its own `TypeCheckError` (a `TypeError` naming the parameter, its
    value and the expected type), which is then accepted instead."""
    if not TYPECHECK:
        return pytest.raises(exception, match=match)
    from jaxtyping import TypeCheckError

    return pytest.raises(
        (exception, TypeCheckError), match=f"(?:{match})|Type-check error"
    )


def _memory_maps() -> int:
    """The process's memory mappings (Linux's /proc/self/maps), 0 where unreadable."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


# A third of Linux's default limit (vm.max_map_count = 65530): one test module added
# at most ~7000 mappings in a plain run (test_implicit.py), so a process stays well
# below the limit.
_MAX_MAPS = 20000


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop every compiled program after a test module once the process holds many.
    Each loaded CPU executable holds memory mappings: near the end of a single-process
    suite that kept them all, XLA's compiler crashed (a segfault, and once an abort)
    in the same late test twice, which passes alone. Clearing JAX's caches keeps the
    process small. Below `_MAX_MAPS` mappings, programs stay shared across modules
    (the ball-plane lift, the checks): clearing after every module, as the suite did
    before, compiled 3719 programs in a plain run instead of 3007.
    """
    yield
    if _memory_maps() > _MAX_MAPS:
        jax.clear_caches()
        gc.collect()


# `JAXROLL_TEST_PROFILE=DIR`: where each test's time goes, one JSON file per worker
# process in DIR: for every test, its wall time and the seconds `jax.monitoring`
# reports for tracing, lowering and XLA compiles, with the names of the programs
# compiled. For finding what a suite run spends its time on; off by default.
PROFILE = os.environ.get("JAXROLL_TEST_PROFILE")
if PROFILE:
    import atexit
    import json
    import time

    _spent: dict = {}
    _current = ["<collection>"]
    _EVENTS = {
        "jaxpr_trace_duration": "trace",
        "jaxpr_to_mlir_module_duration": "lower",
        "backend_compile_duration": "compile",
    }

    def _listener(event, duration, **kwargs):
        key = _EVENTS.get(event.rsplit("/", 1)[-1])
        if key is None:
            return
        row = _spent.setdefault(_current[0], {"wall": 0.0, "programs": {}})
        row[key] = row.get(key, 0.0) + duration
        if key == "compile":
            name = str(kwargs.get("fun_name", "?"))
            row["programs"][name] = row["programs"].get(name, 0.0) + duration

    jax.monitoring.register_event_duration_secs_listener(_listener)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        _current[0] = item.nodeid
        t = time.perf_counter()
        yield
        row = _spent.setdefault(item.nodeid, {"wall": 0.0, "programs": {}})
        row["wall"] += time.perf_counter() - t

    def _dump():
        os.makedirs(PROFILE, exist_ok=True)
        with open(os.path.join(PROFILE, f"profile-{os.getpid()}.json"), "w") as f:
            json.dump(_spent, f)

    atexit.register(_dump)
