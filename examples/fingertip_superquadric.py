"""The showcase: a fingertip rolled on a boxy object to a target, its pad respected.

A robot fingertip is a ball of radius 0.3 whose usable skin (its pad) is the cap of
geodesic radius 0.45 (1.5 rad: its front hemisphere less a rim) about the point
(0.3, 0, 0) of its body frame; the rest is the finger's nail and joint. The object
is the superquadric `x^4 + (y/0.8)^4 + (z/0.6)^4 <= 1` (`jr.Superquadric(1, 0.8,
0.6, 0.5, 0.5)`, e1 = e2 = 0.5: a rounded box, flat at its face centres), whose
atlas and geometry the library builds from its inside-outside function. The
fingertip starts with the centre of its pad on the centre of the top face and is to
reach a target contact configuration (another pad point, another point of the face,
a turned pose) by rolling alone.

`jr.plan(pair, p0, pf, planner, region1=PAD)` plans with `jr.ShootingPlanner` (what
`jr.default_planner` picks: neither body is a plane), then re-optimises the path
with the pad as a constraint when the planner's path leaves it, so every sample of
the returned trajectory is on the pad, or the status is "region_unreachable". The
shooting search is local and its paths wander (1.7 to 3.1 rad from the pad centre
for this target over seeds 0..23), further than the region step can pull back
from some seeds; the script restarts the planner from the next seed while the
status is "region_unreachable" (each restart reuses the compiled programs: seconds).
It prints the status, the final error, the pad margins over all samples, and the
no-slip / no-spin check of the poses (`jr.pose_check`).

Cost: compilation. The shooting refinement through the lift on the implicit surface
and the region step through it are two large programs: with `--small`, about 3.3 min
before the first plan on a 2-core AMD EPYC at load 1.2-1.4 (8.4 min before the
implicit surface's charts became branch-free, `jr.Superquadric.branch_free_charts`:
the six-way chart switch put six copies of the ray root under every derivative);
then seconds per plan. `--small` samples the trajectory at 801 points instead of
1601.

    python examples/fingertip_superquadric.py [--small] [--picture showcase.png]
"""

import argparse
import os
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402

RADIUS = 0.3
PAD_CENTER = (RADIUS, 0.0, 0.0)  # chart 0's (u, v) = (0, 0) of jr.Sphere(RADIUS)
PAD_RADIUS = 0.45  # geodesic: 1.5 rad of the fingertip's sphere
PAD = jr.SurfaceBall(jnp.asarray(PAD_CENTER), PAD_RADIUS, "geodesic")
TOP = 4  # the superquadric's chart "+z" (its top face)
P0 = jr.Config(jnp.array([0.0, 0.0, 0.0, 0.0, 0.0]), (0, TOP))
PF = jr.Config(jnp.array([0.3, 0.4, 0.3, 0.2, 0.3]), (0, TOP))
SEEDS = range(12)


def make_pair() -> jr.ContactPair:
    """The fingertip (obj1) on the boxy superquadric (obj2)."""
    return jr.ContactPair(jr.Sphere(RADIUS), jr.Superquadric(1.0, 0.8, 0.6, 0.5, 0.5))


def pad_margins(pair, trajectory) -> np.ndarray:
    """`PAD.margin` of obj1's contact point at every sample (S,)."""
    return np.asarray(
        jax.vmap(lambda q, c: PAD.margin(pair.obj1, q, c))(
            trajectory.states[:, :2], trajectory.charts[:, 0]
        )
    )


def plan_on_pad(pair, p0, pf, n_save, seeds=SEEDS, log=print):
    """`jr.plan(..., region1=PAD)` with the shooting planner, restarted from the next
    seed while the pad cannot be kept from the planner's path: `(plan, seed,
    planner's own plan)` of the first seed whose status is not "region_unreachable"
    (the last seed's if none)."""
    for seed in seeds:
        # One candidate per round (restarts=1): every round reuses the first round's
        # compiled program instead of compiling a batched one.
        planner = jr.ShootingPlanner(seed=seed, restarts=1, n_save=n_save)
        res = jr.plan(pair, p0, pf, planner, region1=PAD)
        log(f"  seed {seed}: {res.status}")
        if res.status != "region_unreachable":
            break
    return res, seed, planner.plan(pair, p0, pf)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--small",
        action="store_true",
        default=os.environ.get("JAXROLL_EXAMPLES_SMALL") == "1",
        help="801 trajectory samples instead of 1601 (a smoke test)",
    )
    ap.add_argument("--picture", help="save the plan's picture here (matplotlib)")
    args = ap.parse_args(argv)
    pair = make_pair()
    print(
        f"fingertip jr.Sphere({RADIUS}) with a pad of geodesic radius {PAD_RADIUS}, on"
        " x^4 + (y/0.8)^4 + (z/0.6)^4 <= 1, from its top face's centre to "
        f"{np.asarray(PF.coords).tolist()} (charts {np.asarray(PF.charts).tolist()})"
    )
    start = time.perf_counter()
    res, seed, own = plan_on_pad(pair, P0, PF, 801 if args.small else 1601)
    wall = time.perf_counter() - start
    own_margins = pad_margins(pair, own.trajectory)
    margins = pad_margins(pair, res.trajectory)
    chk = jr.pose_check(pair, res.trajectory, res.corner_ts)
    charts2 = sorted(set(np.asarray(res.trajectory.charts)[:, 1].tolist()))
    print(
        f"the shooting planner's own path (seed {seed}): {own.status}, length "
        f"{float(own.length):.3f}, leaves the pad (min margin {own_margins.min():.3f})"
    )
    print(f"with the pad ({wall:.0f} s with compilation): {res}")
    if res.status != "converged":
        print(f"  {res.message}")
    print(
        f"  final error {float(res.error):.1e}; pad margin over all "
        f"{margins.shape[0]} samples: min {margins.min():.3f} > 0, max |margin| "
        f"{np.abs(margins).max():.3f}; object charts {charts2}"
    )
    print(
        f"  pose check: max slip {float(chk.max_slip):.1e}, max spin "
        f"{float(chk.max_spin):.1e}; rolled length {float(res.length):.3f}"
    )
    out = {
        "status": res.status,
        "error": float(res.error),
        "seed": seed,
        "min_margin": float(margins.min()),
        "max_abs_margin": float(np.abs(margins).max()),
        "own_min_margin": float(own_margins.min()),
        "slip": float(chk.max_slip),
        "spin": float(chk.max_spin),
        "length": float(res.length),
        "seconds": wall,
        "pair": pair,
        "plan": res,
    }
    if args.picture:
        from jaxroll import viz

        viz.plan_figure(pair, res, path=args.picture)
        print(f"  wrote {args.picture}")
    return out


if __name__ == "__main__":
    main()
