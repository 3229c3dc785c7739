"""Pictures (`jr.viz`): each draws what it is given (line data checked against the
trajectory and closed forms), returns its figure and saves it.

The trajectory is built in closed form, not planned: the unit ball rolling along the
plane's x axis from p0 = 0 has `u1 = (s, 0)`, `u2 = (s, 0)`, `psi = 0` (its contact
point moves along the great circle `f(s, 0) = (cos s, 0, sin s)`)."""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxroll as jr
from jaxroll import viz

# float32 rounding of rolled lengths and drawn points
EXACT = 1e-12 if jnp.zeros(()).dtype == jnp.float64 else 1e-6

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

N = 41
BALL = jr.ContactPair(jr.Sphere(1.0), jr.Plane())


def straight_roll(pair, n=N, seg_end=0.5):
    ts = jnp.linspace(0.0, 1.0, n)
    states = jnp.stack([ts, 0 * ts, ts, 0 * ts, 0 * ts], axis=1)
    charts = jnp.zeros((n, 2), jnp.int32)
    poses = jax.vmap(lambda p: pair.pose(p, check=False))(states)
    omega = jnp.stack([0 * ts, -1.0 + 0 * ts], axis=1)
    traj = jr.Trajectory(
        ts=ts,
        states=states,
        charts=charts,
        poses=poses,
        omega=omega,
        length=ts,
        final_state=states[-1],
        final_charts=charts[-1],
        final_length=ts[-1],
        result=jr.RESULTS.successful,
        num_steps=jnp.asarray(2),
    )
    segments = (
        jr.Segment("step 1", jr.curves.Polyline(jnp.array([[0.0, 0], [seg_end, 0]]))),
        jr.Segment("bracket", jr.curves.Polyline(jnp.array([[seg_end, 0], [1.0, 0]]))),
    )
    return jr.Plan(
        result=jr.RESULTS.successful,
        error=jnp.asarray(0.0),
        trajectory=traj,
        segments=segments,
        length=jnp.asarray(1.0),
        p0=jr.Config(states[0]),
        pf=jr.Config(states[-1]),
    )


@pytest.fixture(scope="module")
def plan():
    return straight_roll(BALL)


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


def test_import_does_not_load_matplotlib():
    code = "import sys, jaxroll; assert 'matplotlib' not in sys.modules, 'imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_missing_matplotlib_is_a_clear_error(monkeypatch, plan):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ImportError, match=r"pip install 'jaxroll\[viz\]'"):
        viz.plane_trace(plan)


def test_segment_ranges(plan):
    # polyline segments joined with a knot per vertex: t = 0.5 at the joint
    assert viz.segment_ranges(plan) == [("step 1", 0.0, 0.5), ("bracket", 0.5, 1.0)]
    # lengths 0.4 and 0.6 that do not match the knots: located by rolled length
    other = straight_roll(BALL, seg_end=0.4)
    (r1, a1, b1), (r2, a2, b2) = viz.segment_ranges(other, BALL)
    assert (r1, r2) == ("step 1", "bracket")
    assert a1 == 0.0 and b2 == 1.0
    assert b1 == pytest.approx(0.4, abs=EXACT) and a2 == b1


def test_plane_trace(plan, tmp_path):
    path = tmp_path / "trace.png"
    fig = viz.plane_trace(plan, BALL, path=path)
    assert path.read_bytes()[:4] == b"\x89PNG"
    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    for role, (x0, x1) in (("step 1", (0.0, 0.5)), ("bracket", (0.5, 1.0))):
        ln = lines[role]
        assert np.allclose(ln.get_xdata(), [x0, x1]) and np.allclose(ln.get_ydata(), 0)
        assert matplotlib.colors.same_color(ln.get_color(), viz.role_color(role))
    assert np.allclose(lines["start"].get_xydata(), [[0.0, 0.0]])
    assert np.allclose(lines["target"].get_xydata(), [[1.0, 0.0]])
    assert "converged" in ax.get_title()


def test_contact_curve_on_the_ball(plan, tmp_path):
    fig = viz.contact_curve(BALL, plan, path=tmp_path / "c.png")
    ax = fig.axes[0]
    curves = [ln for ln in ax.get_lines() if ln.get_label() in ("step 1", "bracket")]
    x, y, z = np.concatenate([np.stack(ln.get_data_3d(), 1) for ln in curves]).T
    s = np.arctan2(z, x)
    assert np.allclose(x, np.cos(s)) and np.allclose(y, 0) and np.allclose(z, np.sin(s))
    assert s.min() == pytest.approx(0.0, abs=EXACT)
    assert s.max() == pytest.approx(1.0, abs=EXACT)  # rolled length 1 on a unit ball
    assert (tmp_path / "c.png").stat().st_size > 0
    with pytest.raises(ValueError, match="obj1"):
        viz.contact_curve(BALL, plan, body="obj3")


def test_time_series(plan):
    fig = viz.time_series(plan)
    ax_psi, ax_in = fig.axes
    (psi,) = ax_psi.get_lines()
    assert np.allclose(psi.get_ydata(), 0.0)
    wx, wy = ax_in.get_lines()[:2]
    assert np.allclose(wx.get_ydata(), 0.0) and np.allclose(wy.get_ydata(), -1.0)
    assert np.allclose(wx.get_xdata(), np.linspace(0, 1, N))


def _inside_figure(fig) -> None:
    """Every drawn artist (titles, labels, 3-d tick labels, legends) lies within the
    figure, and none reaches into another axes' panel: what `tight_layout` would have ensured,
    checked on the fixed margins that replace it."""
    from PIL import Image  # noqa: F401  (matplotlib's PNG writer needs pillow)

    renderer = fig.canvas.get_renderer()
    fig.draw(renderer)
    w, h = fig.bbox.width, fig.bbox.height
    for ax in fig.axes:
        box = ax.get_tightbbox(renderer)
        assert box.x0 >= -1 and box.y0 >= -1, (ax.get_title(), box)
        assert box.x1 <= w + 1 and box.y1 <= h + 1, (ax.get_title(), box)
    # no axes' labels or titles reach into another's panel
    for a in fig.axes:
        for b in fig.axes:
            if a is not b:
                outer, panel = a.get_tightbbox(renderer), b.get_window_extent(renderer)
                assert not outer.overlaps(panel), (a.get_title(), b.get_title())


def test_plan_figure_panels(plan, tmp_path):
    from PIL import Image

    fig = viz.plan_figure(BALL, plan, path=tmp_path / "p.png")
    assert len(fig.axes) == 4  # trace, ball in 3-d, psi, inputs
    _inside_figure(fig)
    # saved uncropped: the figure's own size in pixels
    with Image.open(tmp_path / "p.png") as im:
        assert im.size == (round(fig.bbox.width), round(fig.bbox.height))
    pair2 = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))
    fig = viz.plan_figure(pair2, straight_roll(pair2), title="a ball on a ball\nof 2")
    assert len(fig.axes) == 5  # and obj2 in 3-d, as it is curved
    assert "obj2" in fig.axes[2].get_title()
    _inside_figure(fig)
    assert fig.get_tightbbox(fig.canvas.get_renderer()).y1 <= fig.bbox.height + 1


def test_loaded_plan_draws(plan, tmp_path):
    plan.save(tmp_path / "p.json")
    loaded = jr.load_plan(tmp_path / "p.json")
    fig = viz.plane_trace(loaded)
    got = {ln.get_label() for ln in fig.axes[0].get_lines()}
    assert {"step 1", "bracket", "start", "target"} <= got


def test_animate_writes_gif(plan, tmp_path):
    from PIL import Image

    path = tmp_path / "roll.gif"
    fig = viz.animate(BALL, plan, path, frames=5, fps=5, mesh=9)
    assert hasattr(fig, "animation")
    with Image.open(path) as im:
        assert im.n_frames == 5


def test_rank_map(tmp_path):
    rho = np.array([0.5, 1.0, 2.0])
    fig = viz.rank_map(
        rho,
        [0.3, 1e-17, 0.2],
        ranks=[5, 2, 5],
        dim=5,
        marks=[1.0],
        path=tmp_path / "r.png",
    )
    ax = fig.axes[0]
    line = ax.get_lines()[0]
    assert np.allclose(line.get_xdata(), rho)
    assert np.allclose(line.get_ydata(), [0.3, 1e-17, 0.2])
    assert ax.get_yscale() == "log"
    assert len(fig.axes) == 2  # the rank axis
    with pytest.raises(ValueError, match="same length"):
        viz.rank_map([1, 2], [1.0])


def test_batched_trajectory_is_refused(plan):
    batched = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), plan.trajectory)
    with pytest.raises(ValueError, match="index a batch first"):
        viz.plane_trace(batched)
    with pytest.raises(TypeError, match="jr.Plan or a jr.Trajectory"):
        viz.plane_trace(3)


def test_embedded_points_match_the_charts_closed_forms():
    # The pictures' points on a body (one compiled program per call): both charts
    # of a sphere of radius 2 in one call, against the docstring's formulas.
    from jaxroll._viz import _embed_points

    rng = np.random.default_rng(5)
    qs = rng.uniform([-1.4, -3.0], [1.4, 3.0], (7, 2))
    charts = np.array([0, 1, 1, 0, 1, 0, 0])
    u, v = qs[:, 0], qs[:, 1]
    chart0 = 2 * np.stack([np.cos(u) * np.cos(v), -np.cos(u) * np.sin(v), np.sin(u)], 1)
    chart1 = 2 * np.stack([-np.cos(u) * np.cos(v), np.sin(u), np.cos(u) * np.sin(v)], 1)
    want = np.where(charts[:, None] == 0, chart0, chart1)
    got = _embed_points(jr.Sphere(2.0), qs, charts)
    np.testing.assert_allclose(
        got, want, atol=1e-6 if got.dtype == np.float32 else 1e-14
    )
    plane = _embed_points(jr.Plane(), qs, 0)
    np.testing.assert_allclose(plane, np.concatenate([qs, np.zeros((7, 1))], 1))
