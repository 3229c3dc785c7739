"""Contact regions (`jr.ChartBox`, `jr.SurfaceBall`) and `jr.plan(region1=...)`: the
margins against closed forms (latitude band of the sphere, great-circle and
Euclidean distances), and the fingertip case (a ball finger with its patch
|u1| < 0.6 rolled on the plane to a target), every sample checked by the latitude
of the contact point computed here from the chart formulas, and the unreachable
case."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxroll as jr

FLOAT64 = jax.config.jax_enable_x64
# Exact arithmetic's tolerance and one chart change's (CI's float32 pass runs the
# margin tests too).
EXACT = 1e-12 if FLOAT64 else 1e-6
CHANGE = 1e-9 if FLOAT64 else 1e-5
PLAN_TOL = 1e-9 if FLOAT64 else 1e-3  # the planners' default `tol`

BALL = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
BAND = jr.ChartBox(0, (-0.6, -np.inf), (0.6, np.inf))
P0 = jnp.array([0.1, 0.0, 0.0, 0.0, 0.0])
PF = jnp.array([-0.3, 1.2, 2.0, -1.0, 0.5])


def _latitude(states, charts):
    """Latitude (chart 0's u) of obj1's contact point, from the unit sphere's chart
    formulas: chart 0 z = sin u, chart 1 z = cos u sin v."""
    u, v = states[:, 0], states[:, 1]
    z = np.where(charts[:, 0] == 0, np.sin(u), np.cos(u) * np.sin(v))
    return np.arcsin(z)


def test_chart_box_margin():
    s = jr.Sphere(1.0)
    for u, v in [(0.1, 0.3), (-0.5, 2.0), (0.59, -1.0), (0.8, 0.4), (-1.2, 3.0)]:
        q = jnp.array([u, v])
        want = 0.6 - abs(u)
        np.testing.assert_allclose(float(BAND.margin(s, q, 0)), want, atol=EXACT)
        # the same point in chart 1 is carried to chart 0 through R^3
        q1 = s.inverse(s.embed(q, 0), 1)
        np.testing.assert_allclose(
            float(BAND.margin(s, q1, jnp.int32(1))), want, atol=CHANGE
        )
    box = jr.ChartBox(0, (-1.0, 0.0), (1.0, 2.0))
    np.testing.assert_allclose(
        float(box.margin(jr.Plane(), jnp.array([0.5, 1.9]), 0)), 0.1, atol=EXACT
    )
    np.testing.assert_allclose(
        float(box.margin(jr.Plane(), jnp.array([1.5, 1.0]), 0)), -0.5, atol=EXACT
    )


def test_surface_ball_margin():
    s = jr.Sphere(2.0)
    ball = jr.SurfaceBall(jnp.array([0.2, 0.1]), 0.5, "geodesic")
    c = np.asarray(s.embed(jnp.array([0.2, 0.1]), 0))
    for q in [(0.3, 0.0), (-0.4, 1.0), (1.0, -2.5)]:
        x = np.asarray(s.embed(jnp.array(q), 0))
        ang = np.arccos(np.clip(x @ c / (np.linalg.norm(x) * np.linalg.norm(c)), -1, 1))
        got = float(ball.margin(s, jnp.array(q), 0))
        np.testing.assert_allclose(got, 0.5 - 2.0 * ang, atol=CHANGE)
    eu = jr.SurfaceBall(jnp.array([1.0, 2.0, 0.0]), 1.5)
    np.testing.assert_allclose(
        float(eu.margin(jr.Plane(), jnp.array([2.0, 3.0]), 0)),
        1.5 - np.sqrt(2.0),
        atol=EXACT,
    )


def test_region_errors():
    with pytest.raises(ValueError, match="lo < hi"):
        jr.ChartBox(0, (0.6, 0.0), (-0.6, 1.0))
    with pytest.raises(ValueError, match="shape"):
        jr.ChartBox(0, (0.0,), (1.0,))
    with pytest.raises(TypeError, match="chart"):
        jr.ChartBox(0.5, (0, 0), (1, 1))
    with pytest.raises(ValueError, match="metric"):
        jr.SurfaceBall(jnp.zeros(3), 1.0, metric="manhattan")
    with pytest.raises(ValueError, match="radius"):
        jr.SurfaceBall(jnp.zeros(3), -1.0)
    geo = jr.SurfaceBall(jnp.array([1.0, 0.0, 0.0]), 0.3, "geodesic")
    with pytest.raises(ValueError, match="euclidean"):
        geo.margin(jr.Ellipsoid(1.0, 0.8, 1.3), jnp.zeros(2), 0)
    with pytest.raises(ValueError, match="chart 3"):
        jr.ChartBox(3, (0, 0), (1, 1)).margin(jr.Sphere(1.0), jnp.zeros(2), 0)


@pytest.fixture(scope="module")
def fingertip():
    return jr.plan(BALL, P0, PF, region1=BAND, n_save=401)


def test_fingertip_patch_respected(fingertip):
    res = fingertip
    # Algorithm 4.1's own path leaves the patch (its squares roll a quarter turn)
    plain = jr.plan(BALL, P0, PF, n_save=401)
    lat0 = _latitude(np.asarray(plain.trajectory.states), plain.trajectory.charts)
    assert np.abs(lat0).max() > 0.6
    assert res.status == "converged", res.message
    assert float(jr.config_error(BALL, res.trajectory.final, PF)) <= PLAN_TOL
    lat = _latitude(
        np.asarray(res.trajectory.states), np.asarray(res.trajectory.charts)
    )
    assert np.abs(lat).max() < 0.6
    chk = jr.pose_check(BALL, res.trajectory, res.corner_ts)
    assert float(chk.max_slip) < 2e-4 and float(chk.max_spin) < 2e-4


def test_region_unreachable(fingertip):
    # a target whose contact point is outside the patch cannot be reached inside it
    bad = jr.plan(BALL, P0, PF.at[0].set(0.9), region1=BAND, n_save=401)
    assert bad.result == jr.RESULTS.region_unreachable
    assert bad.status == "region_unreachable"
    assert "regions" in bad.message


def test_cli_region_syntax():
    from jaxroll._cli._common import CLIError
    from jaxroll._cli._plan import parse_region

    band = parse_region("box:chart=0,u=-0.6:0.6", "--region1")
    s = jr.Sphere(1.0)
    np.testing.assert_allclose(
        float(band.margin(s, jnp.array([0.2, 2.5]), 0)), 0.4, atol=1e-6
    )
    ball = parse_region("ball:x=1,y=0,z=0,radius=0.5,metric=geodesic", "--region1")
    np.testing.assert_allclose(
        float(ball.margin(s, jnp.array([0.0, 0.0]), 0)), 0.5, atol=1e-6
    )
    for bad in ("box:u=1", "cube:u=1:2", "ball:u=1,radius=1", "box:w=0:1"):
        with pytest.raises(CLIError, match="--region1"):
            parse_region(bad, "--region1")


@pytest.mark.skipif(not FLOAT64, reason="plans to 1e-9 need float64")
def test_fingertip_example(fingertip):
    """examples/fingertip.py --small (the same plans as above: compiled once)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "examples" / "fingertip.py"
    spec = importlib.util.spec_from_file_location("example_fingertip", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.main(["--small"])
    assert out["status"] == "converged" and out["error"] <= 1e-9
    assert out["max_latitude"] < 0.6 < out["plain_max_latitude"]
    assert out["slip"] < 2e-4 and out["spin"] < 2e-4


def test_region_that_holds_the_plan_keeps_it():
    """A region every sample is already inside (a ball of radius 100 on the plane):
    the planner's own plan comes back unchanged, not re-optimised."""
    plain = jr.plan(BALL, P0, PF, n_save=401)
    table = jr.SurfaceBall(jnp.zeros(3), 100.0)
    same = jr.plan(BALL, P0, PF, n_save=401, region2=table)
    assert same.status == "converged"
    np.testing.assert_array_equal(same.trajectory.states, plain.trajectory.states)
    assert [s.role for s in same.segments] == [s.role for s in plain.segments]
    assert "shortened" not in [s.role for s in same.segments]
