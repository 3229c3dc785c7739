"""Lemma 4.1 and Step 2B of Li & Canny (1990): moving the ball's contact point by
rolling around closed plane polygons (Lie-bracket motions, docs/math.md section 7).

Lemma 4.1: rolling a unit ball around the plane square of side pi/2 moves its
contact point by pi/2 along a great circle and turns psi by pi/2; the square's
second side passes a pole of the paper's chart f (one chart is not enough).
Step 2B: for a distance 0 < l < pi/2, solve `2x - 2 arctan(2x/pi) = l` and roll
around A(0,0) -> B(x,0) -> C(x,pi/2) -> D -> A, D the mirror image of B in the line
AC: the plane curve closes and the contact point moves by exactly l
(l = 0.3, 0.7, 1.2 give x = 0.398379, 0.842114, 1.286058).

    python examples/lemma41_step2b.py [--small]
"""

import argparse
import math
import os

import jax

jax.config.update("jax_enable_x64", True)
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optimistix as optx  # noqa: E402

import jaxroll as jr  # noqa: E402

PAPER_X = {0.3: 0.398379, 0.7: 0.842114, 1.2: 1.286058}
H = math.pi / 2


def step2b_x(l):
    """The root in (0, pi/2) of 2x - 2 arctan(2x/pi) = l (Newton, optimistix)."""
    fn = lambda x, l: 2 * x - 2 * jnp.arctan(2 * x / jnp.pi) - l
    sol = optx.root_find(fn, optx.Newton(rtol=1e-14, atol=1e-14), jnp.asarray(H), l)
    return sol.value


def step2b_polygon(l):
    x = step2b_x(jnp.asarray(l))
    B, C = jnp.stack([x, 0.0 * x]), jnp.stack([x, H + 0.0 * x])
    D = 2 * jnp.dot(B, C) / jnp.dot(C, C) * C - B  # mirror of B in the line AC
    A = jnp.zeros(2)
    return jnp.stack([A, B, C, D, A]), x


def transported_psi(pair, p0, end):
    """psi at `end` measured against the frame carried from `p0`'s contact point by
    parallel transport along the great circle to `end`'s (a chart-free measure: the
    Lemma 4.1 square ends on a pole of chart f, where f's frame is undefined)."""
    F0, c0, _, _ = pair.contact_frames(p0)
    _, c1, F2, _ = pair.contact_frames(end)
    axis = jnp.cross(c0, c1)
    s, c = jnp.linalg.norm(axis), jnp.dot(c0, c1)
    k = axis / s
    x0 = F0[:, 0]
    # Rodrigues: rotate x0 about k by the angle between c0 and c1
    x = c * x0 + s * jnp.cross(k, x0) + (1 - c) * jnp.dot(k, x0) * k
    R = pair.pose(end)[:3, :3]
    x1 = R @ x
    n1 = R @ (c1 / jnp.linalg.norm(c1))
    y1 = jnp.cross(n1, x1)
    x2 = F2[:, 0]
    # [x2 y2 n2] = [x1 y1 n1] Q(psi): x2 = cos(psi) x1 - sin(psi) y1
    return jnp.arctan2(-jnp.dot(x2, y1), jnp.dot(x2, x1))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--small",
        action="store_true",
        default=os.environ.get("JAXROLL_EXAMPLES_SMALL") == "1",
        help="fewer distances (a smoke test)",
    )
    args = ap.parse_args(argv)
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    p0 = jr.Config(jnp.zeros(5))
    ls = [0.3, 0.7, 1.2] if not args.small else [0.7]
    square = jnp.array([[0, 0], [H, 0], [H, H], [0, H], [0, 0]], dtype=float)
    polys, xs = zip(*(step2b_polygon(l) for l in ls), strict=True)
    vertices = jnp.stack([square, *polys])
    curves = eqx.filter_vmap(jr.curves.Polyline)(vertices)
    trajs = jr.lift_many(pair, p0, curves, n_save=2)

    def contact_distance(end):
        _, c_end, _, _ = pair.contact_frames(end)
        _, c_0, _, _ = pair.contact_frames(p0)
        return jnp.arccos(jnp.clip(jnp.dot(c_end, c_0), -1.0, 1.0))

    ends = jax.vmap(lambda s, c: jr.Config(s, c))(trajs.final_state, trajs.final_charts)
    dist = np.asarray(jax.vmap(contact_distance)(ends))
    psi = np.asarray(jax.vmap(lambda e: transported_psi(pair, p0, e))(ends))
    charts_used = np.asarray(trajs.final_charts)
    out = {}
    print("Lemma 4.1: the plane square of side pi/2 (unit ball, p0 = 0)")
    print(f"  contact point moved by {dist[0]:.12f}   (pi/2 = {H:.12f})")
    print(
        f"  psi changed by         {psi[0]:+.12f}   (pi/2 = {H:.12f}; in the frame "
        "parallel-transported along the great circle)"
    )
    print(f"  ended in ball chart {int(charts_used[0, 0])} (the path crossed f's pole)")
    out["lemma"] = (float(dist[0]), float(psi[0]))
    print("\nStep 2B: 2x - 2 arctan(2x/pi) = l, polygon A B C D A")
    print(f"{'l':>5} {'x':>10} {'paper x':>9} {'moved by':>14} {'plane closes':>13}")
    for k, (l, x) in enumerate(zip(ls, xs, strict=True)):
        v = np.asarray(vertices[k + 1])
        gap = float(np.linalg.norm(np.asarray(trajs.final_state[k + 1, 2:4]) - v[0]))
        print(
            f"{l:5.2f} {float(x):10.6f} {PAPER_X[l]:9.6f} {dist[k + 1]:14.10f} "
            f"{gap:13.1e}"
        )
        out[l] = (float(x), float(dist[k + 1]), gap)
    return out


if __name__ == "__main__":
    main()
