"""Algorithm 4.1 for a ball on the plane: the three steps as plane polylines.

`ball_plan_polylines` is written for one (p0, pf) and is vmappable: every step has a
fixed number of vertices (a Lemma 4.1 square that is not needed is a null polygon,
all of its vertices at the current point), so a batch of plans is one array program.
"""

import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array

from .._contact import Config
from .._misc import safe_norm, wrap_angle
from . import _ball as B

N_STEP1 = 2
N_POLY = 5
# vertex counts per role (each polygon shares its first vertex with the previous end)
LAYOUT = (
    ("step 1", 2),
    ("bracket", 5),
    ("bracket", 5),
    ("bracket", 5),
    ("holonomy", 9),
)


def _psi_in_chart(sphere, R: Array, q1: Array, chart1) -> Array:
    """psi of orientation `R` measured against obj1's frame in (q1, chart1) (plane
    frame F2 = I)."""
    F1 = sphere.frame(q1, chart1).frame
    Qm = B.mm(R, F1).T
    return jnp.arctan2(-Qm[0, 1], Qm[0, 0])


def holonomy_search(delta: Array, radius: Array) -> Array:
    """Step 3's holonomy-matching search over the loop family `B.step3_loop` (signed
    parameter s: l = |s|, mirrored for s < 0): the loop whose closed-form holonomy
    is `delta` (`holonomy_search_x`). Returns `s` in [-pi/2, pi/2]."""
    x = holonomy_search_x(delta, radius)
    return jnp.where(x < 0, -1.0, 1.0) * B.step2b_l(jnp.abs(x))


def holonomy_search_x(delta: Array, radius: Array) -> Array:
    """`holonomy_search` in the polygon's signed parameter `x` (`B.loop_holonomy_x`,
    the same loops), for any `delta` (taken modulo 2 pi, into [-pi, pi)). Returns
    `x` in [-pi/2, pi/2].

    The family's holonomy is explicit in `x`, odd and strictly increasing from -pi
    at `x = -pi/2` to pi at `x = pi/2` (tests/test_plan.py checks it on a fine
    grid), so `holonomy(x) - delta` (not wrapped) changes sign once on the whole
    interval and bisection (optimistix) brackets the root from the start: no
    derivative, hence no jvp or linear solve in the program, and one copy of the
    family's holonomy in it (a grid of candidates to pick the bracket first would
    be a second copy: about a fifth of the compile time of the plan's polylines).
    It halves the bracket to round-off in ~52 of its 80 steps. `flip=False`
    states the increase (the solver's default "detect" evaluates both ends and
    checks the bracket with `eqx.error_if`, a host callback that keeps the whole
    plan program out of JAX's persistent cache); the plan's pose check catches a
    bad root."""
    tol = 1e-15 if delta.dtype == jnp.float64 else 1e-6
    delta = wrap_angle(delta)

    def fn(x, args):
        return B.loop_holonomy_x(x, radius) - delta

    sol = optx.root_find(
        fn,
        optx.Bisection(rtol=tol, atol=tol, flip=False),
        jnp.zeros_like(delta),
        options=dict(lower=-B.HALF_PI, upper=B.HALF_PI),
        max_steps=80,
        throw=False,
    )
    return jnp.clip(sol.value, -B.HALF_PI, B.HALF_PI)


def ball_plan_polylines(pair, p0: Config, pf: Config):
    """The plane polylines of Algorithm 4.1 for a ball on the plane.

    `pair.obj1` is what `sphere_radius` declares: a round ball centred at its body
    origin in the paper's charts (only its `embed`, `inverse`, `best_chart` and
    frames are used; the end configuration is found from chart 0, whose closure
    covers the ball), `pair.obj2` the plane z = 0 in its isometric chart (`flat`).

    Returns `(vertices, predicted)`: the whole path as one plane polyline (V, 2)
    with V = 22 (Step 1: 2; Step 2: three polygons of 5; Step 3: 9, sharing end
    points) and the configuration predicted by the closed-form roll."""
    sphere = pair.obj1
    dtype = p0.coords.dtype
    radius = jnp.asarray(sphere.sphere_radius, dtype)
    R = pair.pose(p0, check=False)[:3, :3]
    a, b = p0.u2, pf.u2

    # Step 1: the straight plane segment from u2^0 to u2^f.
    step1 = jnp.stack([a, b])
    R = B.roll_segment(R, a, b, radius)

    # Step 2: move the ball's contact point to u1^f along the great circle:
    # Lemma 4.1 squares while the distance is >= pi/2, then one Step 2B polygon.
    bf = sphere.embed(pf.u1, pf.chart1)
    bf = bf / safe_norm(bf)
    # (x = pi/2 is the square: no root find)
    # Each polygon's rotation comes with its aiming (`B.aim_with_rotation`): one
    # product of rotations per polygon shape in the program, not one per use.
    square = B.polygon_from_x(jnp.asarray(B.HALF_PI, dtype), radius)
    square_rotation = B.polygon_rotation(square, radius)

    def lemma_square(R, _):
        bc = B.contact_body_point(R)
        d = jnp.arccos(jnp.clip(B.dot(bc, bf), -1.0, 1.0))
        use = d >= B.HALF_PI
        target = B.toward(bc, bf, jnp.asarray(B.HALF_PI, dtype))
        P, M = B.aim_with_rotation(R, square, target, radius, b, square_rotation)
        P = jnp.where(use, P, jnp.broadcast_to(b[None, :], P.shape))
        R = jnp.where(use, B.mm(M, R), R)
        return R, P

    # At most two squares (the contact point is at most pi from u1^f): one scan
    # body in the program, not two copies.
    R, squares = jax.lax.scan(lemma_square, R, None, length=2)
    polys = [squares[0], squares[1]]
    bc = B.contact_body_point(R)
    l = jnp.arccos(jnp.clip(B.dot(bc, bf), -1.0, 1.0))
    use = l > (1e-13 if dtype == jnp.float64 else 1e-6)
    P, M = B.aim_with_rotation(R, B.step2b_polygon(l, radius), bf, radius, b)
    P = jnp.where(use, P, jnp.broadcast_to(b[None, :], P.shape))
    R = jnp.where(use, B.mm(M, R), R)
    polys.append(P)

    # Step 3: a loop with closed plane and ball traces whose holonomy is the rest.
    psi = _psi_in_chart(sphere, R, pf.u1, pf.chart1)
    delta = wrap_angle(pf.psi - psi)
    x3 = holonomy_search_x(delta, radius)
    loop, M = B.step3_loop_with_rotation(R, x3, radius, b)
    use = jnp.abs(delta) > (1e-14 if dtype == jnp.float64 else 1e-6)
    loop = jnp.where(use, loop, jnp.broadcast_to(b[None, :], loop.shape))
    R = jnp.where(use, B.mm(M, R), R)

    vertices = jnp.concatenate([step1] + [P[1:] for P in polys] + [loop[1:]], axis=0)
    coords, charts = B.config_from_orientation(pair, R, b)
    return vertices, Config(coords, charts)


def layout_vertices(layout=LAYOUT) -> int:
    """The number of vertices of a plan with this `layout` (`split_vertices`'s: each
    piece shares its first vertex with the previous one's last); 22 for LAYOUT."""
    return sum(n for _, n in layout) - len(layout) + 1


def split_vertices(vertices: Array, layout=LAYOUT):
    """Split a plan's vertices back into its (role, polyline) pieces: `layout` is
    `((role, vertex count), ...)`, each piece sharing its first vertex with the
    previous one's last (default: Algorithm 4.1's 22 vertices, LAYOUT)."""
    pieces = []
    start = 0
    for role, n in layout:
        pieces.append((role, vertices[start : start + n]))
        start += n - 1
    return pieces
