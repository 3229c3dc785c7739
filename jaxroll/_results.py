"""One result-code scheme for lifts, rank reports and plans.

Follows diffrax's `RESULTS`: an `equinox.internal.Enumeration` whose items carry the
message a user sees. Results are returned per batch element; `throw=True` turns a
non-success code into an error with that message.
"""

import equinox.internal as eqxi


class RESULTS(eqxi.Enumeration):
    successful = ""
    max_steps = (
        "The ODE solver reached `max_steps` before the end of the curve. Increase "
        "`max_steps=`, loosen `rtol`/`atol`, or split the curve."
    )
    chart_singular = (
        "A chart is singular at the contact point (f_u x f_v = 0, e.g. a pole of a "
        "sphere chart). Use a surface with an atlas that covers the point, or start in "
        "another chart."
    )
    outside_domain = (
        "The contact point left the domain of every chart of its surface. Check the "
        "curve stays on the surface, or add charts to the atlas."
    )
    relative_curvature_singular = (
        "The relative curvature K1 + K2~ is singular or ill-conditioned (conforming "
        "contact, e.g. a ball in a cup of the same radius, or two planes): the rolling "
        "equations are undefined there. Change the surfaces or the configuration."
    )
    nonfinite_input = (
        "An input (configuration, curve parameters or surface parameters) contains NaN "
        "or inf. Check the inputs."
    )
    no_convergence = (
        "The solver did not converge to tolerance. Raise the iteration budget, the "
        "number of restarts, or loosen the tolerance."
    )
    unreachable = (
        "The target is not on the leaf reachable from the start (the rolling "
        "distribution has rank below dim P). Pick a target on the reachable leaf."
    )
    curve_mismatch = (
        "The curve does not start at p0's contact point on the body it lies on. Build "
        "the curve from p0 (e.g. jr.curves.FourierLoop(start=...)), or pass the matching "
        "p0; the curve is in the chart that p0 uses for that body."
    )
