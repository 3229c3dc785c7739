"""`jr.singular_values`: one-sided Jacobi for small matrices, LAPACK beyond.

Checked against: NumPy's LAPACK SVD, matrices built from known singular values,
mpmath's SVD at 50 digits (relative accuracy of the small values of a graded matrix),
the closed-form derivative `d sigma_i = u_i^T dA v_i`, and finite differences.
"""

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
from conftest import TYPECHECK
from jaxtyping import TypeCheckError

import jaxroll as jr

pytestmark = pytest.mark.skipif(
    not jax.config.jax_enable_x64, reason="tolerances need float64"
)

SHAPES = [(1, 1), (3, 1), (1, 4), (5, 2), (5, 3), (5, 5), (2, 5), (8, 8), (64, 3)]


@pytest.fixture(scope="module")
def batched():
    return jax.jit(jax.vmap(jr.singular_values))


@pytest.mark.parametrize("shape", SHAPES)
def test_matches_lapack(shape, batched):
    rng = np.random.default_rng(sum(shape))
    A = rng.normal(size=(16, *shape)) * rng.uniform(0.1, 10, (16, 1, 1))
    ref = np.linalg.svd(A, compute_uv=False)
    got = np.asarray(batched(jnp.asarray(A)))
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-14 * ref[:, :1].max())
    # Descending, every matrix.
    assert np.all(np.diff(got, axis=-1) <= 0)


def test_known_singular_values(batched):
    """`U diag(s) V^T` with random orthogonal `U`, `V`: the values come back to
    round-off of the largest, a zero one and a repeated one included."""
    rng = np.random.default_rng(0)
    s = np.array([3.0, 3.0, 1.0, 1e-7, 0.0])
    mats = []
    for _ in range(8):
        U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        V, _ = np.linalg.qr(rng.normal(size=(5, 5)))
        mats.append(U[:, :5] @ np.diag(s) @ V.T)
    got = np.asarray(batched(jnp.asarray(np.stack(mats))))
    np.testing.assert_allclose(
        got, np.broadcast_to(s, got.shape), rtol=0, atol=3e-15 * 3
    )


def test_graded_matrix_to_relative_accuracy():
    """Columns scaled by 1, 1e-6, 1e-12: one-sided Jacobi gets even the smallest
    value to a few ulps of itself (against mpmath at 50 digits), which an
    accuracy relative to the largest value (1e-16 here) would not show."""
    rng = np.random.default_rng(3)
    B = rng.normal(size=(5, 3))
    A = B * np.array([1.0, 1e-6, 1e-12])
    with mpmath.workdps(50):
        ref = np.array(
            sorted(
                (
                    float(x)
                    for x in mpmath.svd_r(mpmath.matrix(A.tolist()), compute_uv=False)
                ),
                reverse=True,
            )
        )
    got = np.asarray(jr.singular_values(jnp.asarray(A)))
    np.testing.assert_allclose(got, ref, rtol=1e-13)


def test_zero_and_nonfinite_stay_in_their_element(batched):
    rng = np.random.default_rng(1)
    A = rng.normal(size=(4, 5, 5))
    A[1] = 0.0
    A[2, 3, 1] = np.nan
    A[3, 0, 0] = np.inf
    got = np.asarray(batched(jnp.asarray(A)))
    np.testing.assert_allclose(
        got[0], np.linalg.svd(A[0], compute_uv=False), rtol=1e-13
    )
    assert np.all(got[1] == 0.0)
    assert np.all(np.isnan(got[2])) and np.all(np.isnan(got[3]))


def test_derivative_is_u_dA_v():
    """`d sigma_i = u_i^T dA v_i` (distinct singular values), in forward and reverse
    mode, under vmap too."""
    rng = np.random.default_rng(2)
    A = rng.normal(size=(3, 5, 4))
    dA = rng.normal(size=A.shape)
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    expected = np.einsum("bki,bkl,bil->bi", U, dA, Vt)
    _, tangent = jax.jvp(
        jax.vmap(jr.singular_values), (jnp.asarray(A),), (jnp.asarray(dA),)
    )
    np.testing.assert_allclose(tangent, expected, rtol=1e-11, atol=1e-12)
    weights = jnp.arange(1.0, 5.0)
    grad = jax.grad(lambda a: jnp.sum(jax.vmap(jr.singular_values)(a) * weights[None]))(
        jnp.asarray(A)
    )
    expected_grad = np.einsum("bki,i,bil->bkl", U, np.asarray(weights), Vt)
    np.testing.assert_allclose(grad, expected_grad, rtol=1e-11, atol=1e-12)
    # And a central difference of the values themselves.
    h = 1e-6
    fd = (
        np.asarray(jax.vmap(jr.singular_values)(jnp.asarray(A + h * dA)))
        - np.asarray(jax.vmap(jr.singular_values)(jnp.asarray(A - h * dA)))
    ) / (2 * h)
    np.testing.assert_allclose(fd, expected, rtol=1e-7, atol=1e-8)


def test_not_a_matrix_is_refused():
    if TYPECHECK:  # the hook checks the annotation `(n, k)` before the function does
        with pytest.raises(TypeCheckError):
            jr.singular_values(jnp.ones(5))
    else:
        with pytest.raises(ValueError, match="must be a matrix"):
            jr.singular_values(jnp.ones(5))
    assert jr.singular_values(jnp.ones((3, 0))).shape == (0,)


def test_a_second_call_is_not_traced_again(monkeypatch):
    # The public function is compiled: a second call with the same shape runs the
    # program, it does not trace (and compile) the Jacobi loop again.
    from jaxroll import _svd

    traces = []
    real = _svd._jacobi_singular_values
    monkeypatch.setattr(
        _svd, "_jacobi_singular_values", lambda a: traces.append(1) or real(a)
    )
    rng = np.random.default_rng(4)
    a, b = (jnp.asarray(rng.normal(size=(7, 3))) for _ in range(2))
    first, second = jr.singular_values(a), jr.singular_values(b)
    assert len(traces) == 1
    np.testing.assert_allclose(second, np.linalg.svd(np.asarray(b), compute_uv=False))
    np.testing.assert_allclose(first, np.linalg.svd(np.asarray(a), compute_uv=False))
