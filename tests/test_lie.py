"""Lie brackets, growth vectors and Algorithm 3.1 (MATH.md section 4).

Checked against: closed forms (linear fields, the disk's frame), a sympy derivation
of [X1, X2] for the ball on the plane, Lie-algebra identities, Witt's formula, the
paper's ranks (Examples 3.1-3.3), and for reachability an independent invariant of
two equal balls rolling (the mirror symmetry) plus targets made by integrating the
rolling fields with diffrax.

Each kind of pair compiles one batched program (`jr.controllability`,
`jr.rank_sweep` and `jr.reachability` share it), so the tests reuse them.
"""

import math

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp

import jaxroll as jr
from jaxroll._brackets import word_str

pytestmark = pytest.mark.skipif(
    not jax.config.jax_enable_x64, reason="tolerances need float64"
)


# ------------------------------------------------------------------ Hall basis


def _witt(m: int, k: int) -> int:
    def mobius(n):
        out, d = 1, 2
        while d * d <= n:
            if n % d == 0:
                n //= d
                if n % d == 0:
                    return 0
                out = -out
            d += 1
        return -out if n > 1 else out

    return sum(mobius(d) * m ** (k // d) for d in range(1, k + 1) if k % d == 0) // k


@pytest.mark.parametrize("m,depth", [(2, 6), (3, 4)])
def test_hall_basis_counts_are_witt(m, depth):
    words = jr.hall_basis(m, depth)

    def degree(w):
        return 1 if isinstance(w, int) else degree(w[0]) + degree(w[1])

    for k in range(1, depth + 1):
        assert sum(degree(w) == k for w in words) == _witt(m, k)
    assert len(set(words)) == len(words)


def test_hall_basis_matches_paper_order():
    names = [word_str(w) for w in jr.hall_basis(2, 3)]
    assert names == ["X1", "X2", "[X1, X2]", "[X1, [X1, X2]]", "[X2, [X1, X2]]"]


# ------------------------------------------------------ brackets of plain fields


def _random_field(key, n=4):
    k1, k2, k3, k4 = jax.random.split(key, 4)
    A = jax.random.normal(k1, (n, n))
    B = jax.random.normal(k2, (n, n)) / 2
    c = jax.random.normal(k3, (n,))
    d = jax.random.normal(k4, (n,))
    return lambda p: A @ jnp.tanh(B @ p + c) + d * jnp.sin(p) * p[0]


@pytest.fixture(scope="module")
def random_fields():
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    return [_random_field(k) for k in keys]


def test_bracket_of_linear_fields():
    rng = np.random.default_rng(1)
    A, B = rng.normal(size=(2, 4, 4))
    p = jnp.asarray(rng.normal(size=4))
    Z = jr.lie_bracket(lambda p: A @ p, lambda p: B @ p)
    np.testing.assert_allclose(Z(p), (B @ A - A @ B) @ p, rtol=0, atol=1e-12)


def test_antisymmetry_and_jacobi(random_fields):
    X, Y, Z = random_fields
    br = jr.lie_bracket
    P = jax.random.normal(jax.random.PRNGKey(3), (8, 4))

    @jax.jit
    @jax.vmap
    def identities(p):
        anti = br(X, Y)(p) + br(Y, X)(p)
        jacobi = br(X, br(Y, Z))(p) + br(Y, br(Z, X))(p) + br(Z, br(X, Y))(p)
        return anti, jacobi, br(X, br(Y, Z))(p)

    anti, jacobi, scale = identities(P)
    assert float(jnp.max(jnp.abs(scale))) > 1e-2  # the identity is not 0 = 0
    assert float(jnp.max(jnp.abs(anti))) < 1e-10
    assert float(jnp.max(jnp.abs(jacobi))) < 1e-10


def test_lie_frame_matches_composed_brackets(random_fields):
    X, Y, _ = random_fields
    gens = (X, Y)
    depth = 4
    words = jr.hall_basis(2, depth)

    def field(w):
        if isinstance(w, int):
            return gens[w]
        return jr.lie_bracket(field(w[0]), field(w[1]))

    p = jnp.asarray([0.3, -0.2, 0.5, 0.1])
    frame, scales = jax.jit(
        lambda p: jr.lie_frame(lambda p: jnp.stack([X(p), Y(p)], 1), p, depth)
    )(p)
    expected = jax.jit(lambda p: jnp.stack([field(w)(p) for w in words], axis=1))(p)
    assert frame.shape == (4, len(words)) and scales.shape == (len(words),)
    np.testing.assert_allclose(frame, expected, rtol=1e-10, atol=1e-10)
    assert bool(jnp.all(scales >= jnp.linalg.norm(frame, axis=0) - 1e-12))


# ----------------------------------------------- ball on the plane, symbolically


def _sympy_ball_plane():
    """X1, X2 and [X1, X2] of the unit ball on the plane, chart 0 (MATH.md section
    3 with M1 = diag(1, cos u1), K1 = I, T1 = (0, -tan u1), M2 = I, K2 = 0, T2 = 0)."""
    u1, v1, u2, v2, psi = sp.symbols("u1 v1 u2 v2 psi", real=True)
    p = sp.Matrix([u1, v1, u2, v2, psi])
    M1 = sp.diag(1, sp.cos(u1))
    K1, K2, M2 = sp.eye(2), sp.zeros(2), sp.eye(2)
    T1, T2 = sp.Matrix([[0, -sp.tan(u1)]]), sp.zeros(1, 2)
    R = sp.Matrix([[sp.cos(psi), -sp.sin(psi)], [-sp.sin(psi), -sp.cos(psi)]])
    J = sp.Matrix([[0, -1], [1, 0]])
    AJ = (K1 + R * K2 * R).inv() * J
    F = sp.Matrix.vstack(M1.inv() * AJ, M2.inv() * R * AJ, T1 * AJ + T2 * R * AJ)
    X1, X2 = F[:, 0], F[:, 1]
    X3 = X2.jacobian(p) * X1 - X1.jacobian(p) * X2
    f = sp.lambdify([u1, v1, u2, v2, psi], [X1, X2, X3], "numpy")
    return lambda q: [np.asarray(x, float).ravel() for x in f(*q)]


def test_ball_plane_bracket_against_sympy():
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    # check=False: the points are valid, and error checks under nested jvps are
    # slow to compile.
    X1 = lambda p: pair.rolling_fields(p, check=False)[:, 0]
    X2 = lambda p: pair.rolling_fields(p, check=False)[:, 1]
    X3 = jax.jit(jax.vmap(jr.lie_bracket(X1, X2)))
    sym = _sympy_ball_plane()
    rng = np.random.default_rng(2)
    P = rng.uniform([-1.4, -3, -2, -2, -3], [1.4, 3, 2, 2, 3], (16, 5))
    ours = np.asarray(X3(jnp.asarray(P)))
    for q, x3 in zip(P, ours, strict=True):
        x1s, x2s, x3s = sym(q)
        np.testing.assert_allclose(x3, x3s, rtol=1e-12, atol=1e-12)
    fields = np.asarray(jax.vmap(pair.rolling_fields)(jnp.asarray(P)))
    for q, f in zip(P, fields, strict=True):
        x1s, x2s, _ = sym(q)
        np.testing.assert_allclose(f, np.stack([x1s, x2s], 1), atol=1e-13)


# ------------------------------------------------------------ the paper's ranks


@pytest.fixture(scope="module")
def ball_plane_report():
    return jr.controllability(jr.ContactPair(jr.Sphere(1.0), jr.Plane()), seed=1)


def test_ball_on_plane_growth_235_in_both_charts(ball_plane_report):
    rep = ball_plane_report
    assert rep.verdict == "controllable"
    assert rep.generic_growth == (2, 3, 5)
    assert np.all(rep.ranks == np.array([2, 3, 5]))
    assert set(np.unique(rep.charts[:, 0])) == {0, 1}
    assert rep.ranks.shape[0] == 128 and rep.num_skipped == 0
    assert np.all(rep.smallest > 1e-3)
    assert "Chow" in str(rep) and "(2, 3, 5)" in str(rep)


@pytest.mark.parametrize("rho", [0.5, 2.0, 3.0])
def test_ball_on_ball_rank_5(rho):
    rep = jr.controllability(jr.ContactPair(jr.Sphere(1.0), jr.Sphere(rho)))
    assert rep.verdict == "controllable"
    assert np.all(rep.ranks[:, -1] == 5)
    assert set(map(tuple, np.unique(rep.charts, axis=0))) == {
        (0, 0),
        (0, 1),
        (1, 0),
        (1, 1),
    }


def test_equal_balls_rank_2_leaf():
    rep = jr.controllability(jr.ContactPair(jr.Sphere(1.0), jr.Sphere(1.0)))
    assert rep.verdict == "leaf"
    assert rep.leaf_dim == 2 and rep.generic_growth == (2, 2, 2)
    assert np.all(rep.ranks[:, -1] == 2)
    assert np.all(rep.smallest < 1e-12)
    assert "2-dimensional leaf" in str(rep)


def test_sweep_finds_the_drop_at_rho_1_only():
    grid = np.geomspace(0.2, 5.0, 24)  # 1 is not a grid point
    assert np.min(np.abs(grid - 1.0)) > 1e-3
    rep = jr.rank_sweep(
        lambda r: jr.ContactPair(jr.Sphere(1.0), jr.Sphere(r)), grid, num_samples=16
    )
    assert rep.rank == 5 and np.all(rep.generic_ranks == 5)
    assert rep.drop_params.shape == (1,)
    assert abs(rep.drop_params[0] - 1.0) < 1e-8
    assert rep.drop_ranks[0] == 2
    assert "dropping at 1" in str(rep)


def test_disk_growth_234_and_frame_closed_form():
    pair = jr.ContactPair(jr.Disk(0.7), jr.Plane())
    rep = jr.controllability(pair)
    assert rep.dim == 4 and rep.verdict == "controllable"
    assert np.all(rep.ranks == np.array([2, 3, 4]))
    p = jnp.asarray([0.3, -0.2, 0.4, 1.1])
    gv = jr.growth_vector(pair, p)
    assert gv.growth == (2, 3, 4)
    r, c, s = 0.7, math.cos(1.1), math.sin(1.1)
    # X1 = drive, X2 = steer, [X1,X2], [X1,[X1,X2]] = 0, [X2,[X1,X2]].
    expected = np.array(
        [
            [1, 0, 0, 0, 0],
            [r * c, 0, r * s, 0, r * c],
            [-r * s, 0, r * c, 0, -r * s],
            [0, 1, 0, 0, 0],
        ]
    )
    np.testing.assert_allclose(gv.frame, expected, atol=1e-14)
    assert "(2, 3, 4)" in str(gv)


def test_growth_vector_throws_on_invalid_configuration():
    pair = jr.ContactPair(jr.Disk(), jr.Plane())
    bad = jnp.asarray([0.3, jnp.nan, 0.4, 1.1])
    with pytest.raises(Exception, match="NaN"):
        jax.block_until_ready(jr.growth_vector(pair, bad).ranks)
    gv = jr.growth_vector(pair, bad, throw=False)
    assert gv.result == jr.RESULTS.nonfinite_input


@pytest.mark.parametrize("gap", [1e-4, -8e-4])
def test_growth_vector_near_a_pole_of_its_chart(gap):
    # A ball on the plane has growth (2, 3, 5) at every configuration (MATH.md): in
    # the sphere's chart 0 at 1e-4 from a pole it read (2, 2, 2), and (2, 3, 4) at
    # 8e-4, because chart coordinates are ill-conditioned there.
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    u = math.copysign(math.pi / 2 - abs(gap), gap)
    p = jr.Config(jnp.array([u, 0.2, 0.3, -0.4, 0.5]), (0, 0))
    gv = jr.growth_vector(pair, p)
    assert gv.growth == (2, 3, 5)
    assert tuple(np.asarray(gv.charts)) == (1, 0)  # the sphere's other chart
    # the frame's first columns span the rolling distribution of chart 0 pushed
    # forward by the chart transition (jacfwd of jr.rechart): the fields themselves
    # are those of the new chart's contact frame, a rotation (by the change of psi)
    # of the pushed-forward ones
    moved = jr.rechart(pair, p, (1, 0))
    jac = jax.jacfwd(lambda x: jr.rechart(pair, jr.Config(x, (0, 0)), (1, 0)).coords)(
        p.coords
    )
    pushed = np.asarray(jac @ pair.rolling_fields(p))
    rot, *_ = np.linalg.lstsq(pushed, np.asarray(gv.frame[:, :2]), rcond=None)
    np.testing.assert_allclose(pushed @ rot, gv.frame[:, :2], atol=1e-8)
    np.testing.assert_allclose(rot.T @ rot, np.eye(2), atol=1e-8)
    np.testing.assert_allclose(
        gv.frame[:, :2], pair.rolling_fields(moved), rtol=1e-12, atol=1e-12
    )
    # away from the edge the configuration's own charts are used
    inside = jr.growth_vector(pair, jnp.array([1.0, 0.2, 0.3, -0.4, 0.5]))
    assert tuple(np.asarray(inside.charts)) == (0, 0)


@pytest.mark.slow
def test_ellipsoid_on_plane_rank_5():
    rep = jr.controllability(
        jr.ContactPair(jr.Ellipsoid(1.0, 0.8, 0.6), jr.Plane()), num_samples=32
    )
    assert rep.generic_rank == 5 and rep.generic_growth == (2, 3, 5)
    assert rep.verdict in ("controllable", "generic")
    assert np.mean(rep.ranks[:, -1] == 5) > 0.95


# ------------------------------------------------------------------ reachability


def _mirror_invariant(pair, p):
    """Two equal balls roll as mirror images: `(I - 2 n n^T) R12` is constant, with
    `n` the unit vector between the centres (obj2's contact normal)."""
    g = pair.pose(p)
    n = g[:3, 3] / jnp.linalg.norm(g[:3, 3])
    return (jnp.eye(3) - 2 * jnp.outer(n, n)) @ g[:3, :3]


def _roll(pair, p0, t1):
    def rhs(t, y, args):
        w = jnp.stack([jnp.cos(2 * t), 0.5 + jnp.sin(3 * t)])
        return pair.rolling_fields(y, check=False) @ w

    sol = dfx.diffeqsolve(
        dfx.ODETerm(rhs),
        dfx.Tsit5(),
        0.0,
        t1,
        None,
        p0,
        stepsize_controller=dfx.PIDController(rtol=1e-11, atol=1e-11),
    )
    return sol.ys[-1]


@pytest.mark.slow
def test_reachability_on_and_off_the_leaf_of_two_equal_balls():
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(1.0))
    p0 = jnp.asarray([0.1, 0.2, -0.3, 0.1, 0.4])
    on = _roll(pair, p0, 0.8)
    off = on.at[0].add(1e-3)
    # Independent check of the leaf: the mirror invariant.
    inv0 = _mirror_invariant(pair, p0)
    assert float(jnp.max(jnp.abs(_mirror_invariant(pair, on) - inv0))) < 1e-10
    assert float(jnp.max(jnp.abs(_mirror_invariant(pair, off) - inv0))) > 1e-4
    rep_on = jr.reachability(pair, p0, on)
    assert rep_on.leaf_dim == 2 and bool(rep_on.reachable)
    assert float(rep_on.residual) < 1e-8
    assert rep_on.result == jr.RESULTS.successful
    assert [word_str(w) for w in rep_on.basis] == ["X1", "X2"]
    np.testing.assert_allclose(rep_on.closest, on, atol=1e-7)
    rep_off = jr.reachability(pair, p0, off)
    assert not bool(rep_off.reachable)
    assert 1e-4 < float(rep_off.residual) < 1e-2
    assert rep_off.result == jr.RESULTS.unreachable
    assert "not on" in str(rep_off)
    # `throw=True`: the on-leaf target passes, the off-leaf one raises
    assert bool(jr.reachability(pair, p0, on, throw=True).reachable)
    with pytest.raises(Exception, match="not on the leaf"):
        jr.reachability(pair, p0, off, throw=True)


def test_reachability_from_near_a_pole_of_the_start_chart():
    # From 1e-4 of a pole of the sphere's chart 0 a ball on the plane read rank 2,
    # "unreachable"; two equal balls' leaf search failed from there (0.07 too).
    near = jnp.asarray([math.pi / 2 - 1e-4, 0.2, 0.1, -0.2, 0.4])
    ball = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    rep = jr.reachability(ball, near, jnp.asarray([0.5, -0.3, 0.2, 0.4, 1.0]))
    assert bool(rep.reachable) and rep.leaf_dim == 5
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Sphere(1.0))
    square = jr.curves.Polyline(jnp.array([[0.1, -0.2], [0.3, -0.1], [0.2, 0.2]]))
    traj = jr.lift(pair, near, square, on="obj2")
    on = jr.Config(traj.final_state, traj.final_charts)
    off = jr.Config(traj.final_state.at[4].add(1e-3), traj.final_charts)
    # the independent check of the leaf: the mirror invariant
    inv0 = _mirror_invariant(pair, jr.Config(near, (0, 0)))
    assert float(jnp.max(jnp.abs(_mirror_invariant(pair, on) - inv0))) < 1e-8
    assert float(jnp.max(jnp.abs(_mirror_invariant(pair, off) - inv0))) > 1e-4
    rep_on = jr.reachability(pair, near, on)
    assert rep_on.leaf_dim == 2 and bool(rep_on.reachable)
    assert tuple(np.asarray(rep_on.charts)) == (1, 0)
    closest = jr.Config(jnp.asarray(rep_on.closest), tuple(np.asarray(rep_on.charts)))
    np.testing.assert_allclose(pair.pose(closest), pair.pose(on), atol=1e-7)
    assert not bool(jr.reachability(pair, near, off).reachable)


def test_reachability_full_rank_is_chow(ball_plane_report):
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    rep = jr.reachability(pair, jnp.zeros(5), jnp.asarray([0.5, 1.0, 3.0, -2, 1.0]))
    assert bool(rep.reachable) and rep.leaf_dim == 5
    assert float(rep.residual) == 0.0 and "Chow" in str(rep)
