"""Closed-form SO(3) helpers on unit quaternions (scalar first, `(w, x, y, z)`).

A unit quaternion `q` acts on vectors as `v -> q v q*`; `to_matrix(q)` is that
rotation's matrix, `mul(a, b)` the rotation `a` after `b` (so
`to_matrix(mul(a, b)) = to_matrix(a) @ to_matrix(b)`). `exp(w)` is the rotation by
the angle `|w|` about the axis `w / |w|` (right-handed), `log` its inverse on
angles in `[0, pi]`. Everything is for one quaternion or vector; batch with
`jax.vmap`. Norms and divisions that can hit zero use the double-`where` trick, so
gradients at the identity are finite.

These are the rotations of a sphere rolling on a plane or a sphere, whose rolling
equations are linear on SO(3) (docs/math.md section 5): `jaxroll._rotation_lift`.
"""

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = [
    "conj",
    "exp",
    "from_matrix",
    "hat",
    "identity",
    "log",
    "mul",
    "rotate",
    "to_matrix",
]

Quat = Float[Array, "4"]
Vec3 = Float[Array, "3"]


def identity(dtype=float) -> Quat:
    """The identity rotation `(1, 0, 0, 0)`."""
    return jnp.asarray([1.0, 0.0, 0.0, 0.0], dtype)


def mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product `a b` (4,): the rotation `b` followed by `a`."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def conj(q: Quat) -> Quat:
    """The conjugate (the inverse rotation of a unit quaternion)."""
    return q * jnp.asarray([1.0, -1.0, -1.0, -1.0], q.dtype)


def hat(w: Vec3) -> Float[Array, "3 3"]:
    """The skew matrix `[w]x` with `[w]x v = w x v`."""
    z = jnp.zeros_like(w[0])
    return jnp.stack(
        [
            jnp.stack([z, -w[2], w[1]]),
            jnp.stack([w[2], z, -w[0]]),
            jnp.stack([-w[1], w[0], z]),
        ]
    )


def exp(w: Vec3) -> Quat:
    """The unit quaternion of the rotation vector `w` (3,): angle `|w|` about
    `w / |w|`, `(cos(|w|/2), sin(|w|/2) w / |w|)`."""
    sq = jnp.sum(w * w)
    small = sq < 1e-12
    theta = jnp.sqrt(jnp.where(small, 1.0, sq))
    cos_half = jnp.where(small, 1.0 - sq / 8.0, jnp.cos(theta / 2))
    half_sinc = jnp.where(small, 0.5 - sq / 48.0, jnp.sin(theta / 2) / theta)
    return jnp.concatenate([cos_half[None], half_sinc * w])


def log(q: Quat) -> Vec3:
    """The rotation vector (3,) of the unit quaternion `q`, angle in `[0, pi]`
    (`q` and `-q` give the same vector)."""
    q = jnp.where(q[0] < 0, -q, q)
    v = q[1:]
    sq = jnp.sum(v * v)
    small = sq < 1e-16
    s = jnp.sqrt(jnp.where(small, 1.0, sq))
    # angle / s -> 2 / w as s -> 0
    scale = jnp.where(small, 2.0 / q[0], 2 * jnp.arctan2(s, q[0]) / s)
    return scale * v


def rotate(q: Quat, v: Vec3) -> Vec3:
    """`q v q*`: the vector `v` (3,) rotated by the unit quaternion `q`."""
    u, w = q[1:], q[0]
    t = 2 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def to_matrix(q: Quat) -> Float[Array, "3 3"]:
    """The rotation matrix (3, 3) of `q` (normalised first, so an integrated
    quaternion whose norm drifted still gives a rotation)."""
    q = q / jnp.sqrt(jnp.sum(q * q))
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack(
        [
            jnp.stack(
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]
            ),
            jnp.stack(
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]
            ),
            jnp.stack(
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]
            ),
        ]
    )


def from_matrix(R: Float[Array, "3 3"]) -> Quat:
    """A unit quaternion of the rotation matrix `R` (Shepperd's method: the largest
    of the four squared components is taken as the pivot, so it is well conditioned
    for every rotation). The sign is that of the pivot component."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    cands = jnp.stack(
        [
            jnp.stack(
                [1 + tr, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]
            ),
            jnp.stack(
                [
                    R[2, 1] - R[1, 2],
                    1 + R[0, 0] - R[1, 1] - R[2, 2],
                    R[0, 1] + R[1, 0],
                    R[0, 2] + R[2, 0],
                ]
            ),
            jnp.stack(
                [
                    R[0, 2] - R[2, 0],
                    R[0, 1] + R[1, 0],
                    1 - R[0, 0] + R[1, 1] - R[2, 2],
                    R[1, 2] + R[2, 1],
                ]
            ),
            jnp.stack(
                [
                    R[1, 0] - R[0, 1],
                    R[0, 2] + R[2, 0],
                    R[1, 2] + R[2, 1],
                    1 - R[0, 0] - R[1, 1] + R[2, 2],
                ]
            ),
        ]
    )
    k = jnp.argmax(jnp.diagonal(cands))
    c = cands[k]
    return c / jnp.sqrt(jnp.sum(c * c))
