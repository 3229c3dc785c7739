"""The physical check of a rolling trajectory (docs/math.md section 3): no slip, no spin.

Independent of charts: from the sampled poses alone (central finite differences in
time, fourth order by default), the material point of obj1 at the contact must have zero velocity relative
to obj2 and the relative angular velocity must have no component along the contact
normal.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._contact import Config, ContactPair, as_config
from ._misc import safe_norm
from ._results import RESULTS, raise_if_failed
from ._stored import stored_program


class PoseCheck(eqx.Module):
    """Per interior sample (N - 2 for `order=2`, N - 4 for `order=4`): `slip` =
    |d/dt (g c1)| with c1 held fixed in obj1's body, `spin` = |omega . n2|, and
    `speed` = |d/dt c2| (speed of the contact point on obj2) to scale them.
    `max_slip`, `max_spin` are relative to the largest speed, so they are
    O(dt^order) for a rolling trajectory (and O(1) for one that slips or spins).
    Where the contact point does not move (largest speed at most `speed_rounding`,
    the rounding of the finite differences of a constant contact point: a constant
    curve), there is no speed to scale by: they are then the largest absolute slip
    and spin, themselves rounding.

    `speed_rounding` (scalar): `jr.pose_check` sets it to 16 eps (1 + max |c2|)
    max_m sum_k |w_mk| for the stencil weights w; 0 for a `PoseCheck` built by
    hand."""

    slip: Array
    spin: Array
    speed: Array
    speed_rounding: Array | float = 0.0

    @property
    def max_slip(self) -> Array:
        return _relative_max(self.slip, self.speed, self.speed_rounding)

    @property
    def max_spin(self) -> Array:
        return _relative_max(self.spin, self.speed, self.speed_rounding)


@jax.jit
def _relative_max(x: Array, speed: Array, rounding) -> Array:
    """`max(x) / max(speed)`, or `max(x)` where `max(speed) <= rounding`: one
    compiled program (eagerly, each of its operations would compile alone)."""
    top = jnp.max(speed)
    return jnp.max(x) / jnp.where(top > rounding, top, jnp.ones_like(top))


def _stencil_weights(ts: Array, half: int) -> Array:
    """First-derivative finite-difference weights (M, 2 * half + 1) at the interior
    samples `ts[half:-half]`, exact for polynomials of degree 2 * half (Fornberg's
    moment conditions, solved per sample; non-uniform save times are fine)."""
    m = ts.shape[0] - 2 * half
    width = 2 * half + 1
    idx = jnp.arange(m)[:, None] + jnp.arange(width)[None, :]
    offsets = ts[idx] - ts[half : half + m, None]  # (M, width)
    h = (offsets[:, -1] - offsets[:, 0]) / (2 * half)
    x = offsets / h[:, None]
    powers = jnp.arange(width)
    A = x[:, None, :] ** powers[None, :, None]  # (M, width [power], width [sample])
    rhs = jnp.zeros((width,), ts.dtype).at[1].set(1.0)
    w = jnp.linalg.solve(A, jnp.broadcast_to(rhs, (m, width))[..., None])[..., 0]
    return w / h[:, None]


def pose_check(
    pair: ContactPair, trajectory, corners=None, *, order: int = 4
) -> PoseCheck:
    """No-slip / no-spin check of `trajectory` (a `jr.Trajectory`, or anything with
    `ts`, `states`, `charts`, `poses`) by central finite differences of its poses in
    time: `order=4` (default, five-point stencils) or `order=2` (three-point), so
    the check's own error is O(dt^order) on smooth pieces. A stencil that straddles
    a corner of the path (where the rolling axis jumps) is only O(dt) accurate; pass
    the corner times `corners` (e.g. a polyline's `jump_ts`, `plan.corner_ts`) to
    leave those samples out (reported as 0)."""
    if not isinstance(pair, ContactPair):
        raise TypeError(
            f"pose_check: `pair` must be a jr.ContactPair, got {type(pair).__name__}."
        )
    if order not in (2, 4):
        raise ValueError(f"pose_check: `order` must be 2 or 4, got {order!r}.")
    if not all(hasattr(trajectory, k) for k in ("ts", "states", "charts", "poses")):
        raise TypeError(
            "pose_check: `trajectory` must be a jr.Trajectory (or have `ts`, `states`, "
            f"`charts` and `poses`), got {type(trajectory).__name__}."
        )
    half = order // 2
    ts = trajectory.ts
    g = trajectory.poses
    n = ts.shape[0] if ts.ndim == 1 else 0
    if n < 2 * half + 1 or g.shape != (n, 4, 4):
        raise ValueError(
            f"pose_check: needs one trajectory with at least {2 * half + 1} samples "
            f"(central differences of order {order}): `ts` of shape (N,) and `poses` "
            f"(N, 4, 4), got {ts.shape} and {g.shape}. Lift with more save times "
            "(`n_save=` or `ts=`)."
        )
    if corners is not None and not eqx.is_array(corners):
        corners = np.asarray(corners, np.float64)  # an array: new values, no retrace
    check, nonfinite, not_increasing = _pose_check_program(
        pair, ts, g, trajectory.states, trajectory.charts, corners, half
    )
    check = raise_if_failed(
        check,
        nonfinite,
        "pose_check: the trajectory contains NaN or inf (a failed lift? see "
        "`trajectory.result`). ",
    )
    return raise_if_failed(check, not_increasing, "pose_check: ")


@stored_program
@eqx.filter_jit
def _pose_check_program(pair, ts, g, states, charts, corners, half):
    """`pose_check` as one compiled program: the `PoseCheck` and two results
    (`nonfinite_input`, `ts_not_increasing`), raised after it returns."""
    n = ts.shape[0]
    finite = (
        jnp.all(jnp.isfinite(ts))
        & jnp.all(jnp.isfinite(g))
        & jnp.all(jnp.isfinite(states))
    )
    distinct = jnp.all(jnp.diff(ts) > 0)

    def frames(state, charts):
        return pair.contact_frames(Config(state, charts))

    F1, c1, F2, c2 = jax.vmap(frames)(states, charts)
    m = n - 2 * half
    w = _stencil_weights(ts, half)  # (M, width)
    idx = jnp.arange(m)[:, None] + jnp.arange(2 * half + 1)[None, :]

    def deriv(x):
        return jnp.einsum("mk,mk...->m...", w, x[idx])

    mid = slice(half, half + m)
    dg = deriv(g)
    R = g[mid, :3, :3]
    dR, do = dg[:, :3, :3], dg[:, :3, 3]
    slip = safe_norm(jnp.einsum("nij,nj->ni", dR, c1[mid]) + do)
    W = jnp.einsum("nij,nkj->nik", dR, R)  # Rdot R^T, skew
    omega = 0.5 * jnp.stack(
        [W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], -1
    )
    n2 = F2[mid, :, 2]
    spin = jnp.abs(jnp.sum(omega * n2, -1))
    speed = safe_norm(deriv(c2))
    # |sum_k w_k c2| for a constant c2 is at most ~eps sum_k |w_k| |c2|
    eps = jnp.finfo(ts.dtype).eps
    speed_rounding = (
        16 * eps * (1 + jnp.max(jnp.abs(c2))) * jnp.max(jnp.sum(jnp.abs(w), axis=1))
    )
    if corners is not None:
        c = jnp.asarray(corners, ts.dtype).reshape(-1)
        lo, hi = ts[: n - 2 * half], ts[2 * half :]
        straddle = (lo[:, None] < c[None, :]) & (c[None, :] < hi[:, None])
        keep = ~jnp.any(straddle, axis=1)
        slip, spin = jnp.where(keep, slip, 0.0), jnp.where(keep, spin, 0.0)
    nonfinite = RESULTS.where(finite, RESULTS.successful, RESULTS.nonfinite_input)
    not_increasing = RESULTS.where(
        finite & ~distinct, RESULTS.ts_not_increasing, RESULTS.successful
    )
    check = PoseCheck(slip=slip, spin=spin, speed=speed, speed_rounding=speed_rounding)
    return check, nonfinite, not_increasing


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
