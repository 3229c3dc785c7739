"""Examples 3.1-3.3 of Li & Canny (1990): existence of motion (Algorithm 3.1).

Example 3.1: a unit ball on the plane: X1, X2 and their brackets span all five
directions (growth vector (2, 3, 5)): every configuration is reachable.
Example 3.2: a unit ball on a ball of radius rho: rank 5 for every rho != 1; for
rho = 1 (two equal balls rolling as mirror images) the rank is 2.
Example 3.3: the unit disk rolling upright on the plane: rank 4 = dim P.

    python examples/ranks.py [--small]
"""

import argparse
import os

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--small",
        action="store_true",
        default=os.environ.get("JAXROLL_EXAMPLES_SMALL") == "1",
        help="fewer samples (a smoke test)",
    )
    args = ap.parse_args(argv)
    samples = 16 if args.small else 64
    out = {}

    cases = [
        (
            "3.1",
            "unit ball on the plane",
            jr.ContactPair(jr.Sphere(1.0), jr.Plane()),
            5,
        ),
        (
            "3.2",
            "unit ball on a ball, rho = 0.5",
            jr.ContactPair(jr.Sphere(1.0), jr.Sphere(0.5)),
            5,
        ),
        (
            "3.2",
            "unit ball on a ball, rho = 1",
            jr.ContactPair(jr.Sphere(1.0), jr.Sphere(1.0)),
            2,
        ),
        (
            "3.2",
            "unit ball on a ball, rho = 2",
            jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0)),
            5,
        ),
        ("3.3", "unit disk on the plane", jr.ContactPair(jr.Disk(1.0), jr.Plane()), 4),
    ]
    if args.small:
        cases = [cases[0], cases[2], cases[4]]
    print(f"{'example':8} {'pair':32} {'growth':>10} {'rank':>5} {'paper':>6}")
    for ex, name, pair, paper in cases:
        report = jr.controllability(pair, num_samples=samples)
        rank = int(report.generic_rank)
        out[name] = {
            "rank": rank,
            "growth": report.generic_growth,
            "verdict": report.verdict,
        }
        print(
            f"{ex:8} {name:32} {str(report.generic_growth):>10} {rank:5d} "
            f"{paper:6d}  {'ok' if rank == paper else 'DIFFERENT'}"
        )

    # Example 3.2 over rho: where does the rank drop? (The paper: only at rho = 1.)
    grid = np.linspace(0.5, 2.0, 7 if args.small else 31)
    sweep = jr.rank_sweep(
        lambda r: jr.ContactPair(jr.Sphere(1.0), jr.Sphere(r)),
        grid,
        num_samples=4 if args.small else 16,
        max_rounds=4 if args.small else 20,
    )
    print(f"\nExample 3.2 swept over rho in [{grid[0]}, {grid[-1]}]:")
    print(sweep)
    out["sweep_drops"] = [float(p) for p in sweep.drop_params]
    out["sweep_measure"] = (
        grid,
        np.asarray(sweep.measure),
        np.asarray(sweep.generic_ranks),
    )
    return out


if __name__ == "__main__":
    main()
