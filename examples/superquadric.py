"""A fingertip (a ball) rolling on a superquadric object, with no chart written by hand.

`jr.Superquadric(a, b, c, e1, e2)` is the body of its inside-outside function; the
library builds its atlas (six central-projection charts) and its geometry from the
function's gradient and Hessian. This script prints the curvatures at a few points,
rolls a ball of radius 0.3 along a path that crosses from the `+x` chart into the `+y`
chart, checks the motion for slip and spin from the poses alone (`jr.pose_check`),
and (without `--small`) plans a rolling path on the plane for the superquadric with
`e1 = e2 = 1` (strictly convex; about 4 CPU-minutes to compile and run).

    python examples/superquadric.py [--small]
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", action="store_true", help="lift only (fast)")
    args = parser.parse_args(argv)

    body = jr.Superquadric(1.0, 0.8, 0.6, 0.5, 0.5)  # x^4 + (y/.8)^4 + (z/.6)^4 <= 1
    finger = jr.Sphere(0.3)
    pair = jr.ContactPair(finger, body)

    print("superquadric x^4 + (y/0.8)^4 + (z/0.6)^4 <= 1, six charts +x -x +y -y +z -z")
    for name, x in [
        ("face centre (1, 0, 0)", [1.0, 0.0, 0.0]),
        ("rounded edge", [0.8, 0.64, 0.0]),
        ("near a corner", [0.7, 0.56, 0.42]),
    ]:
        chart, q = body.locate(body.project(jnp.asarray(x)))
        g = jr.geometry(body, q, chart)
        print(
            f"  {name:22s} chart {int(chart)}  K = {float(g.gaussian_curvature):9.4f}"
            f"  H = {float(g.mean_curvature):8.4f}"
        )

    p0 = jnp.asarray([0.1, 0.2, 0.2, -0.1, 0.3])  # (u1, v1, u2, v2, psi), charts (0, 0)
    path = jr.curves.Polyline(jnp.asarray([[0.2, -0.1], [1.1, 0.3], [1.1, 1.1]]))
    traj = jr.lift(pair, p0, path, n_save=201)
    check = jr.pose_check(pair, traj, path.jump_ts)
    end = body.embed(traj.final_state[2:4], int(traj.final_charts[1]))
    end_error = float(jnp.linalg.norm(end - body.embed(path(1.0), 0)))
    charts = sorted(set(np.asarray(traj.charts)[:, 1].tolist()))
    print(
        f"lift across charts {charts} of the object: max slip {float(check.max_slip):.1e},"
        f" max spin {float(check.max_spin):.1e}, end error {end_error:.1e}"
    )
    out = {
        "max_slip": float(check.max_slip),
        "max_spin": float(check.max_spin),
        "end_error": end_error,
    }
    if not args.small:
        # A plan (the default planner for a strictly convex body on the plane): the
        # superquadric with e1 = e2 = 1 through the same implicit route.
        egg = jr.ContactPair(jr.Superquadric(1.0, 0.8, 1.3, 1.0, 1.0), jr.Plane())
        p0 = jr.Config(jnp.asarray([0.2, 0.1, 0.0, 0.0, 0.0]), (4, 0))
        pf = jr.Config(jnp.asarray([-0.1, 0.3, 1.0, 0.5, 0.7]), (4, 0))
        plan = jr.plan(egg, p0, pf)
        pcheck = jr.pose_check(egg, plan.trajectory, plan.corner_ts)
        print(
            f"plan on the plane to {np.asarray(pf.coords).tolist()}: {plan.status}, "
            f"error {float(plan.error):.1e}, max slip {float(pcheck.max_slip):.1e}"
        )
        out["plan_status"] = plan.status
    return out


if __name__ == "__main__":
    main()
