"""`jaxroll holonomy`: delta psi of a geodesic circle (Proposition 4.2)."""

import json
import time

from ._common import (
    EXIT_FAILED,
    CLIError,
    _fmt_vec,
    make_pair,
    numbers,
    spec_text,
)

# ---------------------------------------------------------------- holonomy


def cmd_holonomy(args) -> int:
    import jax.numpy as jnp
    import numpy as np

    import jaxroll as jr

    from .._misc import wrap_angle

    pair = make_pair(args.obj1, args.obj2)
    if pair.is_disk:
        raise CLIError("holonomy: needs a surface for obj1 (not the disk).")
    if not args.radius > 0:
        raise CLIError("holonomy: --radius must be positive.")
    at = numbers(args.at, "--at", 2) if args.at is not None else [0.0, 0.0]
    u2 = numbers(args.u2, "--u2", 2) if args.u2 is not None else [0.0, 0.0]
    chart = args.chart
    if not 0 <= chart < pair.obj1.num_charts:
        raise CLIError(f"holonomy: obj1 has charts 0..{pair.obj1.num_charts - 1}.")
    if not pair.obj2.flat:
        u2_ok = bool(pair.obj2.in_domain(jnp.asarray(u2), 0))
        if not u2_ok:
            raise CLIError("--u2: outside chart 0 of obj2.")
    q0 = np.asarray(at, dtype=float)
    if not bool(pair.obj1.in_domain(jnp.asarray(q0), chart)):
        raise CLIError(f"--at: the centre is outside chart {chart} of obj1.")
    loop = jr.curves.GeodesicCircle(
        pair.obj1, q0, args.radius, chart, clockwise=args.clockwise
    )
    kind = (
        "geodesic circle"
        if loop.closed_form
        else "chart ellipse (a geodesic circle to first order)"
    )
    start = np.asarray(loop(jnp.zeros(())))
    p0 = jr.Config(np.concatenate([start, u2, [args.psi]]), (chart, 0))
    if int(pair.status(p0)) != 0 or not np.all(np.isfinite(start)):
        raise CLIError(
            "holonomy: the loop starts at an invalid contact point (a singular chart "
            "or singular relative curvature); move --at or change --radius."
        )
    t0 = time.perf_counter()
    rep = jr.holonomy_report(pair, p0, loop, center=q0, throw=False)
    if rep.result != jr.RESULTS.successful:
        raise CLIError(
            f"holonomy: the lift failed: {jr.result_message(rep.result)}", EXIT_FAILED
        )
    dpsi = float(wrap_angle(rep.delta_psi))
    flat = rep.gauss_bonnet is not None
    record = {
        "obj1": spec_text(args.obj1),
        "obj2": spec_text(args.obj2),
        "loop": kind,
        "radius": args.radius,
        "center": [float(x) for x in at],
        "chart": chart,
        "clockwise": bool(args.clockwise),
        "delta_psi": dpsi,
        "trace_gap": float(rep.trace_gap),
        "rolled_length": float(rep.rolled_length),
    }
    if flat:
        record["gauss_bonnet"] = float(wrap_angle(rep.gauss_bonnet))
        record["difference"] = float(wrap_angle(rep.delta_psi - rep.gauss_bonnet))
        closed = loop.enclosed_curvature()
        if closed is not None:
            record["closed_form"] = float(wrap_angle(-closed))
    record["wall_time_s"] = round(time.perf_counter() - t0, 3)
    if args.json:
        print(json.dumps(record), flush=True)
        return 0
    turn = "clockwise" if args.clockwise else "counter-clockwise"
    print(f"pair         {spec_text(args.obj1)} rolling on {spec_text(args.obj2)}")
    print(
        f"loop         {kind} of radius {args.radius:g} on obj1 about u1 = "
        f"{_fmt_vec(at)} (chart {chart}), {turn} seen from outside"
    )
    print(f"delta psi    {dpsi:+.9f}  (the lift of the loop)")
    if flat:
        print(
            f"-iint k dA   {record['gauss_bonnet']:+.9f}  (Proposition 4.2, "
            "Gauss-Bonnet, by quadrature)"
        )
        if "closed_form" in record:
            print(
                f"closed form  {record['closed_form']:+.9f}  (-2 pi (1 - cos(r/rho)))"
            )
        print(f"difference   {record['difference']:+.2e}")
    else:
        print(
            "note         obj2 is curved, so Proposition 4.2 (delta psi = -iint k dA, "
            "obj2 flat) does not apply; no comparison."
        )
    print(
        f"trace gap    {record['trace_gap']:.6f}  (the trace on obj2 of this closed loop on obj1 "
        "does not close)"
    )
    return 0
