"""A fingertip rolled to a target with its usable patch respected.

A robot fingertip is a ball of radius 1 whose usable skin is the band |u1| < 0.6 of
its chart 0 (latitude below 0.6 rad: the rest is the finger's nail and its joint).
It rolls on a flat object (the plane) from p0 to pf. Algorithm 4.1's plan rolls
the ball a quarter turn per Lemma 4.1 square, far off the patch; with
`region1=jr.ChartBox(0, (-0.6, -inf), (0.6, inf))` the plan is re-optimised with
the patch as a constraint (`jr.shorten`'s machinery), every sample of the returned
trajectory is checked inside, and a target off the patch is reported as
`region_unreachable` instead of being reached by leaving it.

    python examples/fingertip.py [--small] [--picture fingertip.png]
"""

import argparse
import os

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402

PATCH = jr.ChartBox(0, (-0.6, -np.inf), (0.6, np.inf))
P0 = jnp.array([0.1, 0.0, 0.0, 0.0, 0.0])
PF = jnp.array([-0.3, 1.2, 2.0, -1.0, 0.5])


def latitude(states, charts):
    """Latitude of the fingertip's contact point (chart 0's u), from the unit
    sphere's two chart formulas (chart 0: z = sin u; chart 1: z = cos u sin v)."""
    states, charts = np.asarray(states), np.asarray(charts)
    u, v = states[:, 0], states[:, 1]
    return np.arcsin(np.where(charts[:, 0] == 0, np.sin(u), np.cos(u) * np.sin(v)))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--small",
        action="store_true",
        default=os.environ.get("JAXROLL_EXAMPLES_SMALL") == "1",
        help="the patch-respecting plan only (a smoke test)",
    )
    ap.add_argument("--picture", help="save the plan's picture here (matplotlib)")
    args = ap.parse_args(argv)
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())

    plain = jr.plan(pair, P0, PF, n_save=401)
    lat0 = latitude(plain.trajectory.states, plain.trajectory.charts)
    print(f"Algorithm 4.1: {plain}")
    print(f"  max |latitude| of the contact point {np.abs(lat0).max():.3f} (patch 0.6)")

    res = jr.plan(pair, P0, PF, region1=PATCH, n_save=401)
    lat = latitude(res.trajectory.states, res.trajectory.charts)
    chk = jr.pose_check(pair, res.trajectory, res.corner_ts)
    print(f"with the patch: {res}")
    print(
        f"  max |latitude| {np.abs(lat).max():.3f} < 0.6 at all "
        f"{lat.shape[0]} samples; error {float(res.error):.1e}; no slip "
        f"{float(chk.max_slip):.1e}, no spin {float(chk.max_spin):.1e}"
    )
    out = {
        "status": res.status,
        "error": float(res.error),
        "max_latitude": float(np.abs(lat).max()),
        "plain_max_latitude": float(np.abs(lat0).max()),
        "slip": float(chk.max_slip),
        "spin": float(chk.max_spin),
        "length": float(res.length),
        "plain_length": float(plain.length),
    }
    if args.picture:
        from jaxroll import viz

        viz.plan_figure(pair, res, path=args.picture)
        print(f"  wrote {args.picture}")
    if args.small:
        return out

    off = jr.plan(pair, P0, PF.at[0].set(0.9), region1=PATCH, n_save=401)
    print(f"a target off the patch (u1 = 0.9): status {off.status!r}")
    print(f"  {off.message}")
    out["off_patch_status"] = off.status
    return out


if __name__ == "__main__":
    main()
