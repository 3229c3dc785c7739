"""Stored programs (`jaxroll/_stored.py`): with the compilation cache on, jaxroll's
programs are exported once and recalled, in this process and later ones, without
tracing them again. A recalled program must return what the program as written
returns; calls that cannot be recalled safely (user functions in the arguments,
tracers, host callbacks) must run as written and store nothing."""

import gc
import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental.compilation_cache import compilation_cache as cc

import jaxroll as jr
from jaxroll import _stored

# float32 rounding of one elementwise program against NumPy, or of two compiles of
# one program (with and without the backend options): a few units in the last place.
F32 = 0.0 if jnp.zeros(()).dtype == jnp.float64 else 5e-7

BALL_PLANE = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
ELLIPSOID_PLANE = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane())
SQUARE = np.array([[0.0, 0.0], [0.4, 0.0], [0.4, 0.4], [0.0, 0.4]])


@pytest.fixture
def store(tmp_path):
    """The compilation cache (and so the program store) on in a fresh folder for one
    test; the process's previous settings restored afterwards."""
    names = (
        "jax_compilation_cache_dir",
        "jax_persistent_cache_min_compile_time_secs",
        "jax_persistent_cache_min_entry_size_bytes",
    )
    old = {n: getattr(jax.config, n) for n in names}
    _stored._MEMORY.clear()
    jr.enable_compilation_cache(tmp_path / "cache")
    yield tmp_path / "cache" / "programs"
    _stored._MEMORY.clear()
    for n, v in old.items():
        jax.config.update(n, v)
    cc.reset_cache()


class _CountExports:
    def __init__(self, monkeypatch):
        self.n = 0
        real = _stored._export

        def counted(*a, **k):
            self.n += 1
            return real(*a, **k)

        monkeypatch.setattr(_stored, "_export", counted)


def _files(folder, suffix):
    return sorted(folder.glob(f"*{suffix}")) if folder.exists() else []


def _assert_same(a, b):
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    assert ta == tb
    for x, y in zip(la, lb, strict=True):
        if isinstance(x, jax.Array | np.ndarray):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=0)
        else:
            assert x == y


# A small program of the same kind as jaxroll's: array and static arguments, an
# output with arrays and non-array leaves.
@_stored.stored_program
@eqx.filter_jit
def _toy(x, scale: float, label: str):
    return {"y": jnp.sin(x) * scale, "label": label, "none": None, "n": x.shape[0]}


def test_toy_program_is_stored_once_per_structure(store, monkeypatch):
    exports = _CountExports(monkeypatch)
    x3, x4 = jnp.linspace(0.0, 1.0, 3), jnp.linspace(0.0, 1.0, 4)
    expected = _toy.program(x3, 2.0, "a")
    _assert_same(_toy(x3, 2.0, "a"), expected)
    assert exports.n == 1 and len(_files(store, ".bin")) == 1
    _toy(x3 + 1.0, 2.0, "a")  # new values: the same program
    assert exports.n == 1
    _toy(x4, 2.0, "a")  # new shape
    _toy(x3, 3.0, "a")  # new static value
    _toy(x3, 2.0, "b")
    assert exports.n == 4 and len(_files(store, ".bin")) == 4
    # A later process: nothing in memory, every program read back from its file.
    _stored._MEMORY.clear()
    out = _toy(x3 + 1.0, 2.0, "a")
    assert exports.n == 4
    _assert_same(out, _toy.program(x3 + 1.0, 2.0, "a"))
    assert out["label"] == "a" and out["none"] is None and out["n"] == 3


def test_the_collector_is_paused_for_a_call_only(store):
    # A stored program's call pauses Python's cyclic garbage collector (tracing
    # allocates ~1e5 objects) and leaves it as it found it: enabled again after the
    # call, also after an error; a caller's own `gc.disable()` is kept, and a nested
    # program does not re-enable it for its outer one.
    seen = []

    @_stored.stored_program
    @eqx.filter_jit
    def inner(x):
        seen.append(("inner", gc.isenabled()))
        return 2.0 * x

    @_stored.stored_program
    @eqx.filter_jit
    def outer(x, fail: bool):
        if fail:
            raise ValueError("bad input at trace time")
        y = inner(x)
        seen.append(("outer after inner", gc.isenabled()))
        return y + 1.0

    assert gc.isenabled()
    np.testing.assert_allclose(outer(jnp.arange(3.0), False), [1.0, 3.0, 5.0])
    assert seen == [("inner", False), ("outer after inner", False)]
    assert gc.isenabled()
    with pytest.raises(ValueError, match="bad input"):
        outer(jnp.arange(3.0), True)
    assert gc.isenabled()
    gc.disable()
    try:
        np.testing.assert_allclose(outer(jnp.arange(3.0) + 1, False), [3.0, 5.0, 7.0])
        assert not gc.isenabled()
    finally:
        gc.enable()


@_stored.one_shot_program
def _one_shot_toy(x, scale: float):
    return {"y": jnp.cumsum(jnp.sin(x) * scale), "scale": scale}


def test_one_shot_programs_compile_fast_and_nest(store, monkeypatch):
    # `one_shot_program`: XLA's optimisation level 0 for programs run once per call.
    # The same values as the program compiled by default (to rounding); callable
    # inside the user's jit, vmap and grad (where JAX refuses compiler options on an
    # inner jit: the program without them runs there); exported, stored and recalled
    # with the options.
    x = jnp.linspace(0.0, 2.0, 7)
    default = eqx.filter_jit(lambda x, s: jnp.cumsum(jnp.sin(x) * s))(x, 3.0)
    recalls = []
    real = _stored._recall_from
    monkeypatch.setattr(
        _stored, "_recall_from", lambda p, o: recalls.append(o) or real(p, o)
    )
    out = _one_shot_toy(x, 3.0)
    np.testing.assert_allclose(
        out["y"], default, rtol=max(F32, 1e-14), atol=max(F32, 1e-14)
    )
    options = {**_stored.backend_compile_options(), **_stored.ONE_SHOT_COMPILE}
    assert out["scale"] == 3.0 and recalls == [options]
    np.testing.assert_allclose(
        jax.jit(lambda x: _one_shot_toy(x, 3.0)["y"])(x), default, rtol=max(F32, 1e-14)
    )
    np.testing.assert_allclose(
        jax.vmap(lambda x: _one_shot_toy(x, 3.0)["y"])(x[None]), default[None]
    )
    g = jax.grad(lambda x: _one_shot_toy(x, 3.0)["y"][-1])(x)
    np.testing.assert_allclose(g, 3.0 * jnp.cos(x), rtol=max(F32, 1e-13))
    # without the cache too: the options-compiled program eagerly, nested inside
    jax.config.update("jax_compilation_cache_dir", None)
    np.testing.assert_allclose(
        _one_shot_toy(x, 2.0)["y"], default * 2 / 3, rtol=max(F32, 1e-14)
    )
    np.testing.assert_allclose(
        jax.jit(lambda x: _one_shot_toy(x, 2.0)["y"])(x),
        default * 2 / 3,
        rtol=max(F32, 1e-14),
    )


def test_top_level_programs_compile_with_the_backend_options(monkeypatch):
    # Every jaxroll program called at the top level compiles with
    # `backend_compile_options()` (on the CPU, the classic loop emitter where the
    # jaxlib knows the option), the user's `jit` around one never does. An option
    # XLA does not know fails the compile, which shows where options are passed.
    x = jnp.linspace(0.0, 2.0, 5)
    if jax.default_backend() == "cpu":
        assert _stored.backend_compile_options() in ({}, _stored.CPU_COMPILE)

    def make():
        @_stored.stored_program
        @eqx.filter_jit
        def program(x):
            return jnp.cos(x) * 2.0

        return program

    reference = 2.0 * np.cos(np.asarray(x))
    np.testing.assert_allclose(make()(x), reference, rtol=max(F32, 1e-15))
    monkeypatch.setattr(_stored, "_BACKEND_OPTIONS", {"xla_cpu_no_such_option": True})
    program = make()
    with pytest.raises(Exception, match="No such compile option"):
        program(x)
    np.testing.assert_allclose(jax.jit(program)(x), reference, rtol=max(F32, 1e-15))
    # Concrete arguments inside the user's trace (closed over): nested all the same.
    inner = jax.jit(lambda y: program(x) + y)(1.0)
    np.testing.assert_allclose(inner, reference + 1.0, rtol=max(F32, 1e-15))
    # The probe: a jaxlib without the option compiles jaxroll's programs with XLA's
    # defaults.
    monkeypatch.setattr(_stored, "CPU_COMPILE", {"xla_cpu_no_such_option": True})
    monkeypatch.setattr(_stored, "_BACKEND_OPTIONS", None)
    assert _stored.backend_compile_options() == {}
    np.testing.assert_allclose(make()(x), reference, rtol=max(F32, 1e-15))


def test_which_programs_are_one_shot():
    # a plan's final lift, a single ball-plane plan, the leaf search and the convex
    # planner's start (its radius and its ball polylines) run once per public call; the refinement, the batched plans, the growth chunks and the lift
    # are what users wait for when they run them many times, so keep XLA's default
    from jaxroll import _lift, _rank, _reach
    from jaxroll._plan import _plan, _search

    quick = (
        _plan._polyline_plan,
        _plan._ball_plan,
        _reach._leaf_search,
        _search.equivalent_ball_candidates,
        _search.middle_radius,
    )
    optimised = (
        _search.refine_batch,
        _plan._ball_plan_many,
        _rank._growth_chunk,
        _lift._lift_program,
    )
    assert all(p.compiler_options == _stored.ONE_SHOT_COMPILE for p in quick)
    assert all(p.compiler_options is None for p in optimised)


def test_no_store_without_the_cache(tmp_path):
    assert not jax.config.jax_compilation_cache_dir
    _toy(jnp.ones(3), 2.0, "a")
    assert not (tmp_path / "programs").exists()
    assert not any(_stored._MEMORY)


def test_static_parts_must_be_plain():
    # Values that name the same thing in every process...
    assert _stored._canon(1.0) != _stored._canon(1)
    assert _stored._canon((1, "a", None)) == _stored._canon((1, "a", None))
    assert "Sphere" in _stored._canon(jr.Sphere)
    # ...and what another process could not rebuild under the same name.
    for unsafe in (lambda t: t, np.sin.__call__, type("Local", (), {}), object()):
        with pytest.raises(_stored._Unsafe):
            _stored._canon(unsafe)


def test_recalled_lifts_and_checks_match_the_programs(store, monkeypatch):
    p0 = jr.Config(jnp.zeros(5))
    curve = jr.curves.Polyline(jnp.asarray(SQUARE))
    calls = {
        # closed-form rotation route
        "ball lift": lambda: jr.lift(BALL_PLANE, p0, curve),
        # the general ODE route, end-only saves (as lift_many and the searches)
        "ellipsoid lift": lambda: jr.lift(ELLIPSOID_PLANE, p0, curve, n_save=2),
        "growth vector": lambda: jr.growth_vector(ELLIPSOID_PLANE, p0),
    }
    expected = {}
    for name, call in calls.items():
        jax.config.update("jax_compilation_cache_dir", None)
        expected[name] = call()
        jax.config.update("jax_compilation_cache_dir", str(store.parent))
    exports = _CountExports(monkeypatch)
    for name, call in calls.items():
        _assert_same(call(), expected[name])
    stored = len(_files(store, ".bin"))
    assert exports.n == len(calls) and stored == len(calls)
    _stored._MEMORY.clear()
    for name, call in calls.items():
        _assert_same(call(), expected[name])
    assert exports.n == len(calls)  # read back, not exported again


@_stored.stored_program
@eqx.filter_jit
def _checked_toy(x):
    # an `eqx.error_if` on a traced value is a host callback
    return eqx.error_if(jnp.cos(x), x > 10.0, "too large")


def test_host_callback_programs_run_as_written(store, monkeypatch):
    # A program with a host callback cannot be stored: it runs as written and the
    # store records it once, so that no later process tries to export it again.
    x = jnp.linspace(0.0, 1.0, 3)
    _assert_same(_checked_toy(x), jnp.cos(x))
    (marker,) = _files(store, ".none")
    assert "callback" in marker.read_text()
    assert not _files(store, ".bin")
    exports = _CountExports(monkeypatch)
    _stored._MEMORY.clear()
    _assert_same(_checked_toy(x), jnp.cos(x))
    assert exports.n == 0
    with pytest.raises(Exception, match="too large"):
        _checked_toy(x + 20.0)


def test_interior_saves_are_stored(store, monkeypatch):
    # The general route with interior rows (`jr.lift`'s default n_save=101) holds
    # no callback (`jaxroll/_saving.py`), so it is stored like the others.
    p0 = jr.Config(jnp.zeros(5))
    curve = jr.curves.Polyline(jnp.asarray(SQUARE))
    jax.config.update("jax_compilation_cache_dir", None)
    expected = jr.lift(ELLIPSOID_PLANE, p0, curve)
    jax.config.update("jax_compilation_cache_dir", str(store.parent))
    _assert_same(jr.lift(ELLIPSOID_PLANE, p0, curve), expected)
    assert len(_files(store, ".bin")) == 1 and not _files(store, ".none")


def test_user_functions_and_tracers_are_not_stored(store):
    p0 = jr.Config(jnp.zeros(5))
    user = jr.curves.UserCurve(lambda t: jnp.stack([0.3 * t, 0.2 * jnp.sin(3 * t)]))
    traj = jr.lift(ELLIPSOID_PLANE, p0, user, n_save=2)
    assert not _files(store, ".bin") and not _files(store, ".none")
    assert jnp.all(jnp.isfinite(traj.final_state))

    curve = jr.curves.Polyline(jnp.asarray(SQUARE))

    @jax.jit
    def end(scale):
        c = jr.curves.Polyline(jnp.asarray(SQUARE) * scale)
        return jr.lift(BALL_PLANE, p0, c, n_save=2).final_state

    got = end(1.0)
    assert not _files(store, ".bin")  # traced inside the user's jit
    want = jr.lift(BALL_PLANE, p0, curve, n_save=2).final_state
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)


def test_damaged_file_is_replaced(store):
    x = jnp.linspace(0.0, 1.0, 3)
    _toy(x, 2.0, "a")
    (path,) = _files(store, ".bin")
    path.write_bytes(b"not a stored program")
    _stored._MEMORY.clear()
    _assert_same(_toy(x, 2.0, "a"), _toy.program(x, 2.0, "a"))
    # exported again and rewritten
    _stored._MEMORY.clear()
    assert _stored.pickle.loads(path.read_bytes())["program"].endswith("_toy")


# ---------------------------------------------------------------- compile ahead

_TRACED_IN: list[str] = []  # the thread of every trace of `_toy_ahead`
_COMPILES: list[str] = []
_COUNTING = [False]


def _compile_listener(event, duration, **kwargs):
    if _COUNTING[0] and event.endswith("backend_compile_duration"):
        _COMPILES.append(str(kwargs.get("fun_name", "?")))


jax.monitoring.register_event_duration_secs_listener(_compile_listener)


@_stored.stored_program
@eqx.filter_jit
def _toy_ahead(x, scale: float, w=0.0):
    _TRACED_IN.append(threading.current_thread().name)
    if scale < 0:
        raise ValueError("_toy_ahead: scale must be >= 0")
    return jnp.cos(x) * scale + w


def _call_counting_compiles(fn, *args):
    _COMPILES.clear()
    _COUNTING[0] = True
    try:
        return fn(*args), list(_COMPILES)
    finally:
        _COUNTING[0] = False


@pytest.mark.parametrize("stored", [False, True], ids=["as-written", "stored"])
def test_prepare_compiles_in_the_background_for_the_call(stored, request, monkeypatch):
    # `prepare` traces and compiles in jaxroll's compile thread, from arguments of
    # the call's structure (other values); the call then neither traces nor
    # compiles, and computes with its own values. Stored: the call runs the
    # prepared recall, whose arguments (one of them a stored program's committed
    # output, the other the user's) are placed alike.
    monkeypatch.setenv("JAXROLL_COMPILE_AHEAD", "1")
    assert _stored.compile_ahead()
    if stored:
        request.getfixturevalue("store")
    n = 6 if stored else 5  # a structure not compiled before in this process
    x = jnp.linspace(0.0, 1.0, n)
    if stored:  # an argument that is the output of another stored program
        x = _toy(x, 1.0, "a")["y"]
    w = jnp.asarray(np.arange(n) * 0.5)  # the user's
    _TRACED_IN.clear()
    wait = _toy_ahead.prepare(jnp.zeros(n), 2.0, jnp.zeros(n))
    wait()
    assert len(_TRACED_IN) == 1 and _TRACED_IN[0].startswith("jaxroll-compile")
    y, compiles = _call_counting_compiles(_toy_ahead, x, 2.0, w)
    assert len(_TRACED_IN) == 1 and compiles == []
    expected = np.cos(np.asarray(x)) * 2.0 + np.arange(n) * 0.5
    np.testing.assert_allclose(np.asarray(y), expected, rtol=max(F32, 1e-15))


def test_a_call_beside_its_prepare_exports_once(store, monkeypatch):
    # The call does not wait for the prepared compile: one of the two exports the
    # program, the other waits for it (one export, one file).
    monkeypatch.setenv("JAXROLL_COMPILE_AHEAD", "1")
    exports = _CountExports(monkeypatch)
    x = jnp.linspace(0.0, 1.0, 7)
    wait = _toy_ahead.prepare(x, 3.0)
    y = _toy_ahead(x, 3.0)
    wait()
    assert exports.n == 1 and len(_files(store, ".bin")) == 1
    np.testing.assert_allclose(
        np.asarray(y), np.cos(np.asarray(x)) * 3.0, rtol=max(F32, 1e-15)
    )


def test_prepare_does_nothing_where_it_cannot_help(monkeypatch):
    x = jnp.linspace(0.0, 1.0, 8)
    monkeypatch.setenv("JAXROLL_COMPILE_AHEAD", "0")
    assert not _stored.compile_ahead()
    _TRACED_IN.clear()
    _toy_ahead.prepare(x, 4.0)()
    assert _TRACED_IN == []  # nothing ahead: the call traces, in the caller's thread
    _toy_ahead(x, 4.0)
    assert _TRACED_IN == [threading.current_thread().name]
    monkeypatch.setenv("JAXROLL_COMPILE_AHEAD", "1")
    _TRACED_IN.clear()
    with jax.disable_jit():
        _toy_ahead.prepare(x, 5.0)()
    # inside a trace: the program is inlined in the outer one, nothing to prepare
    jax.jit(lambda x: (_toy_ahead.prepare(x, 6.0)(), x)[1])(x)
    assert _TRACED_IN == []
    monkeypatch.setenv("JAXROLL_COMPILE_AHEAD", "sometimes")
    with pytest.raises(ValueError, match="JAXROLL_COMPILE_AHEAD='sometimes'"):
        _stored.compile_ahead()


def test_prepare_leaves_a_failing_compile_to_the_call(monkeypatch):
    # a trace-time error in the background is not raised there: the call raises it
    monkeypatch.setenv("JAXROLL_COMPILE_AHEAD", "1")
    x = jnp.linspace(0.0, 1.0, 9)
    _TRACED_IN.clear()
    _toy_ahead.prepare(x, -1.0)()
    assert len(_TRACED_IN) == 1 and _TRACED_IN[0].startswith("jaxroll-compile")
    with pytest.raises(ValueError, match="scale must be >= 0"):
        _toy_ahead(x, -1.0)
