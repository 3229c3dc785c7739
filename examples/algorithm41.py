"""Algorithm 4.1 of Li & Canny (1990) end to end: path planning for a ball rolling
on the plane (docs/math.md section 7).

Step 1 rolls straight to the target's contact point on the plane; Step 2 rolls
around closed plane polygons (Lemma 4.1 squares, then one Step 2B polygon) that
move the contact point on the ball to the target's; Step 3 rolls around a loop that
is closed on the plane and on the ball and turns psi by what is left. `jr.plan`
does all three; this checks each step, the physical no-slip/no-spin condition of
the whole path, and (without --small) the batched planner on many targets.

    python examples/algorithm41.py [--small] [--picture plan.png]
"""

import argparse
import os

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402


def random_configs(rng, n):
    u1 = rng.uniform(-1, 1, (n, 2)) * np.array([1.3, 3.0])
    u2 = rng.normal(0, 1.0, (n, 2))
    psi = rng.uniform(-np.pi, np.pi, (n, 1))
    return np.concatenate([u1, u2, psi], 1)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--small",
        action="store_true",
        default=os.environ.get("JAXROLL_EXAMPLES_SMALL") == "1",
        help="one plan (a smoke test)",
    )
    ap.add_argument("--picture", help="save the plan's picture here (matplotlib)")
    args = ap.parse_args(argv)
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    p0 = jr.Config(jnp.zeros(5))
    pf = jr.Config(jnp.array([0.5, 1.0, 2.0, -1.0, 0.3]))
    plan = jr.plan(pair, p0, pf)
    print(f"plan from p0 = {np.asarray(p0.coords)} to pf = {np.asarray(pf.coords)}")
    print(f"  {plan}")
    out = {"status": plan.status, "error": float(plan.error)}

    # Each step does its job: the segments' polylines, checked in closed form.
    segs = plan.segments
    step1 = np.asarray(segs[0].curve.vertices)
    print(
        f"  Step 1 ends on the target's plane point: |u2 - u2f| = "
        f"{np.linalg.norm(step1[-1] - np.asarray(pf.u2)):.1e}"
    )
    for s in segs[1:]:
        v = np.asarray(s.curve.vertices)
        moved = np.linalg.norm(np.diff(v, axis=0), axis=1).sum() > 0
        print(
            f"  {s.role:8s} polygon closed on the plane: {np.allclose(v[0], v[-1])}"
            f"{'' if moved else ' (unused: a null polygon)'}"
        )
    chk = jr.pose_check(pair, plan.trajectory, corners=plan.corner_ts)
    print(
        f"  no slip: {float(chk.max_slip):.1e}, no spin: {float(chk.max_spin):.1e} "
        "(relative, from finite differences of the poses)"
    )
    out["slip"], out["spin"] = float(chk.max_slip), float(chk.max_spin)
    if args.picture:
        from jaxroll import viz

        viz.plan_figure(pair, plan, path=args.picture)
        print(f"  wrote {args.picture}")
    if args.small:
        return out

    n = 256
    rng = np.random.default_rng(0)
    p0s, pfs = random_configs(rng, n), random_configs(rng, n)
    plans = jr.plan_many(pair, jnp.asarray(p0s), jnp.asarray(pfs))
    err = np.asarray(plans.error)
    ok = np.asarray(plans.result == jr.RESULTS.successful)
    print(
        f"\nbatched: {n} random plans in one program, {ok.mean():.1%} converged, "
        f"median error {np.median(err):.1e}, max {err.max():.1e}, median length "
        f"{np.median(np.asarray(plans.length)):.2f}"
    )
    out["batch_success"] = float(ok.mean())
    return out


if __name__ == "__main__":
    main()
