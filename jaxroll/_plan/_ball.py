"""Algorithm 4.1 for a ball of radius r rolling on the plane (docs/math.md section 7).

For the ball, the lift of a straight plane segment of length s in direction d is a
rotation of the ball by s/r about the horizontal axis `e_z x d` (Proposition 4.1 in
closed form), so the lift of a plane polygon is a product of rotations: exact and
cheap, which is what the aiming of Step 2 and the holonomy-matching search of Step 3
use. The plan's trajectory is then integrated with `jr.lift` and checked.

Orientation state: `R` (3, 3) maps ball body coordinates to plane coordinates (the
rotation block of `pair.pose`); the contact point on the ball is `R^T (0, 0, -r)`.
"""

import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, ArrayLike

from .._misc import safe_norm

HALF_PI = jnp.pi / 2


# Products of these small matrices as broadcast multiply-adds: XLA fuses them with
# their neighbours, where each `dot` would be a kernel of its own (about four times
# the compile time of the elementwise form for a 3x3 product on CPU).
def mm(a: Array, b: Array) -> Array:
    """`a @ b` over the last two axes (leading axes broadcast)."""
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def mv(a: Array, v: Array) -> Array:
    """`a @ v`, a matrix (m, k) times a vector (k,)."""
    return jnp.sum(a * v[None, :], axis=-1)


def dot(u: Array, v: Array) -> Array:
    """`u . v` of two vectors."""
    return jnp.sum(u * v)


def rodrigues(axis: Array, angle: Array) -> Array:
    """Rotation by `angle` about the unit vector `axis` (3,)."""
    k = jnp.array(
        [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]],
        dtype=axis.dtype,
    )
    eye = jnp.eye(3, dtype=axis.dtype)
    return eye + jnp.sin(angle) * k + (1 - jnp.cos(angle)) * mm(k, k)


def roll_segment(R: Array, a: Array, b: Array, radius: Array) -> Array:
    """Orientation after rolling the ball straight along the plane from `a` to `b`."""
    d = jnp.concatenate([b - a, jnp.zeros((1,), a.dtype)])
    s = safe_norm(d)
    axis = jnp.cross(jnp.array([0.0, 0.0, 1.0], a.dtype), d)
    axis = axis / jnp.where(s == 0, 1.0, s)
    return mm(rodrigues(axis, s / radius), R)


def roll_polygon(R: Array, vertices: Array, radius: Array) -> Array:
    """Orientation after rolling along the polyline `vertices` (V, 2): the product
    `M_{V-1} ... M_1 R` of the segments' rotations, all built at once (`jax.vmap`)
    and multiplied pairwise in `ceil(log2(V - 1))` batched products (a loop-free
    program: a `lax.scan` of the segments compiles to an XLA while loop, several
    times slower to compile for these few segments)."""
    eye = jnp.eye(3, dtype=R.dtype)
    Ms = jax.vmap(lambda a, b: roll_segment(eye, a, b, radius))(
        vertices[:-1], vertices[1:]
    )
    while Ms.shape[0] > 1:
        if Ms.shape[0] % 2:
            Ms = jnp.concatenate([Ms, eye[None]])
        Ms = mm(Ms[1::2], Ms[0::2])  # later @ earlier
    return mm(Ms[0], R)


def step2b_x(l: Array) -> Array:
    """The unique root in (0, pi/2] of `2x - 2 arctan(2x/pi) = l` (Step 2B), for
    `0 <= l <= pi/2` (x = pi/2 at l = pi/2: the polygon becomes Lemma 4.1's square).
    Solved by bisection (optimistix); differentiable in `l` (implicit function)."""
    l = jnp.clip(l, 0.0, HALF_PI)

    def fn(x, l):
        return 2 * x - 2 * jnp.arctan(2 * x / jnp.pi) - l

    # f is increasing and convex on [0, pi/2] with f(pi/2) >= 0, so Newton's method
    # from the right end converges monotonically.
    tol = 1e-14 if l.dtype == jnp.float64 else 1e-6
    sol = optx.root_find(
        fn,
        optx.Newton(rtol=tol, atol=tol),
        HALF_PI * jnp.ones_like(l),
        args=l,
        max_steps=100,
        throw=False,
    )
    return sol.value


def step2b_l(x: Array) -> Array:
    """The arc `l = 2x - 2 arctan(2x/pi)` that the Step 2B polygon of parameter `x`
    moves the contact point by (the inverse of `step2b_x`), in closed form."""
    return 2 * x - 2 * jnp.arctan(2 * x / jnp.pi)


def step2b_polygon(l: Array, radius: ArrayLike) -> Array:
    """The plane polygon A(0,0) -> B(x,0) -> C(x, pi/2) -> D -> A of Step 2B, D the
    mirror image of B in the line AC, scaled by the radius: moves the contact point
    on the ball by `l` (radians of arc), `x = step2b_x(l)`. Shape (5, 2)."""
    return polygon_from_x(step2b_x(l), radius)


def polygon_from_x(x: Array, radius: ArrayLike) -> Array:
    """`step2b_polygon` from its parameter `x` in [0, pi/2] (no root find: it moves
    the contact point by `step2b_l(x)`; `x = pi/2` is Lemma 4.1's square)."""
    x = jnp.asarray(x)
    h = HALF_PI * jnp.ones_like(x)
    A = jnp.zeros(2, x.dtype)
    B = jnp.stack([x, jnp.zeros_like(x)])
    C = jnp.stack([x, h])
    cc = dot(C, C)
    D = 2 * dot(B, C) / jnp.where(cc == 0, 1.0, cc) * C - B
    return radius * jnp.stack([A, B, C, D, A])


def contact_body_point(R: Array) -> Array:
    """Unit vector (ball body frame) of the contact point for orientation `R`."""
    return -R[2]  # R^T (0, 0, -1)


def polygon_rotation(vertices: Array, radius: Array) -> Array:
    """The rotation `M` of rolling along the plane polyline `vertices` (V, 2):
    `roll_polygon(R, vertices) = M R` for every `R`, wherever the polyline starts
    (only its segments enter)."""
    return roll_polygon(jnp.eye(3, dtype=vertices.dtype), vertices, radius)


def aim_with_rotation(
    R: Array,
    polygon: Array,
    target: Array,
    radius: Array,
    start: Array,
    rotation: Array | None = None,
) -> tuple[Array, Array]:
    """Rotate `polygon` (starting at the origin) about its start and translate it to
    `start` so that rolling along it takes the contact point (unit body vector) to
    `target`, which must be at the polygon's arc distance from the current point.
    Returns the aimed polygon and its rotation `M` (`roll_polygon(R, P) = M R`),
    from the polygon's own rotation `rotation` (`polygon_rotation`, computed when
    None).

    Rotating a plane path by beta about the contact point turns each segment's
    axis `e_z x d` by `Rz(beta)`, which conjugates its rotation: `M = Rz(beta) M0
    Rz(beta)^T`, so the world direction of the new contact point turns by beta and
    the aimed polygon needs no product of its own."""
    M0 = polygon_rotation(polygon, radius) if rotation is None else rotation
    w0 = contact_body_point(M0)
    t = mv(R, target)
    beta = jnp.arctan2(t[1], t[0]) - jnp.arctan2(w0[1], w0[0])
    c, s = jnp.cos(beta), jnp.sin(beta)
    rot = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    rz = jnp.stack(
        [
            jnp.stack([c, -s, zero]),
            jnp.stack([s, c, zero]),
            jnp.stack([zero, zero, one]),
        ]
    )
    return mm(polygon, rot.T) + start[None, :], mm(mm(rz, M0), rz.T)


def toward(b: Array, bf: Array, angle: Array) -> Array:
    """The point at arc `angle` from unit vector `b` on the great circle to `bf`
    (any great circle when `bf = -b`)."""
    t = bf - dot(b, bf) * b
    nt = safe_norm(t)
    # Antipodal target: any perpendicular direction will do.
    e = jnp.eye(3, dtype=b.dtype)[jnp.argmin(jnp.abs(b))]
    alt = e - dot(b, e) * b
    t = jnp.where(nt > 1e-12, t / jnp.where(nt == 0, 1.0, nt), alt / safe_norm(alt))
    return jnp.cos(angle) * b + jnp.sin(angle) * t


def _signed_x(s: Array) -> Array:
    """The signed polygon parameter `x` of the signed arc `s` (`l = |s|`)."""
    return jnp.where(s < 0, -1.0, 1.0) * step2b_x(jnp.abs(s))


def loop_holonomy(s: Array, radius: Array) -> Array:
    """delta psi of the Step 3 loop of signed parameter `s` in [-pi/2, pi/2]
    (`l = |s|`, mirrored for `s < 0`): an odd, increasing function from -pi to pi."""
    return loop_holonomy_x(_signed_x(s), radius)


def loop_holonomy_x(x: Array, radius: Array) -> Array:
    """`loop_holonomy` in the polygon's signed parameter `x` (`s = sign(x)
    step2b_l(|x|)`), in closed form (no root find): odd and increasing in `x`."""
    R0 = jnp.eye(3, dtype=x.dtype)
    _, M = step3_loop_with_rotation(R0, x, radius, jnp.zeros(2, x.dtype))
    return -jnp.arctan2(M[1, 0], M[0, 0])


def step3_loop(R: Array, l: Array, sign: Array, radius: ArrayLike, start: Array):
    """The Step 3 loop: the Step 2B polygon of parameter `l` (mirrored when
    `sign < 0`), then the same polygon aimed back at the start point. Its plane trace
    and its trace on the ball are closed; its holonomy runs from 0 (l = 0) to pi
    (l = pi/2, two Lemma 4.1 squares) with the sign of `sign`. Shape (9, 2)."""
    x = jnp.where(sign < 0, -1.0, 1.0) * step2b_x(l)
    return step3_loop_x(R, x, radius, start)


def step3_loop_x(R: Array, x: Array, radius: ArrayLike, start: Array):
    """`step3_loop` from the signed polygon parameter `x` (`|x|` the Step 2B
    parameter, mirrored when `x < 0`). Shape (9, 2)."""
    return step3_loop_with_rotation(R, x, radius, start)[0]


def step3_loop_with_rotation(R: Array, x: Array, radius: ArrayLike, start: Array):
    """`step3_loop_x` and the loop's rotation `M` (`roll_polygon(R, loop) = M R`):
    one polygon's product of rotations serves both of its halves
    (`aim_with_rotation`). Shapes (9, 2) and (3, 3)."""
    P = polygon_from_x(jnp.abs(x), radius)
    P = P * jnp.stack([jnp.ones_like(x), jnp.where(x < 0, -1.0, 1.0)])[None, :]
    MP = polygon_rotation(P, radius)
    b0 = contact_body_point(R)
    first = P + start[None, :]
    second, M2 = aim_with_rotation(mm(MP, R), P, b0, radius, start, MP)
    return jnp.concatenate([first, second[1:]], axis=0), mm(M2, MP)


def config_from_orientation(pair, R: Array, centre_xy: Array, chart_hint=None):
    """Configuration (coords (5,), charts (2,)) of the ball with orientation `R` whose
    contact point on the plane is `centre_xy`."""
    sphere = pair.obj1
    radius = jnp.asarray(sphere.sphere_radius, R.dtype)
    b = contact_body_point(R) * radius
    q0 = sphere.inverse(b, 0)
    chart, q1 = sphere.best_chart(q0, 0)
    F1 = sphere.frame(q1, chart).frame
    Qm = mm(R, F1).T  # F2 = I for the plane
    psi = jnp.arctan2(-Qm[0, 1], Qm[0, 0])
    coords = jnp.concatenate([q1, centre_xy, psi[None]])
    return coords, jnp.stack([chart, jnp.asarray(0, jnp.int32)])
