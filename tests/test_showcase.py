"""The showcase of issue 14 (`examples/fingertip_superquadric.py`): a ball fingertip
rolled on a boxy superquadric to a target with its pad (a geodesic cap of the
fingertip) respected. Every sample's pad margin is recomputed here from the sphere's
chart formulas in NumPy (not through the region's `margin`), the end is compared
with the target through the embedded contact points, and the poses are checked for
slip and spin."""

import importlib.util
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxroll as jr

EXAMPLE = (
    Path(__file__).resolve().parent.parent / "examples" / "fingertip_superquadric.py"
)
FLOAT64 = jax.config.jax_enable_x64


def _load_example():
    spec = importlib.util.spec_from_file_location("example_showcase", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _sphere_points(states, charts, r):
    """obj1's contact point (S, 3) from jr.Sphere's chart formulas: chart 0
    (r cos u cos v, -r cos u sin v, r sin u), chart 1 (-r cos u cos v, r sin u,
    r cos u sin v)."""
    u, v = states[:, 0], states[:, 1]
    c0 = np.stack([np.cos(u) * np.cos(v), -np.cos(u) * np.sin(v), np.sin(u)], 1)
    c1 = np.stack([-np.cos(u) * np.cos(v), np.sin(u), np.cos(u) * np.sin(v)], 1)
    return r * np.where((charts[:, 0] == 0)[:, None], c0, c1)


@pytest.mark.slow
@pytest.mark.skipif(not FLOAT64, reason="plans to 1e-9 need float64")
def test_fingertip_on_superquadric_keeps_its_pad():
    ex = _load_example()
    out = ex.main(["--small"])
    pair, res = out["pair"], out["plan"]
    assert out["status"] == "converged", res.message
    assert out["error"] <= 1e-9

    # the end: the contact points in R^3 on both bodies and the angle, against the
    # target's
    final = res.trajectory.final
    for obj, q, c, qf, cf in (
        (pair.obj1, final.u1, final.chart1, ex.PF.u1, ex.PF.chart1),
        (pair.obj2, final.u2, final.chart2, ex.PF.u2, ex.PF.chart2),
    ):
        gap = np.linalg.norm(obj.embed(q, int(c)) - obj.embed(qf, int(cf)))
        assert gap <= 1e-8
    assert float(jr.config_error(pair, final, ex.PF)) <= 1e-9

    # every sample on the pad: geodesic distance on the sphere from the pad centre
    states = np.asarray(res.trajectory.states)
    charts = np.asarray(res.trajectory.charts)
    x = _sphere_points(states, charts, ex.RADIUS)
    centre = np.asarray(ex.PAD_CENTER)
    cos = np.clip(x @ centre / ex.RADIUS**2, -1.0, 1.0)
    margin = ex.PAD_RADIUS - ex.RADIUS * np.arccos(cos)
    assert states.shape[0] >= 101
    assert np.all(margin > 0), margin.min()
    np.testing.assert_allclose(margin.min(), out["min_margin"], atol=1e-9)

    # rolling: no slip and no spin from the poses alone
    assert out["slip"] <= 1e-6 and out["spin"] <= 1e-6
