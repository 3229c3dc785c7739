"""Contact pairs, configurations, Montana's kinematic equations and relative poses.

obj1 rolls on obj2. A configuration is `p = (u1, u2, psi)` plus the chart of each
contact point (docs/math.md section 2); the rolling fields are the paper's eq. (10)/(11)
(docs/math.md section 3).
"""

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Float, Int

from ._custom_types import ArrayLikeOrSequence, ConfigCoords, Pose, State
from ._forms import Forms, Geometry
from ._geometry import geometry_status, parameters_finite
from ._misc import as_float, det2, eps, inv2, j2, mm, q_psi, rot_psi, safe_norm
from ._results import RESULTS, raise_if_failed, status_result
from ._stored import stored_program
from ._surface import AbstractSurface, Plane, _is_concrete, _positive_param


class Config(eqx.Module):
    """A contact configuration: `coords = (u1, v1, u2, v2, psi)` (5,) for two surfaces,
    `(u1, u2, v2, psi)` (4,) for the disk, and `charts = (chart1, chart2)` (2,) int32.

    A plain length-5 array is accepted wherever a `Config` is, meaning charts (0, 0).
    """

    coords: State
    charts: Int[Array, "2"]

    def __init__(
        self, coords: ArrayLikeOrSequence, charts: ArrayLikeOrSequence = (0, 0)
    ):
        self.coords = as_float(coords)
        # Charts known at trace time stay NumPy arrays, so that `chart1`/`chart2` are
        # Python ints and the geometry dispatches statically (no `lax.switch` over
        # the atlas inside the nested jvps of Lie brackets and lifts). Traced
        # charts (a Config passed into `jit`, or made from traced indices) stay
        # traced and dispatch with `lax.switch`.
        if isinstance(charts, jax.core.Tracer):
            dtype = charts.dtype
        else:
            charts = np.asarray(charts)
            dtype = charts.dtype
        if not jnp.issubdtype(dtype, jnp.integer):
            raise TypeError(
                f"Config: `charts` must be integer chart indices, got dtype {dtype}."
            )
        if isinstance(charts, jax.core.Tracer):
            self.charts = charts.astype(jnp.int32)
        else:
            self.charts = charts.astype(np.int32)

    @classmethod
    def make(cls, u1, u2, psi, charts=(0, 0)) -> "Config":
        """`Config` from its parts: `u1` (2,) (or a scalar for the disk), `u2` (2,),
        `psi` scalar."""
        u1 = jnp.atleast_1d(as_float(u1))
        u2, psi = as_float(u2), as_float(psi)
        dtype = jnp.result_type(u1, u2, psi)
        return cls(
            jnp.concatenate(
                [u1.astype(dtype), u2.astype(dtype), psi[None].astype(dtype)]
            ),
            charts,
        )

    @property
    def u1(self) -> Array:
        return self.coords[..., :-3]

    @property
    def u2(self) -> Array:
        return self.coords[..., -3:-1]

    @property
    def psi(self) -> Array:
        return self.coords[..., -1]

    @property
    def chart1(self) -> int | Int[ArrayLike, "*batch"]:
        """obj1's chart index: a Python int when known at trace time."""
        return _static_index(self.charts[..., 0])

    @property
    def chart2(self) -> int | Int[ArrayLike, "*batch"]:
        """obj2's chart index: a Python int when known at trace time."""
        return _static_index(self.charts[..., 1])


def _static_index(c):
    if isinstance(c, np.ndarray) and c.shape == ():
        return int(c)
    return c


def as_config(p: Any, dim: int = 5) -> Config:
    """Accept a `Config` or a plain array of length `dim` (charts (0, 0))."""
    if isinstance(p, Config):
        cfg = p
    else:
        cfg = Config(p)
    if cfg.coords.shape != (dim,):
        raise ValueError(
            f"A contact configuration of this pair has shape ({dim},), got "
            f"{cfg.coords.shape}. Use jax.vmap for batches."
        )
    if cfg.charts.shape != (2,):
        raise ValueError(f"Config.charts must have shape (2,), got {cfg.charts.shape}.")
    return cfg


class Disk(eqx.Module):
    """The paper's disk (Example 2.5): a circle of radius `radius` rolling upright on
    the plane. In its body frame the circle is `c(u) = r (sin u, 0, -cos u)` (axle
    along body y). Its configuration is `(u1, u2, v2, psi)`: angle of the contact
    point on the rim, contact point on the plane, heading angle."""

    radius: Array

    def __init__(self, radius: ArrayLike = 1.0):
        self.radius = _positive_param("radius", radius, "Disk")

    def rim(self, u: Array) -> tuple[Array, Array, Array]:
        """Point, unit tangent and outward unit normal of the rim at angle `u`."""
        r = self.radius.astype(u.dtype)
        s, c = jnp.sin(u), jnp.cos(u)
        z = jnp.zeros_like(u)
        point = r * jnp.stack([s, z, -c])
        tangent = jnp.stack([c, z, s])
        normal = jnp.stack([s, z, -c])
        return point, tangent, normal


def relative_curvature_tolerance(dtype) -> float:
    return 1e3 * eps(dtype)


class ContactPair(eqx.Module):
    """Two bodies in contact: `obj1` rolls on `obj2`.

    `obj1` is a surface (or `jr.Disk`), `obj2` a surface (a plane for the disk).
    Methods take a configuration `p` (`jr.Config` or a plain array, charts (0, 0)).
    """

    obj1: Any
    obj2: AbstractSurface

    def __init__(self, obj1, obj2):
        if isinstance(obj1, Disk):
            if not isinstance(obj2, Plane):
                raise ValueError("ContactPair: jr.Disk rolls on jr.Plane() only.")
        elif not isinstance(obj1, AbstractSurface):
            raise TypeError(
                "ContactPair: obj1 must be a jaxroll surface, got "
                f"{type(obj1).__name__}."
            )
        if not isinstance(obj2, AbstractSurface):
            raise TypeError(
                "ContactPair: obj2 must be a jaxroll surface, got "
                f"{type(obj2).__name__}."
            )
        self.obj1 = obj1
        self.obj2 = obj2

    @property
    def is_disk(self) -> bool:
        return isinstance(self.obj1, Disk)

    @property
    def dim(self) -> int:
        """Dimension of the configuration space (5; 4 for the disk)."""
        return 4 if self.is_disk else 5

    def config(self, p) -> Config:
        p = as_config(p, self.dim)
        if _is_concrete(p.charts) and not self.is_disk:
            # NumPy's indexing: a concrete JAX array closed over by a `jit` (a
            # plan's `pf`) would be indexed by a staged operation, a tracer.
            charts = np.asarray(p.charts)
            for i, obj in enumerate((self.obj1, self.obj2)):
                c = int(charts[i])
                if not 0 <= c < obj.num_charts:
                    raise ValueError(
                        f"Config: chart{i + 1} = {c}, but obj{i + 1} "
                        f"({type(obj).__name__}) has charts 0..{obj.num_charts - 1}."
                    )
        return p

    # ------------------------------------------------------------------ geometry

    def geometries(self, p) -> tuple[Geometry, Geometry]:
        """Local geometry of both bodies at the contact (no checks)."""
        p = self.config(p)
        if self.is_disk:
            raise ValueError("geometries: not defined for jr.Disk (a curve body).")
        g1 = self.obj1.local_geometry(p.u1, p.chart1)
        g2 = self.obj2.local_geometry(p.u2, p.chart2)
        return g1, g2

    def forms(self, p) -> tuple[Forms, Forms]:
        """The metric, curvature and torsion forms of both bodies at the contact (no
        checks): what Montana's equations read (`surface.forms`)."""
        p = self.config(p)
        if self.is_disk:
            raise ValueError("forms: not defined for jr.Disk (a curve body).")
        return self.obj1.forms(p.u1, p.chart1), self.obj2.forms(p.u2, p.chart2)

    def status(self, p) -> Array:
        """Integer status of a configuration: 0 ok, 1 non-finite, 2 outside a chart,
        3 singular chart, 4 singular relative curvature: `jr.RESULTS.nonfinite_input`,
        `outside_domain`, `chart_singular`, `relative_curvature_singular`, whose
        messages the checked methods raise with."""
        return self._run(ContactPair._status, (self.config(p),), False, ())

    def _status(self, p: Config, check: bool = False):
        return self._status_code(p), ()

    def _status_code(self, p: Config) -> Array:
        if self.is_disk:
            fin = jnp.all(jnp.isfinite(p.coords)) & parameters_finite(self)
            return jnp.where(fin, 0, 1).astype(jnp.int32)
        g1, g2 = self.geometries(p)
        s1 = geometry_status(self.obj1, p.u1, p.chart1, g1)
        s2 = geometry_status(self.obj2, p.u2, p.chart2, g2)
        fin = jnp.isfinite(p.psi) & parameters_finite(self)
        s = jnp.where(s1 != 0, s1, s2)
        s = jnp.where(fin, s, 1)
        k2t = _tilde(g2.curvature, p.psi)
        bad = _relative_curvature_bad(g1.curvature + k2t, g1.curvature, k2t)
        return jnp.where((s == 0) & bad, 4, s).astype(jnp.int32)

    def _result(self, p: Config, check: bool):
        """`(result,)` of the configuration's status, for `_run` (none unchecked)."""
        return (status_result(self._status_code(p)),) if check else ()

    def _run(self, impl, args, check: bool, prefixes):
        """Run the unchecked `impl(self, *args, check=check) -> (out, results)` as
        one compiled program (`_method_program`; inlined when called inside a
        trace), then raise the first failed result with its prefix (`check`)."""
        leaves = jax.tree_util.tree_leaves((self, args))
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            out, results = impl(self, *args, check=check)
        else:
            out, results = _method_program(impl, self, args, check)
        if check:
            for res, prefix in zip(results, prefixes, strict=True):
                out = raise_if_failed(out, res, prefix)
        return out

    def relative_curvature(self, p, *, check: bool = True) -> Array:
        """`K1 + K2~`, `K2~ = R_psi K2 R_psi` (docs/math.md section 2). Shape (2, 2).
        `check`: raise for an invalid configuration (as `rolling_fields`; a singular
        relative curvature is returned, not raised)."""
        args = (self.config(p),)
        return self._run(ContactPair._relative_curvature, args, check, _PREFIX)

    def _relative_curvature(self, p: Config, check: bool):
        g1, g2 = self.forms(p)
        out = g1.curvature + _tilde(g2.curvature, p.psi)
        if not check:
            return out, ()
        status = self._status_code(p)
        ok = (status == 0) | (status == 4)
        return out, (RESULTS.where(ok, RESULTS.successful, status_result(status)),)

    # ------------------------------------------------------------ rolling fields

    def rolling_fields(
        self, p: Config | ConfigCoords, *, check: bool = True
    ) -> Float[Array, "dim 2"]:
        """The rolling vector fields `[X1 X2]` (the paper's eq. (10)-(11); docs/math.md
        section 3): `p' = X1(p) w_x + X2(p) w_y` for rolling with angular velocity
        `(w_x, w_y, 0)` in obj1's contact frame and no slip.

        Shape (5, 2) (rows `u1, v1, u2, v2, psi`); for the disk (4, 2), columns
        "driving" (unit rate of the rim angle) and "steering" (unit spin about the
        plane normal).
        """
        args = (self.config(p),)
        return self._run(ContactPair._rolling_fields, args, check, _PREFIX)

    def _rolling_fields(self, p: Config, check: bool):
        if self.is_disk:
            return _disk_fields(self.obj1, p), self._result(p, check)
        g1, g2 = self.forms(p)
        R = rot_psi(p.psi)
        # 2x2 products unrolled (`mm`), not `@`. With `@` the public-API bracket frame
        # of bench/bench_lie.py traced 7017 equations instead of 9179 and compiled
        # faster, but `jr.lie_frame` (vmapped jvps, as in the growth programs) ran
        # 1.5x slower: batched 2x2 `dot`s (2 interleaved rounds, 2026-12-24).
        A = inv2(g1.curvature + mm(mm(R, g2.curvature), R))
        AJ = jnp.stack([A[:, 1], -A[:, 0]], axis=1)  # A @ J, J = [[0, -1], [1, 0]]
        RAJ = mm(R, AJ)
        top = mm(inv2(g1.metric), AJ)
        mid = mm(inv2(g2.metric), RAJ)
        last = mm(g1.torsion[None], AJ)[0] + mm(g2.torsion[None], RAJ)[0]
        out = jnp.concatenate([top, mid, last[None]], axis=0)
        return out, self._result(p, check)

    def velocity(
        self,
        p: Config | ConfigCoords,
        omega: Float[ArrayLike, "3"],
        v: Float[ArrayLike, "3"] | None = None,
        *,
        check: bool = True,
    ) -> Float[Array, " dim"]:
        """`p'` from Montana's kinematic equations of contact (the paper's Theorem 2.1;
        docs/math.md section 3), sliding and spinning included.

        `omega`, `v` (3,): angular velocity of obj1 relative to obj2 and the slip
        velocity of obj1's contact point, both in obj1's contact frame `x1, y1, n1`.
        `v[2]` must be 0 (the bodies stay in contact). Returns shape (5,) ((4,) for
        the disk, which ignores nothing: `omega[0]` must be 0 as it stays upright).
        """
        p = self.config(p)
        omega = as_float(omega)
        if omega.shape != (3,):
            raise ValueError(
                f"velocity: `omega` must have shape (3,), got {omega.shape}."
            )
        v = jnp.zeros_like(omega) if v is None else as_float(v)
        if v.shape != (3,):
            raise ValueError(f"velocity: `v` must have shape (3,), got {v.shape}.")
        prefixes = _VELOCITY_PREFIXES + _PREFIX
        return self._run(ContactPair._velocity, (p, omega, v), check, prefixes)

    def _velocity(self, p: Config, omega: Array, v: Array, check: bool):
        dtype = jnp.result_type(p.coords, omega, v)
        omega, v = omega.astype(dtype), v.astype(dtype)
        results = ()
        if check:
            finite = jnp.all(jnp.isfinite(omega)) & jnp.all(jnp.isfinite(v))
            tipping = (jnp.abs(omega[0]) > 0) if self.is_disk else False
            results = (
                RESULTS.where(finite, RESULTS.successful, RESULTS.nonfinite_input),
                RESULTS.where(
                    finite & (jnp.abs(v[2]) > 0),
                    RESULTS.breaks_contact,
                    RESULTS.successful,
                ),
                RESULTS.where(
                    finite & tipping, RESULTS.breaks_contact, RESULTS.successful
                ),
            ) + self._result(p, check)
        if self.is_disk:
            r = self.obj1.radius.astype(dtype)
            R = rot_psi(p.psi)
            du1 = -omega[1]
            du2 = R @ jnp.stack([-r * omega[1] + v[0], v[1]])
            out = jnp.concatenate([du1[None], du2, omega[2][None]])
            return out, results
        g1, g2 = self.forms(p)
        R = rot_psi(p.psi)
        K2t = R @ g2.curvature @ R
        A = inv2(g1.curvature + K2t)
        w = j2(dtype) @ omega[:2]
        du1 = inv2(g1.metric) @ A @ (w - K2t @ v[:2])
        du2 = inv2(g2.metric) @ R @ A @ (w + g1.curvature @ v[:2])
        dpsi = omega[2] + g1.torsion @ g1.metric @ du1 + g2.torsion @ g2.metric @ du2
        out = jnp.concatenate([du1, du2, dpsi[None]])
        return out, results

    # --------------------------------------------------------------------- poses

    def contact_frames(self, p) -> tuple[Array, Array, Array, Array]:
        """`(F1, c1, F2, c2)`: contact frames (3, 3) and points (3,) in each body.

        Only first derivatives of the charts enter (the same frames as
        `jr.geometry`), so differentiating the pose costs one order less than
        differentiating the forms."""
        return self._run(ContactPair._contact_frames, (self.config(p),), False, ())

    def _contact_frames(self, p: Config, check: bool = False):
        return self._frames(p), ()

    def _frames(self, p: Config):
        f2 = self.obj2.frame(p.u2, p.chart2)
        if self.is_disk:
            c1, t, n = self.obj1.rim(p.u1[0])
            F1 = jnp.stack([t, jnp.cross(n, t), n], axis=1)
            return F1, c1, f2.frame, f2.point
        f1 = self.obj1.frame(p.u1, p.chart1)
        return f1.frame, f1.point, f2.frame, f2.point

    def pose(self, p: Config | ConfigCoords, *, check: bool = True) -> Pose:
        """Relative pose of obj1 in obj2's frame (docs/math.md section 2), a (4, 4)
        homogeneous matrix mapping obj1 body coordinates to obj2 coordinates:
        `R12 = F2 Q(psi)^T F1^T`, `o12 = c2 - R12 c1`."""
        check = check and not self.is_disk
        return self._run(ContactPair._pose, (self.config(p),), check, _PREFIX)

    def _pose(self, p: Config, check: bool):
        F1, c1, F2, c2 = self._frames(p)
        R12 = F2 @ q_psi(p.psi).T @ F1.T
        o12 = c2 - R12 @ c1
        top = jnp.concatenate([R12, o12[:, None]], axis=1)
        bottom = jnp.zeros((1, 4), R12.dtype).at[0, 3].set(1.0)
        out = jnp.concatenate([top, bottom], axis=0)
        return out, self._result(p, check)

    def config_from_pose(
        self, g: ArrayLike, charts: ArrayLike | None = None, *, tol: float | None = None
    ) -> Config:
        """Inverse of `pose`: the contact configuration of a relative pose `g` (4, 4)
        in which the bodies touch. Contact points are found by a grid start over each
        of obj1's charts and Levenberg-Marquardt (optimistix) on
        `g f1(q1) = f2(q2)`, `R12 n1 = -n2`; then each point is moved to its best chart
        (or to `charts` (2,) if given; it may be traced). Raises if `g` is not a pose
        in contact (residual above `tol`)."""
        g = as_float(g)
        if g.shape != (4, 4):
            raise ValueError(
                f"config_from_pose: `g` must have shape (4, 4), got {g.shape}."
            )
        if _is_concrete(g) and not np.all(np.isfinite(np.asarray(g))):
            raise ValueError("config_from_pose: the pose `g` contains NaN or inf.")
        if charts is not None:
            charts = jnp.asarray(charts, jnp.int32)
            if charts.shape != (2,):
                raise ValueError(
                    f"config_from_pose: `charts` must have shape (2,), got {charts.shape}."
                )
        if tol is None:
            tol = 1e-8 if g.dtype == jnp.float64 else 1e-3
        if not isinstance(tol, jax.core.Tracer):
            tol = np.asarray(tol, g.dtype)  # an array: a new value does not retrace
        prefix = ("config_from_pose: ",)
        return self._run(ContactPair._config_from_pose, (g, charts, tol), True, prefix)

    def _config_from_pose(self, g: Array, charts, tol, check: bool = True):
        if self.is_disk:
            return _disk_config_from_pose(self, g, charts)
        dtype = g.dtype
        R12, o12 = g[:3, :3], g[:3, 3]
        obj1, obj2 = self.obj1, self.obj2

        def solve(i1):
            # obj1's chart i1 is traced, so that one solver serves every chart (a
            # Levenberg-Marquardt solve is the costly part to compile).
            lo, hi = obj1._domain_arrays(i1, dtype)
            lo, hi = jnp.maximum(lo, -10.0), jnp.minimum(hi, 10.0)
            t = jnp.linspace(0.0, 1.0, 18, dtype=dtype)[1:-1]
            us = lo[0] + t * (hi[0] - lo[0])
            vs = lo[1] + t * (hi[1] - lo[1])
            grid = jnp.stack(jnp.meshgrid(us, vs, indexing="ij"), -1).reshape(-1, 2)

            # obj1 points in obj2's frame; start from the closest grid pair.
            def score(q1):
                x = R12 @ obj1.embed(q1, i1) + o12
                q2 = obj2.inverse(x, 0)
                return jnp.sum((obj2.embed(q2, 0) - x) ** 2), q2

            scores, q2s = jax.vmap(score)(grid)
            k = jnp.argmin(scores)
            y0 = jnp.concatenate([grid[k], q2s[k]])

            def residual(y, args):
                f1, f2 = obj1.frame(y[:2], i1), obj2.frame(y[2:], 0)
                return jnp.concatenate(
                    [
                        R12 @ f1.point + o12 - f2.point,
                        R12 @ f1.frame[:, 2] + f2.frame[:, 2],
                    ]
                )

            sol = optx.least_squares(
                residual,
                optx.LevenbergMarquardt(rtol=1e-13, atol=1e-13),
                y0,
                max_steps=200,
                throw=False,
            )
            res = safe_norm(residual(sol.value, None))
            return sol.value, jnp.where(jnp.isfinite(res), res, jnp.inf)

        if obj1.num_charts == 1:
            y, res = solve(0)
            best = (y, res, jnp.asarray(0, jnp.int32))
        else:
            ys, ress = jax.vmap(solve)(jnp.arange(obj1.num_charts, dtype=jnp.int32))
            k = jnp.argmin(ress).astype(jnp.int32)
            best = (ys[k], ress[k], k)
        y, res, c1 = best
        q1, q2 = y[:2], y[2:]
        c2 = jnp.asarray(0, jnp.int32)
        if charts is None:
            c1n, q1 = obj1.best_chart(q1, c1)
            c2n, q2 = obj2.best_chart(q2, c2)
        else:
            c1n, c2n = charts[0], charts[1]
            q1 = obj1.transition(q1, c1, c1n)
            q2 = obj2.transition(q2, c2, c2n)
        F1 = obj1.frame(q1, c1n).frame
        F2 = obj2.frame(q2, c2n).frame
        # [x2 y2 n2] = R12 [x1 y1 n1] Q(psi) in obj2's frame.
        Qm = (R12 @ F1).T @ F2
        psi = jnp.arctan2(-Qm[0, 1], Qm[0, 0])
        result = RESULTS.where(res <= tol, RESULTS.successful, RESULTS.not_in_contact)
        coords = jnp.concatenate([q1, q2, psi[None]])
        return Config(coords, jnp.stack([c1n, c2n])), (result,)


_PREFIX = ("ContactPair: ",)
_VELOCITY_PREFIXES = (
    "velocity: `omega` and `v` must be finite, got NaN or inf. ",
    "velocity: ",
    "velocity: the disk stays upright, so omega[0] (tipping) must be 0. ",
)


@stored_program(store=False)
@eqx.filter_jit
def _method_program(impl, pair, args, check):
    """A `ContactPair` method (`impl`, static) as one compiled program, shared by
    every pair of the same structure: `(out, results)`, raised by `_run` after."""
    return impl(pair, *args, check=check)


def _tilde(K2: Array, psi: Array) -> Array:
    R = rot_psi(psi)
    return R @ K2 @ R


def _relative_curvature_bad(krel: Array, k1=None, k2t=None) -> Array:
    # Scale by the bodies' own curvatures too, not by K1 + K2~ alone: for a ball in a
    # cup of the same radius K1 + K2~ is rounding noise, whose own scale would pass.
    scale = jnp.max(jnp.abs(krel))
    for k in (k1, k2t):
        if k is not None:
            scale = jnp.maximum(scale, jnp.max(jnp.abs(k)))
    d = det2(krel)
    tol = relative_curvature_tolerance(krel.dtype)
    return ~(jnp.abs(d) > tol * scale**2) | ~(scale > 0) | ~jnp.isfinite(d)


def _disk_fields(disk: Disk, p: Config) -> Array:
    r = disk.radius.astype(p.coords.dtype)
    c, s = jnp.cos(p.psi), jnp.sin(p.psi)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    drive = jnp.stack([o, r * c, -r * s, z])
    steer = jnp.stack([z, z, z, o])
    return jnp.stack([drive, steer], axis=1)


def _disk_config_from_pose(pair: ContactPair, g: Array, charts) -> Config:
    R12, o12 = g[:3, :3], g[:3, 3]
    # The axle is body y; the contact point is the lowest point of the rim.
    axle = R12[:, 1]
    ez = jnp.asarray([0.0, 0.0, 1.0], g.dtype)
    down_body = R12.T @ (-ez)
    u1 = jnp.arctan2(down_body[0], -down_body[2])
    c1, t, n = pair.obj1.rim(u1)
    point = R12 @ c1 + o12
    x1_world = R12 @ t
    psi = jnp.arctan2(-x1_world[1], x1_world[0])
    err = jnp.abs(point[2]) + jnp.abs(axle[2])
    result = RESULTS.where(err > 1e-6, RESULTS.not_in_contact, RESULTS.successful)
    coords = jnp.stack([u1, point[0], point[1], psi])
    return Config(coords, jnp.zeros((2,), jnp.int32)), (result,)
