"""The disk on the plane (the paper's Example 2.5) as a full citizen: commanded
motion by `jr.roll` against the closed form of constant inputs (a circle), the
no-slip check of its poses, contact-breaking commands as result codes, and plans
that reach their targets (Example 3.3: the 4-dimensional configuration space is
controllable)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxroll as jr

# float64 tolerances, and float32's (CI's float32 pass runs this file too): the
# integration's (`tol`), exact arithmetic's (`exact`), the pose check's slip.
FLOAT64 = jax.config.jax_enable_x64
TOL = 1e-9 if FLOAT64 else 2e-4
EXACT = 1e-12 if FLOAT64 else 2e-6
SLIP = 1e-6 if FLOAT64 else 2e-2


@pytest.fixture(scope="module")
def disk():
    return jr.ContactPair(jr.Disk(0.7), jr.Plane())


def test_constant_inputs_roll_a_circle(disk):
    """Drive `a = u1'` and steer `b = psi'` constant: `psi = psi0 + b t` and the
    contact point runs on a circle of radius `r a / b`, `(x, y)' = r a (cos psi,
    -sin psi)`; the poses do not slip, and their spin about the normal is `b`."""
    r, a, b = 0.7, 1.3, -0.8
    p0 = jnp.array([0.4, 0.5, -0.2, 0.3])
    traj = jr.roll(disk, p0, jnp.array([0.0, -a, b]), t1=2.0, n_save=401)
    assert traj.result == jr.RESULTS.successful
    t = np.asarray(traj.ts)
    psi = 0.3 + b * t
    rho = r * a / b
    expected = np.stack(
        [
            0.4 + a * t,
            0.5 + rho * (np.sin(psi) - np.sin(0.3)),
            -0.2 + rho * (np.cos(psi) - np.cos(0.3)),
            psi,
        ],
        -1,
    )
    np.testing.assert_allclose(traj.states, expected, atol=TOL)
    np.testing.assert_allclose(traj.final_length, r * a * 2.0, atol=TOL)
    check = jr.pose_check(disk, traj)
    # finite differences of states interpolated to ~rtol = 1e-9, over dt = 0.005
    assert check.max_slip < SLIP
    np.testing.assert_allclose(check.spin, abs(b), atol=10 * TOL)


def test_tipping_or_normal_slip_breaks_contact(disk):
    p0 = jnp.zeros(4)
    traj = jr.roll(disk, p0, jnp.array([0.1, 1.0, 0.0]), n_save=3, throw=False)
    assert jr.result_name(traj.result) == "breaks_contact"
    with pytest.raises(jr.JaxrollError, match="upright"):
        jr.roll(disk, p0, jnp.array([0.1, 1.0, 0.0]), n_save=3)
    traj = jr.roll(
        disk,
        p0,
        jnp.array([0.0, 1.0, 0.0]),
        jnp.array([0.0, 0.0, 0.2]),
        n_save=3,
        throw=False,
    )
    assert jr.result_name(traj.result) == "breaks_contact"


def test_sideways_slip_moves_across_heading(disk):
    """Slip `v_y` along obj1's y1 (the axle) with the rolling at rest moves the
    contact point by `v_y t` along y1 as the pose places it in the plane."""
    p0 = jnp.array([0.3, 0.1, 0.2, 0.8])
    traj = jr.roll(disk, p0, jnp.zeros(3), jnp.array([0.0, 0.5]), t1=1.0, n_save=5)
    F1, _, _, _ = disk.contact_frames(p0)
    y1 = np.asarray(disk.pose(p0))[:3, :3] @ np.asarray(F1)[:, 1]
    assert abs(y1[2]) < EXACT
    expected = np.asarray(p0) + np.concatenate([[0.0], 0.5 * y1[:2], [0.0]])
    np.testing.assert_allclose(traj.final_state, expected, atol=EXACT)


@pytest.fixture(scope="module")
def disk_plans(disk):
    rng = np.random.default_rng(3)
    starts = rng.uniform(-2, 2, size=(3, 4))
    targets = rng.uniform(-2, 2, size=(3, 4))
    # One target straight ahead with the same rim angle and heading (no circle, no
    # turn), one at the start's point (turns and a circle only).
    targets[1] = starts[1] + np.array(
        [0.0, 1.0 * np.cos(starts[1, 3]), -np.sin(starts[1, 3]), 0.0]
    )
    targets[1, 0] = starts[1, 0] + 1.0 / 0.7
    targets[2, 1:3] = starts[2, 1:3]
    return [
        (s, f, jr.plan(disk, jnp.asarray(s), jnp.asarray(f)))
        for s, f in zip(starts, targets, strict=True)
    ]


def test_default_planner_for_the_disk(disk):
    assert isinstance(jr.default_planner(disk), jr.DiskPlanePlanner)


def test_disk_plans_reach_their_targets(disk, disk_plans):
    for s, f, plan in disk_plans:
        assert plan.status == "converged", plan.message
        assert float(plan.error) < TOL
        assert float(jr.config_error(disk, plan.trajectory.final, f)) < TOL
        np.testing.assert_allclose(plan.trajectory.states[0], s, atol=EXACT)
        check = jr.pose_check(disk, plan.trajectory, plan.corner_ts)
        assert check.max_slip < SLIP
        np.testing.assert_allclose(plan.length, plan.trajectory.final_length, atol=TOL)


def test_disk_plan_straight_ahead_is_just_the_line(disk_plans):
    s, f, plan = disk_plans[1]
    np.testing.assert_allclose(plan.length, 1.0, atol=EXACT)
    # no turn: the heading never changes
    np.testing.assert_allclose(plan.trajectory.states[:, 3], s[3], atol=TOL)


def test_disk_plan_time_has_no_idle_stretch(disk, disk_plans):
    """Time is proportional to motion (rolled length plus r times the turned
    angle): the disk moves or turns in every interval of the time axis."""
    _, _, plan = disk_plans[0]
    st = np.asarray(plan.trajectory.states)
    step = 0.7 * np.abs(np.diff(st[:, 0])) + 0.7 * np.abs(np.diff(st[:, 3]))
    assert np.all(step > 0)
    # the same motion per sample (a sample across a knot may reverse and count less)
    np.testing.assert_allclose(
        np.median(step), np.max(step), rtol=1e-6 if FLOAT64 else 1e-3
    )


def test_rolling_fields_are_rolls(disk):
    """`pair.rolling_fields` (drive, steer) against `jr.roll` with omega = (0, -1,
    0) and (0, 0, 1) over a short time: the first-order change."""
    p0 = jnp.array([0.2, 0.1, -0.3, 0.6])
    X = disk.rolling_fields(p0)
    h = 1e-4 if FLOAT64 else 1e-2
    drive = jr.roll(disk, p0, jnp.array([0.0, -1.0, 0.0]), t1=h, n_save=2)
    steer = jr.roll(disk, p0, jnp.array([0.0, 0.0, 1.0]), t1=h, n_save=2)
    # first order in h (the drive turns the path), and float32's rounding over h
    np.testing.assert_allclose((drive.final_state - p0) / h, X[:, 0], atol=h)
    np.testing.assert_allclose(
        (steer.final_state - p0) / h, X[:, 1], atol=1e-12 if FLOAT64 else 1e-4
    )


@pytest.mark.skipif(
    not FLOAT64,
    reason="the CLI turns on float64 for the whole process (jax_enable_x64)",
)
def test_cli_roll_disk(tmp_path, capsys):
    """`jaxroll roll` for the disk: a straight piece then a circle piece (drive 1,
    steer 1 for 2 s, radius r a / b = 1), against the closed form."""
    import json

    from jaxroll import _cli

    code = _cli.main(
        [
            "--no-cache",
            "roll",
            "--obj1",
            "disk:radius=1",
            "--p0",
            "0,0,0,0",
            "--omega",
            "0,-1,0; 0,-1,1",
            "--knots",
            "0,1",
            "--t1",
            "3",
            "--out",
            str(tmp_path),
            "--no-picture",
            "--json",
        ]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    expected = [3.0, 1.0 + np.sin(2.0), np.cos(2.0) - 1.0, 2.0]
    np.testing.assert_allclose(out["final_state"], expected, atol=TOL)
    np.testing.assert_allclose(out["length"], 3.0, atol=TOL)
    saved = json.loads((tmp_path / "roll.json").read_text())
    assert np.asarray(saved["trajectory"]["states"]).shape == (201, 4)


def test_disk_lift_along_plane_curves(disk):
    """`jr.lift` for the disk follows a plane curve: along a circle of radius R the
    rim turns by `s / r` and the heading by the curve's tangent angle; the poses do
    not slip; a square's corners are turns in place (u1 and the point stay)."""
    R = 0.8
    circle = jr.curves.Circle([0.0, R], R, phase=-jnp.pi / 2)  # from the origin
    p0 = jnp.array([0.2, 0.0, 0.0, 0.1])  # heading within 90 deg of +x: forward
    traj = jr.lift(disk, p0, circle, n_save=201)
    t = np.asarray(traj.ts)
    theta = 2 * np.pi * t  # tangent angle, from +x counter-clockwise
    np.testing.assert_allclose(
        traj.states[:, 0], 0.2 + 2 * np.pi * R * t / 0.7, atol=TOL
    )
    np.testing.assert_allclose(traj.states[:, 3], -theta, atol=TOL)
    np.testing.assert_allclose(traj.final_length, 2 * np.pi * R, atol=TOL)
    assert jr.pose_check(disk, traj).max_slip < SLIP
    # steering rate psi' = -2 pi, drive -omega_y = u1' = 2 pi R / r
    np.testing.assert_allclose(traj.omega[:, 2], -2 * np.pi, atol=TOL)
    np.testing.assert_allclose(-traj.omega[:, 1], 2 * np.pi * R / 0.7, atol=TOL)

    square = jr.curves.Polyline(jnp.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0.0]]))
    p0 = jnp.array([0.0, 0.0, 0.0, jnp.pi])  # heading -x: rolls backwards
    # (samples off the corners: the heading jumps there, and a stencil ending at a
    # jump is not left out by pose_check)
    sq = jr.lift(disk, p0, square, n_save=82)
    np.testing.assert_allclose(sq.final_state[:3], [-4 / 0.7, 0.0, 0.0], atol=TOL)
    # three left turns of the path, and the heading continued from pi
    np.testing.assert_allclose(sq.final_state[3], np.pi - 3 * np.pi / 2, atol=TOL)
    assert jr.pose_check(disk, sq, square.jump_ts).max_slip < SLIP
    bad = jr.lift(disk, jnp.array([0.0, 0.5, 0.0, 0.0]), square, n_save=3, throw=False)
    assert jr.result_name(bad.result) == "curve_mismatch"


@pytest.mark.skipif(
    not FLOAT64,
    reason="the example turns on float64 for the whole process (jax_enable_x64)",
)
def test_example_disk_plan():
    """examples/disk_plan.py at --small."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "examples" / "disk_plan.py"
    spec = importlib.util.spec_from_file_location("example_disk_plan", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.main(["--small"])
    assert out["growth"] == (2, 3, 4)
    assert out["status"] == "converged" and out["error"] < TOL
    assert out["slip"] < 10 * SLIP
    np.testing.assert_allclose(out["rim"], 4 * np.pi, atol=TOL)


def test_disk_plan_keeps_to_a_region_of_the_table():
    """`region2` for the disk: the default plan's circle leaves the box around start
    and target, the planner's variants (circle at the start / after the straight
    roll / at the end, either side, short or long) find one inside; every rolled
    sample is checked against the box here with NumPy, and a box too thin for any
    circle is reported as "region_unreachable"."""
    disk = jr.ContactPair(jr.Disk(0.7), jr.Plane())
    p0, pf = jnp.zeros(4), jnp.array([1.0, 2.0, -1.0, 0.5])
    lo, hi = np.array([-0.3, -1.05]), np.array([2.05, 0.05])
    free = jr.plan(disk, p0, pf)
    xy = np.asarray(free.trajectory.states[:, 1:3])
    assert not np.all((xy > lo) & (xy < hi)), "the default plan must leave the box"

    res = jr.plan(disk, p0, pf, region2=jr.ChartBox(0, lo, hi))
    assert res.status == "converged", res.message
    assert float(jr.config_error(disk, res.trajectory.final, pf)) < TOL
    xy = np.asarray(res.trajectory.states[:, 1:3])
    assert np.all((xy > lo) & (xy < hi))
    assert jr.pose_check(disk, res.trajectory, res.corner_ts).max_slip < SLIP
    # The same rim change on a circle on the other side: the same rolled length.
    np.testing.assert_allclose(res.length, free.length, rtol=EXACT)

    # A ball that holds the default plan keeps it.
    ball = jr.SurfaceBall(jnp.array([1.0, -0.5, 0.0]), 1.6)
    same = jr.plan(disk, p0, pf, region2=ball)
    assert same.status == "converged"
    np.testing.assert_allclose(same.trajectory.states, free.trajectory.states)

    thin = jr.ChartBox(0, (-0.01, -1.01), (2.01, 0.01))
    bad = jr.plan(disk, p0, pf, region2=thin)
    assert bad.status == "region_unreachable"
    assert bad.result == jr.RESULTS.region_unreachable

    with pytest.raises(ValueError, match="region1"):
        jr.plan(disk, p0, pf, region1=jr.ChartBox(0, (-1, -1), (1, 1)))
    with pytest.raises(ValueError, match="objective"):
        jr.plan(disk, p0, pf, objective="length")


def test_disk_lift_many_matches_a_loop_of_lifts():
    """`jr.lift_many` for the disk (configurations (B, 4)): the same end states as
    one `jr.lift` per element, and the closed form (a unit square's two sides: the
    rim turns by the rolled length 2 over r, the heading by -pi/2 at the corner)."""
    disk = jr.ContactPair(jr.Disk(0.7), jr.Plane())
    square = jr.curves.Polyline(jnp.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]))
    p0s = jnp.zeros((3, 4)).at[:, 0].set(jnp.array([0.0, 0.3, 0.6]))
    many = jr.lift_many(disk, p0s, [square] * 3, n_save=5)
    for i in range(3):
        one = jr.lift(disk, p0s[i], square, n_save=5)
        np.testing.assert_allclose(many.final_state[i], one.final_state, atol=EXACT)
    expect = np.stack(
        [
            np.asarray(p0s[:, 0]) + 2 / 0.7,
            np.ones(3),
            np.ones(3),
            -np.pi / 2 * np.ones(3),
        ],
        axis=1,
    )
    np.testing.assert_allclose(many.final_state, expect, atol=10 * TOL)
    with pytest.raises(ValueError, match=r"coords \(3, 4\)"):
        jr.lift_many(disk, jnp.zeros((3, 5)), [square] * 3)
