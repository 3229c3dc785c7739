"""Examples 2.1-2.4 of Li & Canny (1990): the metric, curvature and torsion forms.

Example 2.1/2.4: the sphere of radius rho in the paper's chart
`f(u, v) = (rho cos u cos v, -rho cos u sin v, rho sin u)` has
`M = diag(rho, rho cos u)`, `K = I / rho`, `T = [0, -tan(u) / rho]`.
Example 2.2: the football `x^2 + y^2 + z^2/c^2 = 1`. Example 2.3: the plane,
`M = I`, `K = 0`, `T = 0`. jaxroll computes the forms by autodiff of the chart
(`jr.geometry`); this prints them next to the closed forms.

    python examples/forms.py [--small]
"""

import argparse
import os

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402


def football_gaussian_curvature(point, c):
    """Gaussian curvature of x^2 + y^2 + z^2/c^2 = 1 at `point` (closed form for an
    ellipsoid with semi-axes a = b = 1: 1 / (a b c)^2 / (x^2 + y^2 + z^2/c^4)^2)."""
    x, y, z = point
    return 1.0 / (c**2 * (x**2 + y**2 + z**2 / c**4) ** 2)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--small",
        action="store_true",
        default=os.environ.get("JAXROLL_EXAMPLES_SMALL") == "1",
        help="fewer points (a smoke test)",
    )
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    n = 4 if args.small else 20
    errors = {}

    print("Examples 2.1/2.4: the sphere, chart f (the paper's first chart)")
    print(
        f"{'rho':>5} {'u':>7} {'v':>7}   {'|M - closed|':>12} {'|K - I/rho|':>12} "
        f"{'|T - closed|':>12}"
    )
    worst = 0.0
    for _ in range(n):
        rho = float(rng.uniform(0.5, 3.0))
        u, v = rng.uniform(-1.3, 1.3), rng.uniform(-3.0, 3.0)
        g = jr.geometry(jr.Sphere(rho), jnp.array([u, v]))
        M = np.diag([rho, rho * np.cos(u)])
        K = np.eye(2) / rho
        T = np.array([0.0, -np.tan(u) / rho])
        e = (
            np.abs(np.asarray(g.metric) - M).max(),
            np.abs(np.asarray(g.curvature) - K).max(),
            np.abs(np.asarray(g.torsion) - T).max(),
        )
        worst = max(worst, *e)
        print(f"{rho:5.2f} {u:7.3f} {v:7.3f}   {e[0]:12.2e} {e[1]:12.2e} {e[2]:12.2e}")
    errors["sphere"] = worst
    print(f"largest difference from the closed forms: {worst:.2e}\n")

    print("Example 2.1: the second chart f-bar covers the half great circle f misses")
    sphere = jr.Sphere(1.0)
    pole = jnp.array([np.pi / 2 - 1e-9, 0.3])  # near f's singular pole
    chart, q = sphere.best_chart(pole, 0)
    print(
        f"a point near f's pole is interior to chart {int(chart)} at q = "
        f"{np.round(np.asarray(q), 6)}; K there = "
        f"{np.round(np.asarray(jr.geometry(sphere, q, int(chart)).curvature), 9).tolist()}\n"
    )

    print(
        "Example 2.2: the football x^2 + y^2 + z^2/c^2 = 1 (Gaussian curvature det K)"
    )
    worst = 0.0
    for c in (0.5, 2.0) if args.small else (0.5, 1.0, 1.5, 2.0, 3.0):
        surf = jr.Ellipsoid(1.0, 1.0, c)
        for _ in range(3):
            q = jnp.array([rng.uniform(-1.3, 1.3), rng.uniform(-3.0, 3.0)])
            g = jr.geometry(surf, q)
            k = float(g.gaussian_curvature)
            k_closed = football_gaussian_curvature(np.asarray(g.point), c)
            worst = max(worst, abs(k - k_closed) / k_closed)
            print(
                f"  c = {c:3.1f}  q = {np.round(np.asarray(q), 3)}  det K = {k:.9f}  "
                f"closed form {k_closed:.9f}"
            )
    errors["football"] = worst
    print(f"largest relative difference: {worst:.2e}\n")

    print("Example 2.3: the plane f(u, v) = (u, v, 0)")
    g = jr.geometry(jr.Plane(), jnp.array([0.7, -1.2]))
    e = max(
        np.abs(np.asarray(g.metric) - np.eye(2)).max(),
        np.abs(np.asarray(g.curvature)).max(),
        np.abs(np.asarray(g.torsion)).max(),
    )
    errors["plane"] = float(e)
    print(
        f"M = {np.asarray(g.metric).tolist()}, K = {np.asarray(g.curvature).tolist()}, "
        f"T = {np.asarray(g.torsion).tolist()}  (difference {e:.1e})"
    )
    return errors


if __name__ == "__main__":
    main()
