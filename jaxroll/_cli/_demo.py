"""`jaxroll demo`: a unit ball rolling on the plane (Algorithm 4.1)."""

from pathlib import Path

from ._plan import _run_plan

DEMO_P0 = (0.0, 0.0, 0.0, 0.0, 0.0)
DEMO_PF = (0.5, 1.0, 2.0, -1.0, 0.3)


def cmd_demo(args) -> int:
    import jaxroll as jr

    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    p0, pf = jr.Config(DEMO_P0), jr.Config(DEMO_PF)
    return _run_plan(
        pair,
        ("sphere:radius=1", "plane"),
        p0,
        pf,
        {},
        Path(args.out or "."),
        "jaxroll-demo",
        as_json=args.json,
        gif=args.gif,
        picture=not args.no_picture,
        fmt="json",
        heading="jaxroll demo: a unit ball rolling on the plane, from p0 to pf "
        "(Li & Canny 1990, Algorithm 4.1)",
    )
