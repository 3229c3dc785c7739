"""jaxroll's one-shot programs (`jaxroll._stored.one_shot_program`: XLA's CPU backend
at LLVM optimisation level 0, for programs that a public call runs once) give what
the same programs give at XLA's default level.

Why this is checked and not assumed: on jaxlib 0.10.2, with the whole process at
level 0 (`XLA_FLAGS=--xla_backend_optimization_level=0`), the reverse-mode gradient
of the chart lift of a ball on the plane along a Fourier loop came out 3.06 where
central differences and the default level give 4.76 (forward mode and the primal
were right at both levels, and so was the gradient of a smaller loop that stays in
one chart: the error comes with a chart switch). jaxroll never compiles a
differentiated program at level 0 (inside another trace a program runs without
options), and the one-shot programs are primal; this test runs each of them on the
inputs of every call they get from real calls (plans of an ellipsoid on the plane,
a ball on a ball and a ball on the plane, the equal-balls verdict) at both levels
and compares every output.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FLOAT64

import jaxroll as jr
import jaxroll._plan._plan as _plan_module
import jaxroll._reach as _reach_module
from jaxroll import _stored

ONE_SHOT = (
    (_plan_module, "_polyline_plan"),
    (_plan_module, "_ball_plan"),
    (_plan_module, "equivalent_ball_candidates"),
    (_plan_module, "middle_radius"),
    (_reach_module, "_leaf_search"),
)


def _leaves(tree):
    """(key path, array) of each array leaf."""
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [(jax.tree_util.keystr(k), x) for k, x in flat if eqx.is_array(x)]


@pytest.mark.slow
@pytest.mark.skipif(not FLOAT64, reason="float64 tolerances")
def test_one_shot_programs_match_the_default_level(monkeypatch):
    calls = {}
    for module, name in ONE_SHOT:
        program = getattr(module, name)
        assert program.compiler_options == _stored.ONE_SHOT_COMPILE, name

        def record(*args, _program=program, _name=name, **kwargs):
            calls.setdefault(_name, []).append((_program, args, kwargs))
            return _program(*args, **kwargs)

        record.prepare = program.prepare  # a searched plan compiles ahead through it
        monkeypatch.setattr(module, name, record)

    p0 = jnp.array([0.1, 0.2, 0.0, 0.0, 0.0])
    pf = jnp.array([0.3, 0.2, 1.0, -0.5, 0.2])
    for obj1, obj2 in (
        (jr.Ellipsoid(1.0, 0.8, 1.3), jr.Plane()),
        (jr.Sphere(1.0), jr.Sphere(2.0)),
        (jr.Sphere(1.0), jr.Plane()),
    ):
        res = jr.plan(jr.ContactPair(obj1, obj2), p0, pf)
        assert res.status == "converged", res.message
    equal = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(1.0))
    res = jr.plan(
        equal,
        jnp.array([0.1, 0.2, 0.3, -0.2, 0.5]),
        jnp.array([0.1, 0.2, 0.3, -0.2, 1.5]),
    )
    assert res.status == "unreachable", res.message
    monkeypatch.undo()
    assert set(calls) == {name for _, name in ONE_SHOT}

    runs = [(name, *call) for name, group in calls.items() for call in group]
    for name, program, args, kwargs in runs:
        level0 = program(*args, **kwargs)  # top level: with the one-shot options
        default = program.program(*args, **kwargs)  # the same program, no options
        a, b = _leaves(level0), _leaves(default)
        assert len(a) == len(b) > 0, name
        for (path, x), (path_b, y) in zip(a, b, strict=True):
            x, y = np.asarray(x), np.asarray(y)
            where = f"{name} {path}"
            assert path == path_b and x.shape == y.shape and x.dtype == y.dtype, where
            if np.issubdtype(x.dtype, np.inexact):
                # The two compiles round differently and an adaptive lift then takes
                # slightly other steps: states agree to its global error (1.4e-10
                # seen in a ball-on-ball plan's 4005 states), far inside the plans'
                # accepted 1e-9; the level-0 gradient above was off by 36 %.
                np.testing.assert_allclose(x, y, rtol=1e-8, atol=1e-8, err_msg=where)
            elif "num_steps" in path:  # other steps, as above (85 and 87 seen)
                np.testing.assert_allclose(x, y, rtol=0.1, err_msg=where)
            else:  # result codes, charts
                np.testing.assert_array_equal(x, y, err_msg=where)
