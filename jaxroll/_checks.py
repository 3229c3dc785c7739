"""The physical check of a rolling trajectory (MATH.md section 2): no slip, no spin.

Independent of charts: from the sampled poses alone (central finite differences in
time), the material point of obj1 at the contact must have zero velocity relative
to obj2 and the relative angular velocity must have no component along the contact
normal.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array

from ._contact import Config, ContactPair
from ._misc import safe_norm


class PoseCheck(eqx.Module):
    """Per interior sample (N - 2,): `slip` = |d/dt (g c1)| with c1 held fixed in
    obj1's body, `spin` = |omega . n2|, and `speed` = |d/dt c2| (speed of the contact
    point on obj2) to scale them. `max_slip`, `max_spin` are relative to the largest
    speed, so they are O(dt^2) for a rolling trajectory."""

    slip: Array
    spin: Array
    speed: Array

    @property
    def max_slip(self) -> Array:
        return jnp.max(self.slip) / jnp.maximum(jnp.max(self.speed), 1e-300)

    @property
    def max_spin(self) -> Array:
        return jnp.max(self.spin) / jnp.maximum(jnp.max(self.speed), 1e-300)


def pose_check(pair: ContactPair, trajectory, corners=None) -> PoseCheck:
    """No-slip / no-spin check of `trajectory` (a `jr.Trajectory`, or anything with
    `ts`, `states`, `charts`, `poses`) by central differences of its poses: O(dt^2)
    on smooth pieces. A stencil that straddles a corner of the path (where the
    rolling axis jumps) is only O(dt) accurate; pass the corner times `corners`
    (e.g. a polyline's `jump_ts`) to leave those samples out (reported as 0)."""
    if not isinstance(pair, ContactPair):
        raise TypeError(
            f"pose_check: `pair` must be a jr.ContactPair, got {type(pair).__name__}."
        )
    if not all(hasattr(trajectory, k) for k in ("ts", "states", "charts", "poses")):
        raise TypeError(
            "pose_check: `trajectory` must be a jr.Trajectory (or have `ts`, `states`, "
            f"`charts` and `poses`), got {type(trajectory).__name__}."
        )
    ts = trajectory.ts
    g = trajectory.poses
    n = ts.shape[0] if ts.ndim == 1 else 0
    if n < 3 or g.shape != (n, 4, 4):
        raise ValueError(
            "pose_check: needs one trajectory with at least 3 samples (central "
            f"differences): `ts` of shape (N,) and `poses` (N, 4, 4), got {ts.shape} "
            f"and {g.shape}. Lift with more save times (`n_save=` or `ts=`)."
        )
    finite = (
        jnp.all(jnp.isfinite(ts))
        & jnp.all(jnp.isfinite(g))
        & jnp.all(jnp.isfinite(trajectory.states))
    )
    g = eqx.error_if(
        g,
        ~finite,
        "pose_check: the trajectory contains NaN or inf (a failed lift? see "
        "`trajectory.result`).",
    )

    def frames(state, charts):
        return pair.contact_frames(Config(state, charts))

    F1, c1, F2, c2 = jax.vmap(frames)(trajectory.states, trajectory.charts)
    dt = (ts[2:] - ts[:-2])[:, None, None]
    dg = (g[2:] - g[:-2]) / dt
    R = g[1:-1, :3, :3]
    dR, do = dg[:, :3, :3], dg[:, :3, 3]
    c1m = c1[1:-1]
    slip = safe_norm(jnp.einsum("nij,nj->ni", dR, c1m) + do)
    W = jnp.einsum("nij,nkj->nik", dR, R)  # Rdot R^T, skew
    w = 0.5 * jnp.stack(
        [W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], -1
    )
    n2 = F2[1:-1, :, 2]
    spin = jnp.abs(jnp.sum(w * n2, -1))
    speed = safe_norm((c2[2:] - c2[:-2]) / dt[:, 0])
    if corners is not None:
        c = jnp.asarray(corners, ts.dtype).reshape(-1)
        straddle = (ts[:-2, None] < c[None, :]) & (c[None, :] < ts[2:, None])
        keep = ~jnp.any(straddle, axis=1)
        slip, spin = jnp.where(keep, slip, 0.0), jnp.where(keep, spin, 0.0)
    return PoseCheck(slip=slip, spin=spin, speed=speed)
