"""The `jaxroll` command line (also `python -m jaxroll`).

    jaxroll demo                       plan a unit ball on the plane, save a picture
    jaxroll plan --obj1 ... --pf ...   plan between two configurations of any pair
    jaxroll rank --obj1 ... --obj2 ... controllability report (Algorithm 3.1)
    jaxroll holonomy --radius 0.5      delta psi of a small loop (Proposition 4.2)
    jaxroll bench [--quick]            run bench/ and print its table

Every error is one line on stderr and a non-zero exit code (2: bad arguments or
input files, 1: the computation failed, e.g. an unreachable target). Set
`JAXROLL_DEBUG=1` for the full traceback.

JAX's persistent compilation cache is on (`jr.enable_compilation_cache`: in
`$JAXROLL_CACHE_DIR`, default `~/.cache/jaxroll/jax`; `--no-cache` or
`JAXROLL_CACHE_DIR=off` turns it off), so only the first run of a command pays for
compilation: jaxroll's programs hold no host callbacks (their checks are result
codes, raised after the program returns), so the cache stores every one of them.

One module per command (`_demo`, `_plan`, `_rank`, `_holonomy`, `_bench`), each
parsing its arguments, calling the library and printing; `_common` holds what they
share (errors, numbers, surface specs, configurations, configuration files).
"""

import argparse
import gc
import os
import re
import sys

from ._bench import cmd_bench
from ._common import (
    EXIT_FAILED as EXIT_FAILED,
    EXIT_USAGE as EXIT_USAGE,
    SURFACE_HELP,
    CLIError as CLIError,
    cache_dir as cache_dir,
    configure_jax as configure_jax,
    make_config as make_config,
    make_pair as make_pair,
    make_surface as make_surface,
    number as number,
    numbers as numbers,
    parse_spec as parse_spec,
    read_config_file as read_config_file,
)
from ._demo import DEMO_P0 as DEMO_P0, DEMO_PF as DEMO_PF, cmd_demo
from ._holonomy import cmd_holonomy
from ._plan import add_region_args, cmd_plan
from ._rank import cmd_rank
from ._roll import add_roll_parser

# ------------------------------------------------------------------ parser


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (raised, so `main` reports them)."""

    def error(self, message):
        where = self.prog.removeprefix("jaxroll").strip()
        raise CLIError(
            (f"{where}: " if where else "") + f"{message} (see '{self.prog} --help')"
        )


_NUMERIC_OPTIONS = ("--p0", "--pf", "--at", "--u2", "--charts0", "--chartsf", "--psi")


def _merge_negative_values(argv: list[str]) -> list[str]:
    """`--p0 -1,0,0,0,0` -> `--p0=-1,0,0,0,0` (argparse would read `-1,...` as an
    option)."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if (
            a in _NUMERIC_OPTIONS
            and i + 1 < len(argv)
            and re.match(r"-(\d|\.\d|pi|tau|e\b)", argv[i + 1])
        ):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _add_common(p, *, pictures: bool = True, out: bool = True) -> None:
    p.add_argument(
        "--json",
        action="store_true",
        help="print the result as one JSON object on stdout (messages go to stderr)",
    )
    if out:
        p.add_argument(
            "--out",
            metavar="DIR",
            default=None,
            help="folder for the files written (default: the current one)",
        )
    if pictures:
        p.add_argument("--no-picture", action="store_true", help="write no pictures")


_PLAN_EPILOG = """\
Configurations are u1,v1,u2,v2,psi (u1,u2,v2,psi for the disk): the contact point
on obj1 and on obj2 in their charts and the contact angle; numbers or expressions
such as pi/2. Example:

  jaxroll plan --obj1 sphere:radius=1 --obj2 plane --pf 0.5,1,2,-1,0.3

A --file holds the same settings (flags override it), in TOML:

  obj1 = "ellipsoid:a=1,b=0.8,c=1.3"     # or [obj1] type = "ellipsoid" a = 1 ...
  obj2 = "plane"
  p0 = [0, 0, 0, 0, 0]
  pf = [0.3, 0.2, 1.0, -0.5, 0.2]
  charts0 = [0, 0]                       # optional, also chartsf, name, out
  [options]                              # optional
  seed = 0                               # also restarts, n_vertices, n_save,
                                         # max_steps, tol, rtol, atol

or the same keys in JSON. Exit code 1 if the target is unreachable or planning
fails, 2 for bad arguments or files.
"""


def _wrap(text: str) -> str:
    import textwrap

    return textwrap.fill(" ".join(text.split()), 79)


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = _Parser(
        prog="jaxroll",
        description="Kinematics and planning of two rigid bodies in rolling contact "
        "(Li & Canny 1990), in JAX.",
        epilog="Start with 'jaxroll demo'. Each command has --help. Exit codes: 0 ok, "
        "1 the computation failed (e.g. unreachable target), 2 bad arguments or input.",
    )
    parser.add_argument("--version", action="version", version=f"jaxroll {__version__}")
    parser.add_argument(
        "--no-cache",
        action="store_true",
        help="do not use JAX's persistent compilation cache",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    demo = sub.add_parser(
        "demo",
        help="plan a unit ball rolling on a plane; write a picture and the plan",
        description="Plan a unit ball rolling on the plane from p0 = "
        f"{DEMO_P0} to pf = {DEMO_PF} (configurations (u1, v1, u2, v2, psi): contact "
        "point on the ball in its chart, contact point on the plane, contact angle) "
        "with Algorithm 4.1; print a summary and write jaxroll-demo.png (the picture) "
        "and jaxroll-demo.json (the plan; jr.load_plan reads it).",
    )
    demo.add_argument(
        "--gif", action="store_true", help="also write an animation (GIF)"
    )
    _add_common(demo)
    demo.set_defaults(func=cmd_demo)

    plan = sub.add_parser(
        "plan",
        help="plan a rolling motion between two configurations",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=_wrap(
            "Plan a rolling path of obj1 on obj2 from --p0 to --pf (jr.plan) and "
            "write the plan (NAME.json) and a picture (NAME.png). " + SURFACE_HELP
        ),
        epilog=_PLAN_EPILOG,
    )
    plan.add_argument(
        "--obj1", metavar="SURFACE", help="the rolling body, e.g. sphere:radius=1"
    )
    plan.add_argument(
        "--obj2", metavar="SURFACE", help="the body rolled on (default: plane)"
    )
    plan.add_argument(
        "--p0", metavar="CONFIG", help="start configuration (default: all 0)"
    )
    plan.add_argument("--pf", metavar="CONFIG", help="target configuration")
    plan.add_argument("--charts0", metavar="C1,C2", help="charts of p0 (default 0,0)")
    plan.add_argument("--chartsf", metavar="C1,C2", help="charts of pf (default 0,0)")
    plan.add_argument(
        "--file", metavar="CONFIG.toml|.json", help="read the settings from a file"
    )
    plan.add_argument("--name", help="base name of the files written (default: plan)")
    plan.add_argument(
        "--format",
        choices=("json", "npz"),
        default="json",
        help="plan file format (default json)",
    )
    plan.add_argument("--seed", type=int, help="seed of the random restarts")
    plan.add_argument("--restarts", type=int, help="candidates refined in parallel")
    plan.add_argument("--tol", type=float, help="accepted final error")
    add_region_args(plan)
    plan.add_argument(
        "--gif", action="store_true", help="also write an animation (GIF)"
    )
    _add_common(plan)
    plan.set_defaults(func=cmd_plan)

    add_roll_parser(sub, _add_common, _wrap, SURFACE_HELP)

    rank = sub.add_parser(
        "rank",
        help="controllability report: rank of the rolling distribution",
        description="Growth vector of the rolling distribution (X1, X2 and their Lie "
        "brackets, Algorithm 3.1) at sampled configurations, and whether every "
        "configuration is reachable. With --sweep, the rank and smallest singular "
        "value over a family of pairs (and rank-map.png). " + SURFACE_HELP,
    )
    rank.add_argument(
        "--obj1",
        metavar="SURFACE",
        default="sphere:radius=1",
        help="the rolling body (default sphere:radius=1)",
    )
    rank.add_argument(
        "--obj2",
        metavar="SURFACE",
        default="plane",
        help="the body rolled on (default plane)",
    )
    rank.add_argument(
        "--at", metavar="CONFIG", help="one configuration instead of samples"
    )
    rank.add_argument("--charts", metavar="C1,C2", help="charts of --at (default 0,0)")
    rank.add_argument(
        "--samples",
        type=int,
        default=16,
        help="random configurations per pair of charts (default 16)",
    )
    rank.add_argument("--seed", type=int, default=0, help="seed of the samples")
    rank.add_argument("--depth", type=int, help="largest bracket degree (default 3)")
    rank.add_argument(
        "--sweep",
        metavar="OBJ.PARAM=START:STOP:COUNT",
        help="sweep a surface parameter, e.g. obj2.radius=0.2:3:40",
    )
    _add_common(rank)
    rank.set_defaults(func=cmd_rank)

    hol = sub.add_parser(
        "holonomy",
        help="delta psi of a small loop on obj1 (Proposition 4.2)",
        description="Roll obj1 on obj2 along a closed loop on obj1 (a circle of the "
        "given radius) and report the holonomy delta psi, compared with -iint k dA "
        "over the enclosed region (Proposition 4.2, obj2 flat) and, for a ball, the "
        "closed form -2 pi (1 - cos(r / rho)). " + SURFACE_HELP,
    )
    hol.add_argument(
        "--obj1",
        metavar="SURFACE",
        default="sphere:radius=1",
        help="the rolling body (default sphere:radius=1)",
    )
    hol.add_argument(
        "--obj2",
        metavar="SURFACE",
        default="plane",
        help="the body rolled on (default plane)",
    )
    hol.add_argument(
        "--radius",
        type=float,
        default=0.5,
        help="(geodesic) radius of the loop (default 0.5)",
    )
    hol.add_argument(
        "--at", metavar="U,V", help="centre of the loop in obj1's chart (default 0,0)"
    )
    hol.add_argument("--chart", type=int, default=0, help="obj1's chart (default 0)")
    hol.add_argument("--u2", metavar="U,V", help="start point on obj2 (default 0,0)")
    hol.add_argument(
        "--psi", type=float, default=0.0, help="start contact angle (default 0)"
    )
    hol.add_argument(
        "--clockwise", action="store_true", help="traverse the loop clockwise"
    )
    _add_common(hol, pictures=False, out=False)
    hol.set_defaults(func=cmd_holonomy)

    bench = sub.add_parser(
        "bench",
        help="run the benchmarks in bench/ and print their table",
        description="Run each bench/*.py script (from a source checkout) and print "
        "the table of bench/results/*.json (bench/make_table.py).",
    )
    bench.add_argument("names", nargs="*", metavar="NAME", help="only these benchmarks")
    bench.add_argument(
        "--quick", action="store_true", help="small sizes (a smoke test)"
    )
    bench.add_argument(
        "--dir", metavar="DIR", help="the bench folder (default: ./bench)"
    )
    bench.add_argument(
        "--table-only",
        action="store_true",
        help="print the table of the existing results, run nothing",
    )
    bench.set_defaults(func=cmd_bench)
    return parser


# -------------------------------------------------------------------- main


def _one_line(exc: BaseException) -> str:
    """The message of an exception on one line (the user-facing part of an
    equinox runtime error)."""
    text = str(exc)
    m = re.search(r"EquinoxRuntimeError: (.*?)(?:\n\s*\n|-{5,}|$)", text, re.S)
    if m:
        text = m.group(1)
    text = " ".join(text.split())
    if len(text) > 400:
        text = text[:397] + "..."
    return text or type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    """Run the `jaxroll` command with `argv` (default `sys.argv[1:]`); returns the
    exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = os.environ.get("JAXROLL_DEBUG", "") not in ("", "0")
    try:
        parser = build_parser()
        args = parser.parse_args(_merge_negative_values(argv))
        if args.command is None:
            parser.print_help()
            return EXIT_USAGE
        configure_jax(use_cache=not args.no_cache)
        if _OWN_PROCESS:
            gc.freeze()  # jax, jaxroll and the libraries imported: see `run`
        return int(args.func(args) or 0)
    except SystemExit as e:  # --help, --version
        return e.code if isinstance(e.code, int) else 0
    except CLIError as e:
        if debug:
            raise
        print(f"jaxroll: error: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        print("jaxroll: interrupted", file=sys.stderr)
        return 130
    except (ValueError, TypeError, OSError, ImportError) as e:
        if debug:
            raise
        print(f"jaxroll: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_USAGE if isinstance(e, (ValueError, TypeError)) else EXIT_FAILED
    except Exception as e:  # noqa: BLE001 - the contract: one line, no traceback
        if debug:
            raise
        print(
            f"jaxroll: error: {type(e).__name__}: {_one_line(e)} (set JAXROLL_DEBUG=1 "
            "for the traceback)",
            file=sys.stderr,
        )
        return EXIT_FAILED


_OWN_PROCESS = False


def run() -> None:
    """The `jaxroll` console command (and `python -m jaxroll`): `main()` in a
    process of its own, exiting with its code.

    Being the whole process, it moves the objects of its imports (about 2·10^5: jax,
    jaxroll, the libraries) out of reach of the cyclic garbage collector
    (`gc.freeze`) once they are imported, and everything left before it exits: the
    collector no longer walks them on every older-generation pass, nor again and
    again while the interpreter tears its modules down at exit. A warm
    `jaxroll demo` spent about 0.7 s of its 3.5 s in that exit, 0.3-0.4 s less with
    the freeze (2-core CPU). The
    objects are freed with the process; files are closed by then (`main` writes
    each file whole). `main` called by other code (the tests) changes nothing."""
    global _OWN_PROCESS
    _OWN_PROCESS = True
    code = main()
    gc.freeze()
    sys.exit(code)


if __name__ == "__main__":
    run()
