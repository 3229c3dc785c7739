"""The `jaxroll` command line."""

import argparse
import sys


def _demo(args) -> int:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxroll as jr

    jax.config.update("jax_enable_x64", True)
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    p = jnp.array([0.3, -0.2, 0.0, 0.0, 0.4])
    g = jr.geometry(pair.obj1, p[:2])
    np.set_printoptions(precision=6, suppress=True)
    print("jaxroll demo: unit ball rolling on the plane")
    print(f"configuration p = (u1, v1, u2, v2, psi) = {np.asarray(p)}")
    print("obj1 (unit sphere, chart 0) at u1:")
    print(f"  point     {np.asarray(g.point)}")
    print(f"  metric M  {np.asarray(g.metric).tolist()}")
    print(f"  curvature K {np.asarray(g.curvature).tolist()}")
    print(f"  torsion T {np.asarray(g.torsion)}  (closed form [0, -tan u] = "
          f"[0, {-np.tan(0.3):.6f}])")
    print("rolling fields [X1 X2] (rows u1, v1, u2, v2, psi):")
    print(np.asarray(pair.rolling_fields(p)))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="jaxroll",
        description="Kinematics of two rigid bodies in rolling contact (Li & Canny 1990).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="the main job: a unit ball rolling on a plane")
    demo.set_defaults(func=_demo)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, TypeError, OSError) as e:
        print(f"jaxroll: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
