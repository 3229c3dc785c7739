"""`jaxroll roll`: commanded motion (`jr.roll`) from the command line."""

import json
import time
from pathlib import Path

from ._common import (
    EXIT_FAILED,
    CLIError,
    _fmt_vec,
    _note,
    _say,
    make_config,
    make_pair,
    numbers,
    spec_text,
)

ROLL_EPILOG = """\
Commands are in obj1's contact frame (--frame contact, the default), obj1's body
frame (body1) or obj2's (body2: the world for a plane). Several pieces, applied in
turn at the --knots times, are separated by ';'. Examples:

  jaxroll roll --obj1 sphere:radius=1 --omega 0.3,-0.2,0.5 --v 0.1,0.25 --t1 2
  jaxroll roll --obj1 disk:radius=1 --p0 0,0,0,0 --omega "0,-1,0; 0,-1,1" --knots 0,1 --t1 3
"""


def _pieces(text, what: str, sizes: tuple[int, ...]) -> list[list[float]]:
    rows = [r for r in str(text).split(";") if r.strip()]
    if not rows:
        raise CLIError(f"{what}: give at least one vector.")
    out = [numbers(r, what) for r in rows]
    for r in out:
        if len(r) not in sizes:
            raise CLIError(
                f"{what}: each piece needs {' or '.join(map(str, sizes))} numbers, "
                f"got {len(r)}."
            )
    return out


def _command(text, knots, what: str, sizes):
    import jax.numpy as jnp

    import jaxroll as jr

    rows = _pieces(text, what, sizes)
    if len({len(r) for r in rows}) != 1:
        raise CLIError(f"{what}: every piece must have the same length.")
    if knots is None:
        if len(rows) != 1:
            raise CLIError(
                f"{what}: {len(rows)} pieces need --knots (their start times)."
            )
        knots = [0.0]
    if len(knots) != len(rows):
        raise CLIError(
            f"{what}: {len(rows)} pieces but {len(knots)} --knots (one start time each)."
        )
    try:
        return jr.PiecewiseConstant(jnp.asarray(knots), jnp.asarray(rows))
    except ValueError as e:
        raise CLIError(f"{what}: {e}") from None


def _picture(pair, traj, path: Path) -> bool:
    try:
        from .. import _viz as viz

        plt = viz._pyplot()
    except ImportError as e:
        _note(f"jaxroll: warning: no picture: {e}")
        return False
    import numpy as np

    states, ts = np.asarray(traj.states), np.asarray(traj.ts)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.2))
    a.plot(states[:, -3], states[:, -2], color="C0")
    a.plot(states[:1, -3], states[:1, -2], "o", color="C2", label="start")
    a.plot(states[-1:, -3], states[-1:, -2], "s", color="C3", label="end")
    a.set_xlabel("u2")
    a.set_ylabel("v2")
    a.set_title("contact point on obj2 (its chart)")
    a.set_aspect("equal", adjustable="datalim")
    a.legend()
    names = (
        ("u1", "u2", "v2", "psi") if pair.is_disk else ("u1", "v1", "u2", "v2", "psi")
    )
    for i, n in enumerate(names):
        b.plot(ts, states[:, i], label=n)
    b.set_xlabel("t")
    b.set_title("configuration")
    b.legend()
    fig.tight_layout()
    viz._save(fig, path)
    plt.close(fig)
    return True


def cmd_roll(args) -> int:
    import numpy as np

    import jaxroll as jr

    spec1, spec2 = args.obj1, args.obj2
    pair = make_pair(spec1, spec2)
    p0 = make_config(pair, args.p0 or [0.0] * pair.dim, args.charts0, "--p0")
    knots = None if args.knots is None else numbers(args.knots, "--knots")
    omega = _command(args.omega, knots, "--omega", (3,))
    v = None if args.v is None else _command(args.v, knots, "--v", (2, 3))
    say = (lambda m="": _note(m)) if args.json else _say
    say(f"jaxroll roll: {spec_text(spec1)} on {spec_text(spec2)}, 0 <= t <= {args.t1}")
    t0 = time.perf_counter()
    try:
        traj = jr.roll(
            pair,
            p0,
            omega,
            v,
            t1=args.t1,
            n_save=args.n_save,
            frame=args.frame,
            throw=False,
        )
    except (ValueError, TypeError) as e:
        raise CLIError(str(e)) from None
    elapsed = time.perf_counter() - t0
    name = jr.result_name(traj.result)
    check = (
        jr.pose_check(pair, traj) if name == "successful" and args.n_save >= 5 else None
    )
    say(f"  result    {name}")
    say(
        f"  final     {_fmt_vec(traj.final_state)}  charts {_fmt_vec(traj.final_charts)}"
    )
    say(f"  length    {float(traj.final_length):.6g} (contact path on obj2)")
    if check is not None:
        say(f"  slip      {float(check.max_slip):.2e} (relative, from the poses)")
    say(f"  time      {elapsed:.1f} s")
    out = Path(args.out or ".")
    out.mkdir(parents=True, exist_ok=True)
    base = args.name or "roll"
    record = {
        "result": name,
        "message": jr.result_message(traj.result),
        "obj1": spec_text(spec1),
        "obj2": spec_text(spec2),
        "frame": args.frame,
        "t1": args.t1,
        "final_state": np.asarray(traj.final_state).tolist(),
        "final_charts": np.asarray(traj.final_charts).tolist(),
        "length": float(traj.final_length),
        "trajectory": {
            k: np.asarray(getattr(traj, k)).tolist()
            for k in ("ts", "states", "charts", "poses", "omega", "length")
        },
    }
    path = out / f"{base}.json"
    try:
        path.write_text(json.dumps(record))
    except OSError as e:
        raise CLIError(f"cannot write {path}: {e.strerror}", EXIT_FAILED) from None
    files = {"trajectory": str(path)}
    say(f"wrote {path}  (the trajectory)")
    if not args.no_picture and _picture(pair, traj, out / f"{base}.png"):
        files["picture"] = str(out / f"{base}.png")
        say(f"wrote {files['picture']}  (contact point on obj2 and the configuration)")
    if args.json:
        summary = {k: record[k] for k in record if k != "trajectory"}
        summary["files"] = files
        summary["seconds"] = elapsed
        print(json.dumps(summary), flush=True)
    if name != "successful":
        raise CLIError(f"roll failed: {jr.result_message(traj.result)}", EXIT_FAILED)
    return 0


def add_roll_parser(sub, add_common, wrap, surface_help) -> None:
    import argparse

    roll = sub.add_parser(
        "roll",
        help="commanded motion: integrate Montana's equations for omega(t), v(t)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=wrap(
            "Roll, slide and spin obj1 on obj2 from --p0 for a commanded relative "
            "angular velocity --omega and slip --v (jr.roll), and write the "
            "trajectory (NAME.json) and a picture (NAME.png). " + surface_help
        ),
        epilog=ROLL_EPILOG,
    )
    roll.add_argument("--obj1", metavar="SURFACE", default="sphere:radius=1")
    roll.add_argument("--obj2", metavar="SURFACE", default="plane")
    roll.add_argument("--p0", metavar="CONFIG", help="start (default all 0)")
    roll.add_argument("--charts0", metavar="C1,C2", help="charts of p0 (default 0,0)")
    roll.add_argument(
        "--omega", metavar="WX,WY,WZ[;...]", required=True, help="angular velocity"
    )
    roll.add_argument("--v", metavar="VX,VY[;...]", help="slip velocity (default 0)")
    roll.add_argument("--knots", metavar="T0,T1,...", help="start time of each piece")
    roll.add_argument("--t1", type=float, default=1.0, help="end time (default 1)")
    roll.add_argument(
        "--frame", choices=("contact", "body1", "body2"), default="contact"
    )
    roll.add_argument("--n-save", type=int, default=201, help="samples (default 201)")
    roll.add_argument("--name", help="base name of the files written (default roll)")
    add_common(roll)
    roll.set_defaults(func=cmd_roll)
