"""Commanded motion (`jr.roll`): a ball fingertip commanded in angular velocity.

A unit ball on the plane is driven by a piecewise-constant angular velocity given
in the world (`frame="body2"`: the plane's frame), with a constant slip and a spin,
over 0 <= t <= 3. The contact point crosses a pole of the ball's chart 0 (the solve
switches chart on the way) and the commanded slip and spin are recovered from the
sampled poses alone (finite differences; docs/math.md sections 2 and 3).

    python examples/roll_commanded.py [--small]
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402


def recovered(pair, traj):
    """World angular velocity and slip of the material contact point, from
    five-point differences of the poses (uniform save times)."""
    ts, g = np.asarray(traj.ts), np.asarray(traj.poses)
    h = ts[1] - ts[0]
    dg = (-g[4:] + 8 * g[3:-1] - 8 * g[1:-3] + g[:-4]) / (12 * h)
    R, dR, do = g[2:-2, :3, :3], dg[:, :3, :3], dg[:, :3, 3]
    W = np.einsum("nij,nkj->nik", dR, R)
    w = 0.5 * np.stack(
        [W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], -1
    )
    _, c1, _, _ = jax.vmap(lambda s, c: pair.contact_frames(jr.Config(s, c)))(
        traj.states[2:-2], traj.charts[2:-2]
    )
    slip = np.einsum("nij,nj->ni", dR, np.asarray(c1)) + do
    return ts[2:-2], w, slip


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="fewer samples")
    args = ap.parse_args(argv)
    n = 151 if args.small else 601
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    p0 = jnp.array([0.0, 0.0, 0.0, 0.0, 0.0])
    # World angular velocity: roll about the world y axis (through the ball's chart
    # poles' meridian), then add a spin about the normal, then roll about x.
    knots = jnp.array([0.0, 1.0, 2.0])
    omega_world = jnp.array([[0.0, 1.2, 0.0], [0.0, 1.2, 0.6], [0.8, 0.0, 0.0]])
    slip_world = jnp.array([0.05, -0.1, 0.0])
    omega = jr.PiecewiseConstant(knots, omega_world)
    traj = jr.roll(pair, p0, omega, slip_world, t1=3.0, n_save=n, frame="body2")
    ts, w, slip = recovered(pair, traj)
    w_cmd = np.asarray(jax.vmap(omega)(jnp.asarray(ts)))
    away = np.all(
        np.abs(ts[:, None] - np.asarray(knots)[None, 1:]) > 2.5 * (ts[1] - ts[0]),
        axis=1,
    )
    err_w = float(np.max(np.abs(w - w_cmd)[away]))
    err_v = float(np.max(np.abs(slip - np.asarray(slip_world))[away]))
    charts = np.asarray(traj.charts[:, 0])
    print(
        f"result {jr.result_name(traj.result)}; chart of the ball: {sorted(set(charts.tolist()))}"
    )
    print(f"commanded omega recovered from the poses to {err_w:.1e}")
    print(f"commanded slip recovered from the poses to  {err_v:.1e}")
    print(
        f"final configuration {np.round(np.asarray(traj.final_state), 6).tolist()}, charts {np.asarray(traj.final_charts).tolist()}"
    )
    return {
        "result": jr.result_name(traj.result),
        "omega_error": err_w,
        "slip_error": err_v,
        "charts": sorted(set(charts.tolist())),
    }


if __name__ == "__main__":
    main()
