"""Proposition 4.2 of Li & Canny (1990): the holonomy of a closed contact loop.

obj2 flat: rolling obj1 along a closed loop on its surface, traversed
counter-clockwise seen from outside, turns the contact angle by
`delta psi = -iint_R k dA` (Gauss-Bonnet). For the unit ball and a small circle of
geodesic radius r: `delta psi = -2 pi (1 - cos r)` (r = 0.2: -0.125245385;
r = 0.5: -0.769171448; r = 1.0: -2.888365798), and the loop's trace on the plane
does not close. The same holds on an ellipsoid, against the curvature integral by
quadrature (`jr.curvature_integral`).

    python examples/holonomy.py [--small]
"""

import argparse
import math
import os

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402

PAPER = {0.2: -0.125245385, 0.5: -0.769171448, 1.0: -2.888365798}


def geodesic_circle(sphere, centre_q, r):
    """The circle of geodesic radius `r` about `centre_q` (chart 0), counter-clockwise
    seen from outside, as a curve in chart 0."""
    g = jr.geometry(sphere, jnp.asarray(centre_q))
    rho = sphere.radius
    c, ex, ey = g.point / rho, g.x, g.y

    def fn(t, r):
        a = 2 * jnp.pi * t
        d = jnp.cos(a) * ex + jnp.sin(a) * ey
        return sphere.inverse(rho * (jnp.cos(r / rho) * c + jnp.sin(r / rho) * d), 0)

    return jr.curves.UserCurve(fn, jnp.asarray(r))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--small",
        action="store_true",
        default=os.environ.get("JAXROLL_EXAMPLES_SMALL") == "1",
        help="fewer loops (a smoke test)",
    )
    args = ap.parse_args(argv)
    out = {}
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    radii = [0.2, 0.5, 1.0]
    print("unit ball on the plane, geodesic circles about u1 = (0.1, 0.2)")
    print(
        f"{'r':>5} {'delta psi (lift)':>17} {'-2 pi (1 - cos r)':>18} {'paper':>13} "
        f"{'trace gap':>10}"
    )
    # All radii in one vmapped lift: the loop's radius is an array parameter.
    loops = jax.vmap(lambda r: geodesic_circle(pair.obj1, (0.1, 0.2), r))(
        jnp.asarray(radii)
    )
    starts = jax.vmap(lambda c: c(jnp.zeros(())))(loops)
    p0s = jr.Config(
        jnp.concatenate([starts, jnp.zeros((3, 3))], axis=1), jnp.zeros((3, 2), int)
    )
    trajs = jr.lift_many(pair, p0s, loops, on="obj1")
    # delta psi in p0's charts (what jr.holonomy computes for one loop)
    ends = jax.vmap(lambda p, c: jr.rechart(pair, p, c))(trajs.final, p0s.charts)
    dpsi = ends.coords[:, -1] - p0s.coords[:, -1]
    gaps = np.linalg.norm(np.asarray(trajs.final_state[:, 2:4]), axis=1)
    for r, d, gap in zip(radii, np.asarray(dpsi), gaps, strict=True):
        closed = -2 * math.pi * (1 - math.cos(r))
        print(f"{r:5.1f} {d:17.9f} {closed:18.9f} {PAPER[r]:13.9f} {gap:10.4f}")
        out[r] = (float(d), closed, float(gap))

    if not args.small:
        print("\nanother radius of the ball and another centre")
        pair_c = jr.ContactPair(jr.Sphere(2.0), jr.Plane())
        loop = geodesic_circle(pair_c.obj1, (0.3, -0.4), 0.8)
        p0 = jr.Config(jnp.concatenate([loop(jnp.zeros(())), jnp.zeros(3)]))
        d = float(jr.holonomy(pair_c, p0, loop))
        closed = -2 * math.pi * (1 - math.cos(0.8 / 2.0))
        print(f"ball of radius 2, r = 0.8: delta psi {d:.9f}, closed form {closed:.9f}")
        out["radius2"] = (d, closed)

    if args.small:
        return out
    print("\nellipsoid (1, 0.8, 1.3) on the plane: a chart circle vs -iint k dA")
    surf = jr.Ellipsoid(1.0, 0.8, 1.3)
    pair_e = jr.ContactPair(surf, jr.Plane())
    loop = jr.curves.Circle(jnp.array([0.2, 0.1]), 0.3)
    p0 = jr.Config(jnp.concatenate([loop(jnp.zeros(())), jnp.zeros(3)]))
    d = float(jr.holonomy(pair_e, p0, loop))
    k = float(jr.curvature_integral(surf, loop, 0))
    print(f"delta psi {d:.9f}, -iint k dA {-k:.9f}, difference {d + k:.1e}")
    out["ellipsoid"] = (d, -k)
    return out


if __name__ == "__main__":
    main()
