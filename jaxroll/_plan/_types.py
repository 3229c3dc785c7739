"""The result types of planning: `Segment` and `Plan`, and the configuration error."""

from typing import Any

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array

from .._contact import ContactPair, as_config
from .._misc import safe_norm
from .._results import RESULTS

ROLES = ("step 1", "bracket", "holonomy", "shooting", "design")


class Segment(eqx.Module):
    """One piece of a plan: a curve on the surface of `on` ("obj1" or "obj2"), in the
    chart coordinates the plan started it in, labelled with its `role`:
    "step 1" (Algorithm 4.1, Step 1), "bracket" (Step 2's Lie-bracket loops),
    "holonomy" (Step 3's loop), "shooting" (the general planner's curve)."""

    role: str = eqx.field(static=True)
    curve: Any
    on: str = eqx.field(static=True, default="obj2")


def rotation_angle(Ra: Array, Rb: Array) -> Array:
    """Angle of the rotation `Ra Rb^T`, accurate near 0 (atan2 of sin and cos)."""
    D = Ra @ Rb.T
    w = jnp.stack([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]])
    return jnp.arctan2(0.5 * safe_norm(w), 0.5 * (jnp.trace(D) - 1))


def config_error(pair: ContactPair, p, pf) -> Array:
    """Chart-independent distance between two configurations: the largest of the
    distances between the contact points on obj1 and on obj2 (in R^3, body frames)
    and the angle of the relative rotation between the two poses (so psi counts
    modulo 2 pi). Zero iff `p` and `pf` are the same contact configuration."""
    p, pf = as_config(p, pair.dim), as_config(pf, pair.dim)
    F1, c1, F2, c2 = pair.contact_frames(p)
    G1, d1, G2, d2 = pair.contact_frames(pf)
    g, h = pair.pose(p, check=False), pair.pose(pf, check=False)
    ang = rotation_angle(g[:3, :3], h[:3, :3])
    return jnp.max(jnp.stack([safe_norm(c1 - d1), safe_norm(c2 - d2), jnp.abs(ang)]))


class Plan(eqx.Module):
    """A rolling path from `p0` to `pf` (the result of `jr.plan`).

    - `result`: a `jr.RESULTS` code; `status` reads it as "converged",
      "unreachable" or "failed", `message` says why.
    - `error`: `config_error(pair, trajectory end, pf)` (chart-aware, psi mod 2 pi).
    - `trajectory`: the `jr.Trajectory` of the whole path, densely sampled.
    - `segments`: the curves used, in order, each a `Segment` with its role.
    - `length`: total rolled length (arc length of the contact curve on obj2).
    - `inputs`: the rolling inputs `(omega_x, omega_y)` along the trajectory.
    """

    result: RESULTS
    error: Array
    trajectory: Any
    segments: tuple[Segment, ...]
    length: Array
    p0: Any
    pf: Any
    detail: str = eqx.field(static=True, default="")

    @property
    def status(self) -> str:
        if self.result == RESULTS.successful:
            return "converged"
        if self.result == RESULTS.unreachable:
            return "unreachable"
        return "failed"

    @property
    def message(self) -> str:
        if self.result == RESULTS.successful:
            base = "converged"
        else:
            base = RESULTS[self.result]
        return f"{base} {self.detail}".strip()

    @property
    def inputs(self) -> Array:
        return self.trajectory.omega

    @property
    def corner_ts(self):
        """Curve times of the corners of the plan's path (the knots of its polyline),
        for `jr.pose_check(pair, plan.trajectory, plan.corner_ts)`."""
        import numpy as np

        n = sum(s.curve.vertices.shape[-2] for s in self.segments)
        n -= max(len(self.segments) - 1, 0)
        return np.linspace(0.0, 1.0, max(n, 2))[1:-1]

    def save(self, path) -> None:
        """Write the plan to `path` (JSON if it ends in `.json`, else NPZ); read it
        back with `jr.load_plan`."""
        from ._export import save_plan

        save_plan(self, path)

    def summary(self) -> dict:
        """Status, message, error, length and segment roles as a plain dict."""
        return {
            "status": self.status,
            "message": self.message,
            "error": float(self.error),
            "length": float(self.length),
            "segments": [s.role for s in self.segments],
            "num_samples": int(self.trajectory.ts.shape[0]),
        }

    def __repr__(self) -> str:
        try:
            return (
                f"Plan(status={self.status!r}, error={float(self.error):.3e}, "
                f"length={float(self.length):.4f}, "
                f"segments={[s.role for s in self.segments]})"
            )
        except Exception:  # traced or batched
            return "Plan(<batched>)"
