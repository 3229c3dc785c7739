"""Small numerical helpers shared by several modules."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, ArrayLike


def cosine_adam(learning_rate, steps, alpha: float):
    """optax Adam whose learning rate decays as `optax.cosine_decay_schedule(
    learning_rate, steps, alpha)`, with `learning_rate` and `steps` arrays (traced,
    so that one program serves every schedule): optax's cosine over a unit horizon,
    at `count / steps` (optax checks `decay_steps > 0` in Python)."""
    unit = optax.cosine_decay_schedule(1.0, 1.0, alpha=alpha)
    return optax.adam(lambda count: learning_rate * unit(count / steps))


def check_real_scalar(who: str, name: str, value, strict: bool) -> None:
    """Trace-time check that an option is a finite real number, `> 0` (`strict`) or
    `>= 0`; a traced value is not checked. ValueError naming `who` and `name`."""
    if isinstance(value, jax.core.Tracer):
        return
    arr = np.asarray(value)
    ok = arr.shape == () and (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    )
    if ok:
        x = float(arr)
        ok = bool(np.isfinite(x) and (x > 0 if strict else x >= 0))
    if not ok:
        low = "> 0" if strict else ">= 0"
        raise ValueError(
            f"{who}: `{name}` must be a finite real number {low}, got {value!r}."
        )


def default_float():
    """The floating dtype JAX uses now (float64 when `jax_enable_x64` is on)."""
    return jnp.zeros(()).dtype


def static_int(x) -> int | None:
    """`x` as a Python int when it is an integer known at trace time (a Python or
    NumPy integer, not a bool, or a concrete 0-d integer array), else None."""
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return int(x)
    if (
        isinstance(x, (np.ndarray, jax.Array))
        and not isinstance(x, jax.core.Tracer)
        and x.shape == ()
        and jnp.issubdtype(x.dtype, jnp.integer)
    ):
        return int(x)
    return None


def as_float(x) -> Array:
    """`x` as a floating array in the current default precision (keeps float dtypes).
    Complex input is a `TypeError`: casting would silently drop the imaginary part."""
    x = jnp.asarray(x)
    if jnp.issubdtype(x.dtype, jnp.complexfloating):
        raise TypeError(
            f"Expected real numbers, got an array of dtype {x.dtype} (shape "
            f"{x.shape}). jaxroll works with real coordinates and parameters."
        )
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(default_float())
    return x


def safe_norm(x: Array, axis=-1) -> Array:
    """Euclidean norm whose gradient is finite (zero) at x = 0: the double-where trick."""
    sq = jnp.sum(x * x, axis=axis)
    is_zero = sq == 0
    safe_sq = jnp.where(is_zero, 1.0, sq)
    return jnp.where(is_zero, 0.0, jnp.sqrt(safe_sq))


def safe_divide(num: Array, den: Array) -> Array:
    """num / den with den = 0 replaced by 1 (callers check degeneracy separately)."""
    return num / jnp.where(den == 0, 1.0, den)


def inv2(a: Array) -> Array:
    """Inverse of a 2x2 matrix in closed form (faster than LU under nested autodiff)."""
    det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    adj = jnp.stack([jnp.stack([a[1, 1], -a[0, 1]]), jnp.stack([-a[1, 0], a[0, 0]])])
    return adj / jnp.where(det == 0, 1.0, det)


def mm(a: Array, b: Array) -> Array:
    """`a @ b` for small static shapes `(m, k) @ (k, n)`, unrolled into elementwise
    products and sums, which XLA fuses with their neighbours under `vmap` (a batched
    `dot` of 2x2 blocks is a kernel of its own)."""
    out = a[:, 0:1] * b[0:1, :]
    for k in range(1, a.shape[1]):
        out = out + a[:, k : k + 1] * b[k : k + 1, :]
    return out


def rotation_residual(R: Array, R_target: Array) -> Array:
    """Smooth residual (4,) of a rotation against a target: with `D = R R_target^T`,
    half its skew part (`sin(angle) * axis`) and `(tr D - 3) / 2` (`cos(angle) - 1`).
    Zero exactly when `R = R_target` (the skew part alone also vanishes at angle pi);
    its squared norm is `2 (1 - cos(angle))`."""
    D = R @ R_target.T
    return 0.5 * jnp.stack(
        [D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1], jnp.trace(D) - 3]
    )


def det2(a: Array) -> Array:
    return a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]


def eps(dtype) -> float:
    return float(jnp.finfo(dtype).eps)


def wrap_angle(a: ArrayLike) -> Array:
    """Angle modulo 2*pi into (-pi, pi]."""
    return a - 2 * jnp.pi * jnp.round(a / (2 * jnp.pi))


def rot_psi(psi: Array) -> Array:
    """R_psi = [[cos, -sin], [-sin, -cos]] (docs/math.md section 2; R_psi @ R_psi = I)."""
    c, s = jnp.cos(psi), jnp.sin(psi)
    return jnp.stack([jnp.stack([c, -s]), jnp.stack([-s, -c])])


def q_psi(psi: Array) -> Array:
    """Q(psi): [x2 y2 n2] = [x1 y1 n1] Q(psi) (docs/math.md section 2)."""
    c, s = jnp.cos(psi), jnp.sin(psi)
    z = jnp.zeros_like(c)
    o = jnp.ones_like(c)
    return jnp.stack(
        [jnp.stack([c, -s, z]), jnp.stack([-s, -c, z]), jnp.stack([z, z, -o])]
    )


J2 = ((0.0, -1.0), (1.0, 0.0))


def j2(dtype) -> Array:
    """J = [[0, -1], [1, 0]] (docs/math.md section 3)."""
    return jnp.asarray(J2, dtype=dtype)
