"""The worked example of docs/architecture.md ("How to add a surface"), run exactly as
written there: a paraboloid bowl with a hand-written jet is picked up by the geometry,
lifts, brackets and planning with no other file touched.

Independent references: the closed-form curvatures of a graph `z = h(u, v)`, the
no-slip / no-spin pose check of a lift (MATH.md section 2), the same surface as a
`jr.ParametricSurface` (nested autodiff of the chart instead of the hand-written
jet), and the pose of the planning target.
"""

import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxroll as jr

FLOAT64 = jnp.zeros(()).dtype == jnp.float64
TOL = 1e-12 if FLOAT64 else 1e-5
# The lift's own slip and spin at its default tolerances: float64 (Dopri8, 1e-9)
# measured 1.3e-6; float32 (Tsit5, 1e-5) 1.4e-3, of which float64 with Tsit5 at 1e-5
# shows 3.6e-4: the looser default, and float32 rounding amplified by the five-point
# stencil of pose_check (2026-12-25)
SLIP = 1e-5 if FLOAT64 else 5e-3
DOC = Path(__file__).resolve().parent.parent / "docs" / "architecture.md"


@pytest.fixture(scope="module")
def example():
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    assert len(blocks) == 1, "docs/architecture.md should hold one python example"
    namespace = {"__name__": "architecture_example"}
    exec(compile(blocks[0], str(DOC), "exec"), namespace)  # noqa: S102
    return namespace


def _graph_curvatures(q, a):
    """Gaussian and mean curvature of z = (u^2 + v^2) / (2a) (do Carmo's formulas
    for a graph); jaxroll's `mean_curvature` uses the upward (outward) normal, which
    the bowl curves towards, so it is minus do Carmo's H."""
    u, v = q
    hu, hv, huu, hvv = u / a, v / a, 1.0 / a, 1.0 / a
    w2 = 1.0 + hu**2 + hv**2
    gauss = huu * hvv / w2**2
    mean = ((1 + hv**2) * huu + (1 + hu**2) * hvv) / (2 * w2**1.5)
    return gauss, -mean


def test_geometry_closed_form(example):
    bowl = example["bowl"]
    geom = example["geom"]
    gauss, mean = _graph_curvatures((0.3, -0.4), 1.0)
    np.testing.assert_allclose(geom.gaussian_curvature, gauss, rtol=TOL)
    np.testing.assert_allclose(geom.mean_curvature, mean, rtol=TOL)
    # the hook is what the surface's methods use, and it equals autodiff of _embed
    auto = jr.ParametricSurface(_bowl_fn)
    for q in (jnp.array([0.3, -0.4]), jnp.array([-1.2, 0.7])):
        for a, b in zip(bowl.jet(q), auto.jet(q), strict=True):
            np.testing.assert_allclose(a, b, rtol=TOL, atol=TOL)
        for a, b in zip(
            jax.tree.leaves(bowl.local_geometry(q)),
            jax.tree.leaves(jr.geometry(auto, q)),
            strict=True,
        ):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)


def _bowl_fn(q):
    return jnp.stack([q[0], q[1], (q[0] ** 2 + q[1] ** 2) / 2.0])


def test_lift_rolls_without_slip(example):
    traj = example["traj"]
    assert traj.result == jr.RESULTS.successful
    check = jr.pose_check(example["pair"], traj, example["square"].jump_ts)
    assert float(check.max_slip) < SLIP
    assert float(check.max_spin) < SLIP
    # the contact point on the bowl follows the square (the curve lies on obj2)
    np.testing.assert_allclose(
        traj.states[:, 2:4][-1], jnp.array([0.2, -0.1]), atol=1e-8 if FLOAT64 else 1e-5
    )


def test_brackets(example):
    gv = example["gv"]
    assert gv.growth == (2, 3, 5)
    auto = jr.ContactPair(jr.Sphere(0.5), jr.ParametricSurface(_bowl_fn))
    ref = jr.growth_vector(auto, example["p0"])
    assert ref.growth == gv.growth
    np.testing.assert_allclose(gv.frame, ref.frame, rtol=1e-9, atol=1e-9)


@pytest.mark.slow
def test_planning(example):
    pair, p0 = example["pair"], example["p0"]
    pf = jnp.array([0.4, -0.3, 0.5, 0.2, 1.0])
    plan = jr.plan(pair, p0, pf)
    assert plan.status == "converged"
    end = jr.Config(plan.trajectory.final_state, plan.trajectory.final_charts)
    np.testing.assert_allclose(pair.pose(end), pair.pose(pf), atol=1e-6)
