"""Contact pairs: rolling fields, Montana's equations, poses and their inverse.

The main independent check is physical (MATH.md sections 2-3): integrate
`pair.velocity` with diffrax for a commanded slip `v` and angular velocity `omega`,
then differentiate `pair.pose` (built from the contact frames alone, not from the
kinematic equations) along the solution; the slip of obj1's material contact point
and the relative angular velocity, in obj1's contact frame, must be the commanded
ones. The rolling fields are also checked against a sympy derivation, and the pose
trajectory against a reparametrized copy of the same bodies.
"""

import math

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp

import jaxroll as jr

FLOAT64 = jnp.zeros(()).dtype == jnp.float64
TOL = 1e-12 if FLOAT64 else 1e-5
ODE_TOL = 1e-10 if FLOAT64 else 1e-6  # diffrax rtol = atol
TRAJ_TOL = 1e-8 if FLOAT64 else 1e-4  # agreement of two integrated trajectories
# equinox's runtime checks raise EquinoxRuntimeError eagerly; under jax.jit the same
# message arrives wrapped in a JaxRuntimeError (or, from some callbacks, a
# ValueError). Tests match the message.
ERRORS = (eqx.EquinoxRuntimeError, jax.errors.JaxRuntimeError, ValueError)
PI = math.pi

# (omega, v) commands in obj1's contact frame: rolling, MATH.md's sliding and
# spinning case, pure spin, pure slide.
COMMANDS = (
    ((0.3, -0.2, 0.0), (0.0, 0.0, 0.0)),
    ((0.3, -0.2, 0.5), (0.1, 0.25, 0.0)),
    ((0.0, 0.0, 0.7), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (0.2, -0.1, 0.0)),
)
OMEGAS = jnp.asarray([c[0] for c in COMMANDS])
SLIPS = jnp.asarray([c[1] for c in COMMANDS])
# The disk stays upright: omega_x = 0.
DISK_OMEGAS = jnp.array([[0.0, -0.4, 0.0], [0.0, -0.4, 0.3], [0.0, 0.0, 0.5]])
DISK_SLIPS = jnp.array([[0.0, 0.0, 0.0], [0.1, 0.2, 0.0], [0.3, 0.0, 0.0]])


def close(a, b, tol=TOL):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=tol, atol=tol)


def sheared_sphere(radius=1.0):
    """The sphere's chart 0 composed with (u, v) -> (u, v + 0.5u): non-orthogonal."""
    s = jr.Sphere(radius)
    return jr.ParametricSurface(
        lambda q: s.embed(jnp.stack([q[0], q[1] + 0.5 * q[0]]), 0),
        (-PI / 2, -2.5),
        (PI / 2, 2.5),
    )


def sheared_plane():
    return jr.ParametricSurface(
        lambda q: jnp.stack([q[0], q[1] + 0.5 * q[0], jnp.zeros_like(q[0])])
    )


def unit_cup(radius=1.0):
    """The inside of a sphere as a body surface: chart 0 with the normal flipped,
    pointing into the cavity (out of the cup's material)."""
    s = jr.Sphere(radius)
    return jr.ParametricSurface(
        lambda q: s.embed(q, 0), (-PI / 2, -PI), (PI / 2, PI), flip_normal=True
    )


def measured_motion(pair, p, dp):
    """(omega, v) of obj1 relative to obj2, in obj1's contact frame, from the time
    derivative of the pose along p' = dp (MATH.md section 2)."""

    def pose(coords):
        return pair.pose(jr.Config(coords, p.charts), check=False)

    g, dg = jax.jvp(pose, (p.coords,), (dp,))
    R, dR, do = g[:3, :3], dg[:3, :3], dg[:3, 3]
    F1, c1, _, _ = pair.contact_frames(p)
    W = dR @ R.T
    omega = jnp.stack([W[2, 1], W[0, 2], W[1, 0]])
    slip = dR @ c1 + do  # velocity of the material point of obj1 at the contact
    B = R @ F1  # obj1's contact frame in obj2's coordinates
    return B.T @ omega, B.T @ slip, W + W.T


def _world_command(pair, w_world, v_world):
    """Contact-frame components of an angular velocity and slip fixed in obj2's
    frame (obj1's contact frame in obj2's coordinates is R12 F1 = F2 Q(psi)^T)."""

    def command(y):
        F2 = jr.geometry(pair.obj2, y[2:4], check=False).frame
        c, s = jnp.cos(y[4]), jnp.sin(y[4])
        Q = jnp.array([[c, -s, 0.0], [-s, -c, 0.0], [0.0, 0.0, -1.0]])
        B = F2 @ Q.T
        return B.T @ w_world, B.T @ v_world

    return command


REPARAM_W = (0.3, -0.2, 0.4)  # angular velocity in the plane's frame
REPARAM_V = (0.1, 0.05, 0.0)  # slip in the plane's frame
REPARAM_P0 = (0.2, -0.3, 0.1, 0.4, 0.6)


def _reparam_start(A, B):
    """The configuration of B (sheared charts) with the same pose as A at
    REPARAM_P0, computed from the frames alone."""
    pA = jnp.asarray(REPARAM_P0)
    gA = A.pose(pA, check=False)
    u1B = jnp.stack([pA[0], pA[1] - 0.5 * pA[0]])
    u2B = jnp.stack([pA[2], pA[3] - 0.5 * pA[2]])
    F1B = jr.geometry(B.obj1, u1B, check=False).frame
    F2B = jr.geometry(B.obj2, u2B, check=False).frame
    psiB, Qm = _psi_between(F1B, F2B, gA[:3, :3])
    return pA, jnp.concatenate([u1B, u2B, psiB[None]]), gA, Qm


@pytest.fixture(scope="module")
def trajectories():
    """Every integration of this file in one diffrax solve (a dict of states, one
    compilation): Montana's equations for ball-plane and ball-ball2 (two chart
    combinations x COMMANDS each), the ball in a non-orthogonal chart on the plane,
    and the disk, with the motion measured from the
    pose along each solution; and the reparametrization pair A (ball, plane) / B
    (the same through (u, v) -> (u, v + 0.5u)) under a command fixed in space."""
    systems = {}

    def montana(name, pair, charts, omegas, slips, p0):
        rows = [(c, w, v) for c in charts for w, v in zip(omegas, slips, strict=True)]
        args = (
            jnp.asarray([r[0] for r in rows], jnp.int32),
            jnp.asarray([r[1] for r in rows]),
            jnp.asarray([r[2] for r in rows]),
        )

        def rhs(y, a):
            return pair.velocity(jr.Config(y, a[0]), a[1], a[2], check=False)

        def measure(y, a):
            p = jr.Config(y, a[0])
            return measured_motion(pair, p, rhs(y, a))

        y0 = jnp.broadcast_to(jnp.asarray(p0), (len(rows), len(p0)))
        systems[name] = (pair, rhs, measure, y0, args)

    p0 = (0.2, -0.3, 0.1, 0.4, 0.6)
    montana(
        "ball-plane",
        jr.ContactPair(jr.Sphere(1.0), jr.Plane()),
        [(0, 0), (1, 0)],
        OMEGAS,
        SLIPS,
        p0,
    )
    montana(
        "ball-ball2",
        jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0)),
        [(0, 0), (1, 1)],
        OMEGAS,
        SLIPS,
        p0,
    )
    montana(
        "nonorthogonal-plane",
        jr.ContactPair(sheared_sphere(), jr.Plane()),
        [(0, 0)],
        OMEGAS,
        SLIPS,
        p0,
    )
    montana(
        "disk",
        jr.ContactPair(jr.Disk(1.5), jr.Plane()),
        [(0, 0)],
        DISK_OMEGAS,
        DISK_SLIPS,
        (0.3, 0.2, -0.1, 0.7),
    )

    A = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    B = jr.ContactPair(sheared_sphere(), sheared_plane())
    pA, pB, gA, Qm = _reparam_start(A, B)
    for name, pair, y0 in (("reparam-A", A, pA), ("reparam-B", B, pB)):
        command = _world_command(pair, jnp.asarray(REPARAM_W), jnp.asarray(REPARAM_V))

        def rhs(y, a, pair=pair, command=command):
            return pair.velocity(y, *command(y), check=False)

        def measure(y, a, pair=pair, rhs=rhs):
            dy = rhs(y, a)
            _, dc1 = jax.jvp(lambda q: pair.obj1.embed(q), (y[:2],), (dy[:2],))
            _, dc2 = jax.jvp(lambda q: pair.obj2.embed(q), (y[2:4],), (dy[2:4],))
            return pair.pose(y, check=False), dc1, dc2

        systems[name] = (pair, rhs, measure, y0[None], jnp.zeros((1,)))

    ts = jnp.linspace(0.0, 1.0, 6)

    @jax.jit
    def run(y0, args):
        def vf(t, y, args):
            return {k: jax.vmap(systems[k][1])(y[k], args[k]) for k in systems}

        sol = dfx.diffeqsolve(
            dfx.ODETerm(vf),
            dfx.Tsit5(),
            0.0,
            1.0,
            0.05,
            y0,
            args=args,
            stepsize_controller=dfx.PIDController(rtol=ODE_TOL, atol=ODE_TOL),
            saveat=dfx.SaveAt(ts=ts),
            max_steps=4096,
        )
        out = {}
        for k, (_, _, measure, _, _) in systems.items():
            per_time = jax.vmap(measure)
            out[k] = (
                jax.vmap(per_time, in_axes=(0, None), out_axes=1)(sol.ys[k], args[k]),
                sol.ys[k],
            )
        return out

    y0 = {k: v[3] for k, v in systems.items()}
    args = {k: v[4] for k, v in systems.items()}
    out = run(y0, args)
    out["reparam-start"] = (pA, pB, gA, Qm, B)
    out["pairs"] = {k: v[0] for k, v in systems.items()}
    out["args"] = args
    return out


# ------------------------------------------------------------------ Montana's equations

MONTANA_CASES = {
    "ball-plane": (
        lambda: jr.ContactPair(jr.Sphere(1.0), jr.Plane()),
        [(0, 0), (1, 0)],
    ),
    "ball-ball2": (
        lambda: jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0)),
        [(0, 0), (1, 1)],
    ),
    "nonorthogonal-plane": (
        lambda: jr.ContactPair(sheared_sphere(), jr.Plane()),
        [(0, 0)],
    ),
}


@pytest.mark.parametrize("case", ["ball-plane", "ball-ball2", "nonorthogonal-plane"])
def test_montana_against_pose(case, trajectories):
    """Commanded (v, omega) = measured from d/dt pose, along diffrax solutions, for
    rolling, sliding-and-spinning, pure spin and pure slide, in two chart
    combinations each."""
    (omega, v, skew), ys = trajectories[case]
    pair = trajectories["pairs"][case]
    charts, omegas, slips = trajectories["args"][case]
    # The trajectories stay well inside their charts, and every command moved.
    for i, (c1, c2) in enumerate(np.asarray(charts)):
        y = np.asarray(ys[:, i])
        assert min(float(pair.obj1.edge_distance(q, int(c1))) for q in y[:, :2]) > 0.2
        assert min(float(pair.obj2.edge_distance(q, int(c2))) for q in y[:, 2:4]) > 0.2
        assert np.abs(y[-1] - y[0]).max() > 0.05
    close(skew, np.zeros_like(skew), 1e-12 if FLOAT64 else 1e-5)
    tol = 1e-10 if FLOAT64 else 1e-4
    close(omega, np.broadcast_to(omegas[:, None], omega.shape), tol)
    close(v, np.broadcast_to(slips[:, None], v.shape), tol)


POINTWISE_PAIRS = {
    "ball-in-cup2": lambda: jr.ContactPair(jr.Sphere(1.0), unit_cup(2.0)),
    "ellipsoid-ellipsoid": lambda: jr.ContactPair(
        jr.Ellipsoid(1.0, 2.0, 3.0), jr.Ellipsoid(2.0, 1.0, 0.5)
    ),
    "torus-cylinder": lambda: jr.ContactPair(jr.Torus(2.0, 1.0), jr.Cylinder(1.5)),
}


@pytest.mark.parametrize(
    "name",
    [
        "ball-in-cup2",
        pytest.param("ellipsoid-ellipsoid", marks=pytest.mark.slow),
        pytest.param("torus-cylinder", marks=pytest.mark.slow),
    ],
)
def test_montana_pointwise(name):
    """The same identity at random configurations in every chart combination
    (concave contact included), without integrating."""
    pair = POINTWISE_PAIRS[name]()
    rng = np.random.default_rng(0)
    n1, n2 = pair.obj1.num_charts, pair.obj2.num_charts
    charts = jnp.asarray([(i, j) for i in range(n1) for j in range(n2)], jnp.int32)
    coords = jnp.asarray(rng.uniform(-1.0, 1.0, size=(len(charts), 5)))

    def check(coords, charts, omega, v):
        p = jr.Config(coords, charts)
        return measured_motion(pair, p, pair.velocity(p, omega, v))[:2]

    f = jax.jit(jax.vmap(jax.vmap(check, (0, 0, None, None)), (None, None, 0, 0)))
    omega, v = f(coords, charts, OMEGAS, SLIPS)
    close(
        omega, np.broadcast_to(OMEGAS[:, None], omega.shape), 1e-11 if FLOAT64 else 1e-4
    )
    close(v, np.broadcast_to(SLIPS[:, None], v.shape), 1e-11 if FLOAT64 else 1e-4)


def test_disk_against_pose(trajectories):
    """The disk (Example 2.5): rolling, steering and sliding, measured from its pose;
    the rolling fields are the velocities of unit driving (omega_y = -1) and steering
    (omega_z = 1); the pose stands the disk upright on its contact point."""
    r = 1.5
    (omega, v, _), ys = trajectories["disk"]
    pair = trajectories["pairs"]["disk"]
    tol = 1e-10 if FLOAT64 else 1e-4
    close(omega, np.broadcast_to(DISK_OMEGAS[:, None], omega.shape), tol)
    close(v, np.broadcast_to(DISK_SLIPS[:, None], v.shape), tol)

    @jax.jit
    def facts(y):
        p = jr.Config(y)
        X = pair.rolling_fields(p)
        drive = pair.velocity(p, jnp.array([0.0, -1.0, 0.0]))
        steer = pair.velocity(p, jnp.array([0.0, 0.0, 1.0]))
        return X, drive, steer, pair.pose(p)

    for y in np.asarray(ys).reshape(-1, 4)[::3]:
        X, drive, steer, g = facts(jnp.asarray(y))
        close(X[:, 0], drive)
        close(X[:, 1], steer)
        # Rolling the rim angle by du moves the contact point by r du at heading psi.
        close(X[:, 0], [1.0, r * math.cos(y[3]), -r * math.sin(y[3]), 0.0])
        R, o = np.asarray(g[:3, :3]), np.asarray(g[:3, 3])
        close(o, [y[1], y[2], r])  # the centre is r above the contact point
        close(R[2, 1], 0.0)  # the axle (body y) is horizontal
        close(R.T @ R, np.eye(3))
        c1 = np.asarray(pair.obj1.rim(jnp.asarray(y[0]))[0])
        close(R @ c1 + o, [y[1], y[2], 0.0])


def test_rolling_fields_are_velocities_without_slip():
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Ellipsoid(1.0, 2.0, 0.5))

    @jax.jit
    def f(coords, w):
        p = jr.Config(coords, (1, 0))
        return pair.rolling_fields(p) @ w, pair.velocity(
            p, jnp.stack([w[0], w[1], 0.0])
        )

    rng = np.random.default_rng(1)
    for _ in range(4):
        a, b = f(jnp.asarray(rng.uniform(-1, 1, 5)), jnp.asarray(rng.normal(size=2)))
        close(a, b)


# ------------------------------------------------------------------ sympy


def _norm(w):
    # |w| with the square root taken on the chart's domain (cos u > 0), so that the
    # forms come out in closed form and the symbolic inverse stays small.
    return sp.sqrt(sp.factor(sp.trigsimp(w.dot(w)))).replace(sp.Abs, lambda a: a)


def _sympy_forms(f, u, v):
    """M, K, T of MATH.md section 1 for the chart f(u, v), normal f_u x f_v."""
    fu, fv = f.diff(u), f.diff(v)
    N = fu.cross(fv)
    n = N / _norm(N)
    x = fu / _norm(fu)
    y = n.cross(x)
    E = sp.Matrix.vstack(x.T, y.T)
    simp = lambda A: A.applyfunc(sp.trigsimp)
    M = simp(E * sp.Matrix.hstack(fu, fv))
    K = simp(E * sp.Matrix.hstack(n.diff(u), n.diff(v)) * M.inv())
    T = simp(sp.Matrix([[y.dot(x.diff(u)), y.dot(x.diff(v))]]) * M.inv())
    return M, K, T


@pytest.fixture(scope="module")
def sympy_rolling_fields():
    """`[X1 X2]` of MATH.md section 3 derived symbolically, for the unit ball (chart
    f) on the plane and on a ball of radius 2 (chart f)."""
    u, v, r = sp.symbols("u v r", positive=True)
    u1, v1, u2, v2, psi = sp.symbols("u1 v1 u2 v2 psi", real=True)
    chart = sp.Matrix(
        [r * sp.cos(u) * sp.cos(v), -r * sp.cos(u) * sp.sin(v), r * sp.sin(u)]
    )
    sphere = _sympy_forms(chart, u, v)

    def at(forms, radius, uu, vv):
        return [A.subs({r: radius, u: uu, v: vv}) for A in forms]

    M1, K1, T1 = at(sphere, 1, u1, v1)
    R = sp.Matrix([[sp.cos(psi), -sp.sin(psi)], [-sp.sin(psi), -sp.cos(psi)]])
    J = sp.Matrix([[0, -1], [1, 0]])
    out = {}
    for name, (M2, K2, T2) in (
        ("plane", _sympy_forms(sp.Matrix([u, v, 0]), u, v)),
        ("ball2", sphere),
    ):
        M2, K2, T2 = at((M2, K2, T2), 2, u2, v2)
        AJ = (K1 + R * K2 * R).inv() * J
        X = sp.Matrix.vstack(M1.inv() * AJ, M2.inv() * R * AJ, T1 * AJ + T2 * R * AJ)
        out[name] = sp.lambdify((u1, v1, u2, v2, psi), X, "numpy")
    return out


@pytest.mark.parametrize("obj2", ["plane", "ball2"])
def test_rolling_fields_sympy(obj2, sympy_rolling_fields):
    surface = jr.Plane() if obj2 == "plane" else jr.Sphere(2.0)
    pair = jr.ContactPair(jr.Sphere(1.0), surface)
    rng = np.random.default_rng(2)
    ps = rng.uniform([-1.3, -3, -1.3, -3, -PI], [1.3, 3, 1.3, 3, PI], size=(20, 5))
    X = jax.jit(jax.vmap(pair.rolling_fields))(jnp.asarray(ps))
    for k, p in enumerate(ps):
        close(X[k], np.asarray(sympy_rolling_fields[obj2](*p), dtype=np.float64))
        if obj2 == "plane":
            # The paper's closed form for the unit ball on the plane.
            u, psi = p[0], p[4]
            c, s = math.cos(psi), math.sin(psi)
            close(X[k][:, 0], [0.0, 1 / math.cos(u), -s, -c, -math.tan(u)])
            close(X[k][:, 1], [-1.0, 0.0, -c, s, 0.0])


# ------------------------------------------------------------------ invariance


def _psi_between(F1, F2, R12):
    """Contact angle from frames: [x2 y2 n2] = R12 [x1 y1 n1] Q(psi)."""
    Qm = (R12 @ F1).T @ F2
    return jnp.arctan2(-Qm[0, 1], Qm[0, 0]), Qm


def test_reparametrization_invariance(trajectories):
    """The unit ball on the plane (A), and the same bodies through
    (u, v) -> (u, v + 0.5u) (B, non-orthogonal charts), driven by the same physical
    angular velocity and slip (fixed in the plane's frame): contact-point velocities
    in R^3 and the pose trajectory agree."""
    pA, pB, gA, Qm, B = trajectories["reparam-start"]
    close(Qm[2, 2], -1.0)  # opposite normals: the same contact
    close(jax.jit(lambda p: B.pose(p))(pB), gA)
    (poseA, dc1A, dc2A), _ = jax.tree.map(lambda x: x[0], trajectories["reparam-A"])
    (poseB, dc1B, dc2B), _ = jax.tree.map(lambda x: x[0], trajectories["reparam-B"])
    assert float(jnp.abs(poseA[-1] - poseA[0]).max()) > 0.2
    close(poseB, poseA, TRAJ_TOL)
    close(dc1B, dc1A, TRAJ_TOL)
    close(dc2B, dc2A, TRAJ_TOL)


# ------------------------------------------------------------------ batching


def test_jit_vmap_matches_loop():
    pair = jr.ContactPair(jr.Ellipsoid(1.0, 2.0, 0.5), jr.Plane())
    rng = np.random.default_rng(3)
    coords = jnp.asarray(rng.uniform(-1.0, 1.0, size=(4, 5)))
    charts = jnp.asarray([[0, 0], [1, 0], [1, 0], [0, 0]], jnp.int32)
    omega, v = jnp.array([0.3, -0.2, 0.5]), jnp.array([0.1, 0.25, 0.0])

    def everything(c, k):
        p = jr.Config(c, k)
        return {
            "rolling_fields": pair.rolling_fields(p),
            "velocity": pair.velocity(p, omega, v),
            "pose": pair.pose(p),
            "status": pair.status(p),
            "relative_curvature": pair.relative_curvature(p),
            "contact_frames": pair.contact_frames(p),
        }

    batched = jax.jit(jax.vmap(everything))(coords, charts)
    single = jax.jit(everything)
    for i in range(len(coords)):
        looped = single(coords[i], charts[i])
        for name in looped:
            for a, b in zip(
                jax.tree.leaves(batched[name]),
                jax.tree.leaves(looped[name]),
                strict=True,
            ):
                close(a[i], b)
    assert np.all(np.asarray(batched["status"]) == 0)

    disk = jr.ContactPair(jr.Disk(1.5), jr.Plane())
    w = jnp.array([0.0, -0.2, 0.5])

    def disk_everything(c):
        return (
            disk.rolling_fields(c),
            disk.velocity(c, w, v),
            disk.pose(c),
            disk.contact_frames(c),
        )

    dcoords = coords[:, :4]
    batched = jax.jit(jax.vmap(disk_everything))(dcoords)
    single = jax.jit(disk_everything)
    for i in range(len(dcoords)):
        for a, b in zip(
            jax.tree.leaves(batched), jax.tree.leaves(single(dcoords[i])), strict=True
        ):
            close(a[i], b)


def test_plain_array_means_charts_00():
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))
    p = jnp.array([0.2, -0.3, 0.1, 0.4, 0.6])
    for cfg in (pair.config(p), jr.Config.make(p[:2], p[2:4], p[4])):
        close(cfg.coords, p)
        assert cfg.charts.tolist() == [0, 0]
    cfg = jr.Config(p, (1, 0))
    close(cfg.u1, p[:2])
    close(cfg.u2, p[2:4])
    close(cfg.psi, p[4])
    assert int(cfg.chart1) == 1 and int(cfg.chart2) == 0


def test_config_with_jax_charts_closed_over_by_jit():
    # A Config whose charts are a concrete JAX array (as a program's output is: a
    # plan's `pf`, a trajectory's `final`) closed over by the user's `jit`: the
    # charts are checked on the host, not indexed by a staged operation (which
    # raised ConcretizationTypeError), and an out-of-range chart is still refused.
    pair = jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 1.3), jr.Sphere(2.0))
    p = jnp.array([0.2, -0.3, 0.1, 0.4, 0.6])
    q = jr.Config(p, (1, 0))
    q = eqx.tree_at(lambda c: c.charts, q, jnp.asarray([1, 0], jnp.int32))
    assert isinstance(q.charts, jax.Array)
    eager = pair.pose(q)
    close(jax.jit(lambda s: s * pair.pose(q))(1.0), eager)
    close(
        jax.jit(lambda s: s * pair.contact_frames(q)[1])(1.0), pair.contact_frames(q)[1]
    )
    bad = eqx.tree_at(lambda c: c.charts, q, jnp.asarray([0, 5], jnp.int32))
    with pytest.raises(ValueError, match="chart2 = 5"):
        jax.jit(lambda s: s * pair.pose(bad))(1.0)


# ------------------------------------------------------------------ config_from_pose


@pytest.fixture(scope="module")
def ball_on_ball():
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))
    from_pose = jax.jit(jax.vmap(lambda g: pair.config_from_pose(g)))
    pose = jax.jit(jax.vmap(lambda c: pair.pose(c, check=False)))
    return pair, from_pose, pose


def test_config_from_pose_round_trip(ball_on_ball):
    """pose(config_from_pose(g)) = g, with points moved to their best charts: those
    near chart 0's pole or seam come back in chart 1."""
    pair, from_pose, pose = ball_on_ball
    coords = jnp.array(
        [
            [0.2, -0.3, 0.1, 0.4, 0.6],
            [1.45, 0.3, 0.2, -0.5, 2.0],  # obj1 near chart 0's pole
            [0.1, 3.0, 1.5, 0.1, -1.0],  # obj1 near the seam, obj2 near the pole
            [0.3, 0.2, 0.0, PI / 2, 0.7],  # obj2 at chart 0's pole (chart 1 coords)
        ]
    )
    charts = jnp.array([[0, 0], [0, 0], [0, 0], [0, 1]], jnp.int32)
    poses = pose(jr.Config(coords, charts))
    cfg = from_pose(poses)
    assert cfg.charts.tolist() == [[0, 0], [1, 0], [1, 1], [0, 1]]
    back = pose(cfg)
    close(back, poses, 1e-10 if FLOAT64 else 1e-4)
    # A pose that lifts the ball off is no contact configuration.
    lifted = poses.at[:, 2, 3].add(0.5)
    with pytest.raises(ERRORS, match="does not put the bodies in contact"):
        jax.block_until_ready(from_pose(lifted))
    # The recovered points are well inside their charts.
    for i in range(len(coords)):
        assert (
            float(pair.obj1.edge_distance(cfg.coords[i, :2], int(cfg.charts[i, 0])))
            > 0.5
        )
        assert (
            float(pair.obj2.edge_distance(cfg.coords[i, 2:4], int(cfg.charts[i, 1])))
            > 0.5
        )


@pytest.mark.slow
def test_config_from_pose_given_charts(ball_on_ball):
    pair, _, pose = ball_on_ball
    coords = jnp.array([[0.2, -0.3, 0.1, 0.4, 0.6], [1.0, 0.3, -0.7, 2.0, -2.5]])
    charts = jnp.array([[0, 0], [1, 1]], jnp.int32)
    f = jax.jit(jax.vmap(lambda g, c: pair.config_from_pose(g, charts=c)))
    cfg = f(pose(jr.Config(coords, charts)), charts)
    assert cfg.charts.tolist() == charts.tolist()
    d = np.array(cfg.coords - coords)
    d[:, 4] = (d[:, 4] + PI) % (2 * PI) - PI
    close(d, np.zeros_like(d), 1e-10 if FLOAT64 else 1e-4)


def test_config_from_pose_disk():
    disk = jr.ContactPair(jr.Disk(1.5), jr.Plane())
    p = jnp.array([0.3, 0.2, -0.1, 0.7])
    cfg = disk.config_from_pose(disk.pose(p))
    d = np.array(cfg.coords - p)
    d[[0, 3]] = (d[[0, 3]] + PI) % (2 * PI) - PI
    close(d, np.zeros(4), 1e-10 if FLOAT64 else 1e-5)
    with pytest.raises(ERRORS, match="disk is not upright"):
        disk.config_from_pose(disk.pose(p).at[2, 3].add(0.1))


# ------------------------------------------------------------------ errors


def test_singular_relative_curvature():
    p = jnp.array([0.3, 0.2, 0.1, 0.4, 0.5])
    for pair in (
        jr.ContactPair(jr.Plane(), jr.Plane()),
        jr.ContactPair(jr.Sphere(1.0), unit_cup(1.0)),  # a ball in a cup of its radius
    ):
        assert int(pair.status(p)) == 4
        with pytest.raises(ERRORS, match=r"relative curvature K1 \+ K2~ is singular"):
            jax.block_until_ready(pair.velocity(p, jnp.ones(3)))
    # A cylinder on the plane is singular too; a ball in a larger cup is fine.
    assert int(jr.ContactPair(jr.Cylinder(1.0), jr.Plane()).status(p)) == 4
    assert int(jr.ContactPair(jr.Sphere(1.0), unit_cup(2.0)).status(p)) == 0


def test_configuration_errors():
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(2.0))
    checked = jax.jit(lambda p: (pair.rolling_fields(p), pair.pose(p)))
    unchecked = jax.jit(lambda p: (pair.status(p), pair.rolling_fields(p, check=False)))
    cases = (
        (
            jnp.array([PI / 2, 0.2, 0.1, 0.4, 0.5]),
            3,
            "chart is singular at the point",
        ),
        (jnp.array([0.3, 0.2, 0.1, 4.0, 0.5]), 2, "outside the domain of its chart"),
        (jnp.array([0.3, 0.2, 0.1, 0.4, jnp.nan]), 1, "contains NaN or inf"),
    )
    for p, code, message in cases:
        status, fields = unchecked(p)  # check=False returns instead of raising
        assert int(status) == code
        assert fields.shape == (5, 2)
        with pytest.raises(ERRORS, match=message):
            jax.block_until_ready(checked(p))
    # Eagerly too (one case: eager evaluation is slow).
    with pytest.raises(ERRORS, match="chart is singular at the point"):
        pair.rolling_fields(cases[0][0])
    with pytest.raises(ERRORS, match=r"normal slip v\[2\] must be 0"):
        pair.velocity(jnp.zeros(5), jnp.zeros(3), jnp.array([0.0, 0.0, 0.1]))
    disk = jr.ContactPair(jr.Disk(1.0), jr.Plane())
    with pytest.raises(ERRORS, match="disk stays upright"):
        disk.velocity(jnp.zeros(4), jnp.array([0.1, 0.0, 0.0]))


def test_structure_errors():
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    with pytest.raises(ValueError, match=r"has shape \(5,\), got \(4,\)"):
        pair.rolling_fields(jnp.zeros(4))
    with pytest.raises(ValueError, match=r"`omega` must have shape \(3,\)"):
        pair.velocity(jnp.zeros(5), jnp.zeros(2))
    with pytest.raises(ValueError, match=r"`v` must have shape \(3,\)"):
        pair.velocity(jnp.zeros(5), jnp.zeros(3), jnp.zeros(2))
    with pytest.raises(ValueError, match=r"`g` must have shape \(4, 4\)"):
        pair.config_from_pose(jnp.eye(3))
    with pytest.raises(ValueError, match=r"rolls on jr.Plane\(\) only"):
        jr.ContactPair(jr.Disk(1.0), jr.Sphere(1.0))
    with pytest.raises(TypeError, match="obj1 must be a jaxroll surface"):
        jr.ContactPair(object(), jr.Plane())
    with pytest.raises(TypeError, match="obj2 must be a jaxroll surface"):
        jr.ContactPair(jr.Sphere(1.0), "plane")
    with pytest.raises(ValueError, match="must be positive"):
        jr.Disk(0.0)


def test_pose_check_of_a_stationary_trajectory_is_finite():
    # A contact point that never moves (a constant curve) gives no speed to scale
    # slip and spin by: they are reported absolute (the stencil's rounding), not
    # 0 / 1e-300 (which was 1e285 in float64 and inf or NaN in float32).
    from types import SimpleNamespace

    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    p = jr.Config(jnp.array([0.3, -0.2, 0.1, 0.4, 0.7]), (0, 0))
    n = 9
    still = SimpleNamespace(
        ts=jnp.linspace(0.0, 1.0, n),
        states=jnp.tile(p.coords, (n, 1)),
        charts=jnp.zeros((n, 2), jnp.int32),
        poses=jnp.tile(pair.pose(p), (n, 1, 1)),
    )
    check = jr.pose_check(pair, still)
    assert float(jnp.max(check.speed)) <= float(check.speed_rounding)
    for value, absolute in ((check.max_slip, check.slip), (check.max_spin, check.spin)):
        assert np.isfinite(float(value)) and float(value) < 100 * TOL
        assert float(value) == float(jnp.max(absolute))
    # the same for a PoseCheck of either dtype built by hand, all zeros
    for dtype in (jnp.float32, jnp.float64 if FLOAT64 else jnp.float32):
        zero = jnp.zeros(4, dtype)
        assert float(jr.PoseCheck(zero, zero, zero).max_slip) == 0.0
    # a moving one is still relative to its largest speed
    slip, speed = jnp.array([1e-3, 2e-3]), jnp.array([0.5, 4.0])
    moving = jr.PoseCheck(slip, slip, speed)
    np.testing.assert_allclose(float(moving.max_slip), 2e-3 / 4.0, rtol=1e-6)
