"""The disk on the plane (the paper's Example 2.5) as a full citizen.

Its configuration `(u1, x, y, psi)` is 4-dimensional and controllable (Example
3.3: `X1, X2, [X1, X2], [X2, [X1, X2]]` span it). `jr.plan` reaches any target with
`jr.DiskPlanePlanner` (turn, roll straight, one circle for the rim angle, turn),
`jr.lift` follows a plane curve, and both pass the no-slip check of their poses.

    python examples/disk_plan.py [--small]
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="fewer samples")
    args = ap.parse_args(argv)
    n = 201 if args.small else 801
    pair = jr.ContactPair(jr.Disk(0.5), jr.Plane())
    gv = jr.growth_vector(pair, jnp.array([0.3, 0.0, 0.0, 0.2]))
    print(f"growth vector {tuple(int(x) for x in gv.growth)} (Example 3.3: rank 4)")
    p0 = jnp.array([0.0, 0.0, 0.0, 0.0])
    pf = jnp.array([2.0, 1.5, -0.7, 1.0])
    plan = jr.plan(pair, p0, pf, n_save=n)
    check = jr.pose_check(pair, plan.trajectory, plan.corner_ts)
    print(
        f"plan: {plan.status}, error {float(plan.error):.1e}, rolled length {float(plan.length):.4f}"
    )
    print(f"  relative slip from the poses {float(check.max_slip):.1e}")
    circle = jr.curves.Circle([0.0, 1.0], 1.0, phase=-jnp.pi / 2)
    lift = jr.lift(pair, p0, circle, n_save=n)
    print(
        f"lift around a unit circle: rim turned {float(lift.final_state[0]):.6f} "
        f"(2 pi / r = {2 * np.pi / 0.5:.6f}), heading {float(lift.final_state[3]):.6f}"
    )
    return {
        "growth": tuple(int(x) for x in gv.growth),
        "status": plan.status,
        "error": float(plan.error),
        "slip": float(check.max_slip),
        "rim": float(lift.final_state[0]),
    }


if __name__ == "__main__":
    main()
