"""Gradient-based loop design: Step 3 of Algorithm 4.1 as an optimisation problem.

Find a closed plane loop (a `jr.curves.FourierLoop` through the start point) whose
trace on the ball closes too and whose holonomy is a wanted delta psi, by
differentiating the lift end to end (diffrax) and descending with optax over a
batch of restarts at once (`jr.design_loop`), then polishing with
Levenberg-Marquardt. The result is checked by lifting the designed loop again and
measuring delta psi with `jr.holonomy`.

    python examples/design_loop.py [--small] [--delta 0.3]
"""

import argparse
import os

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--small",
        action="store_true",
        default=os.environ.get("JAXROLL_EXAMPLES_SMALL") == "1",
        help="few restarts and steps (a smoke test)",
    )
    ap.add_argument("--delta", type=float, default=0.3, help="wanted delta psi")
    args = ap.parse_args(argv)
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    p0 = jr.Config(jnp.array([0.2, -0.4, 0.0, 0.0, 0.0]))
    design = jr.design_loop(
        pair,
        p0,
        holonomy=args.delta,
        restarts=2 if args.small else 16,
        steps=40 if args.small else 300,
        progress=True,
    )
    status = "converged" if design.result == jr.RESULTS.successful else "not converged"
    print(
        f"designed loop ({status}): delta psi {float(design.holonomy):+.9f} (wanted "
        f"{args.delta:+.9f}), ball closure {float(design.closure):.2e}, length "
        f"{float(design.length):.4f}"
    )
    losses = np.asarray(design.losses)
    print(f"loss: {losses[0]:.3e} at the first step, {losses[-1]:.3e} at the last")
    check = float(jr.holonomy(pair, p0, design.curve, on="obj2"))
    print(f"check: jr.holonomy of the designed loop = {check:+.9f}")
    return {
        "holonomy": float(design.holonomy),
        "closure": float(design.closure),
        "error": float(design.error),
        "check": check,
        "converged": status == "converged",
    }


if __name__ == "__main__":
    main()
