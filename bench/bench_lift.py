"""Throughput of batched lifts: the unit ball rolling on the plane along random closed
plane loops (MATH.md section 5), float64.

Engines, side by side in one run, each at (at least) the same end-state accuracy,
1e-8 against a tight reference (max over loops and over the entries of the final
rotation R12, which is chart independent; the final plane point is exact for all):

- jaxroll: `jr.lift_many(..., route="chart")`, the general route (chunked `vmap` of
  `jr.lift`, load-balanced, the chart ODE with chart switching, diffrax underneath).
- jaxroll_rotation: `jr.lift_many(..., route="auto")`, which for this pair (a sphere
  on the plane) takes the rotation route on SO(3): polygons in closed form
  (products of rotations), smooth loops by diffrax on the orientation quaternion.
- jit_vmap_lift: what a user writes first, `jax.jit(jax.vmap(jr.lift))` with
  end-only saves (`n_save=2`), on the rotation route (and `jit_vmap_lift_chart` on
  the general route), against `lift_many` on the same route.
- (a) scipy `solve_ivp` (DOP853) looping over a sample of the loops, with the same
  chart switching (terminal events) and corners (segment by segment).
- (b) numpy-vectorized fixed-step RK4 of the closed-form ball-plane equations in the
  paper's charts, with vectorized chart switching; the step count is the smallest
  on a ladder that reaches the accuracy.
- (c) a plain `jax.vmap` of `diffrax.diffeqsolve` on a generic autodiff right-hand
  side (geometry by `jax.jacfwd` of chart 0, as a user would write it), same solver,
  tolerances and jump times as jaxroll.

A third family, "user": the Fourier loops written as a user function
(`jr.curves.UserCurve(fn, params)`), against the same NumPy RK4 and reference.

References: polygons, exact (each straight segment is a rotation about e_z x d);
Fourier loops, jaxroll at rtol = atol = 1e-13 cross-checked against scipy DOP853 at
1e-13 on a sample. Also: compile times, the cost of the gradient of a loss of all
end states relative to the forward pass, and throughput from 64 to 65536 loops.

The jaxroll figures are on one JAX device (one CPU core, like numpy and scipy).
The script starts JAX with one host device per core
(`--xla_force_host_platform_device_count`, unless XLA_FLAGS already sets it) and
also reports `jaxroll_all_devices`: the same call spread over all of them by
`jr.lift_many`'s data parallelism, i.e. what lift_many gets out of the whole machine.

Run: `python bench/bench_lift.py` (writes bench/results/lift.json and
bench/results/lift_throughput.png; `--quick` for a smoke run).
"""

import argparse
import json
import math
import os
import platform
import sys
import time

if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "")
        + f" --xla_force_host_platform_device_count={os.cpu_count() or 1}"
    ).strip()

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

import jaxroll as jr  # noqa: E402

HALF_PI = math.pi / 2
TARGET = 1e-8
V = 6  # polygon vertices (5 segments)
K = 3  # Fourier harmonics
RESULTS_DIR = os.path.join(os.path.dirname(__file__), "results")


# ------------------------------------------------------------------- problems


def make_polygons(B, seed):
    rng = np.random.default_rng(seed)
    v = rng.uniform(-1.5, 1.5, (B, V, 2))
    v[:, 0] = 0.0
    v[:, -1] = 0.0
    return v


def make_fourier(B, seed):
    rng = np.random.default_rng(seed)
    scale = 0.5 / np.arange(1, K + 1)[None, :, None]
    return rng.normal(size=(B, K, 2)) * scale, rng.normal(size=(B, K, 2)) * scale


def fourier_velocity(a, b, t):
    """u2'(t) for loops q(t) = sum a_k (cos 2 pi k t - 1) + b_k sin 2 pi k t. (B, 2)."""
    k = np.arange(1, a.shape[1] + 1)
    w = 2 * np.pi * k
    return np.einsum("k,bkj->bj", -w * np.sin(w * t), a) + np.einsum(
        "k,bkj->bj", w * np.cos(w * t), b
    )


# ------------------------------------------------ the paper's sphere charts


def sphere_frames(u, v, sigma):
    """Point (= outward normal) and x axis of the unit sphere, chart 0 (sigma = 1) or
    chart 1 (sigma = -1); arrays of shape (3, B)."""
    cu, su, cv, sv = np.cos(u), np.sin(u), np.cos(v), np.sin(v)
    c0 = sigma > 0
    p = np.where(c0, [cu * cv, -cu * sv, su], [-cu * cv, su, cu * sv])
    x = np.where(c0, [-su * cv, su * sv, cu], [su * cv, cu, -su * sv])
    return p, x


def sphere_inverse(p, to_chart0):
    x, y, z = p
    u0, v0 = np.arcsin(np.clip(z, -1, 1)), np.arctan2(-y, x)
    u1, v1 = np.arcsin(np.clip(y, -1, 1)), np.arctan2(z, -x)
    return np.where(to_chart0, u0, u1), np.where(to_chart0, v0, v1)


def rotation_from_state(u, v, psi, sigma):
    """R12 = F2 Q(psi)^T F1^T with F2 = I (MATH.md section 2). (B, 3, 3)."""
    p, x = sphere_frames(u, v, sigma)
    y = np.cross(p.T, x.T).T
    F1 = np.stack([x, y, p], 1)  # (3 comps, 3 columns, B)
    c, s = np.cos(psi), np.sin(psi)
    z, o = np.zeros_like(c), np.ones_like(c)
    Q = np.array([[c, -s, z], [-s, -c, z], [z, z, -o]])
    return np.einsum("jib,kjb->bik", Q, F1)


def rodrigues(axis, angle):
    K_ = np.zeros(axis.shape[:-1] + (3, 3))
    K_[..., 0, 1], K_[..., 0, 2] = -axis[..., 2], axis[..., 1]
    K_[..., 1, 0], K_[..., 1, 2] = axis[..., 2], -axis[..., 0]
    K_[..., 2, 0], K_[..., 2, 1] = -axis[..., 1], axis[..., 0]
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * K_ + (1 - c) * K_ @ K_


def exact_polygon_rotations(verts):
    B = verts.shape[0]
    R = rotation_from_state(np.zeros(B), np.zeros(B), np.zeros(B), np.ones(B))
    for k in range(verts.shape[1] - 1):
        d = np.concatenate([verts[:, k + 1] - verts[:, k], np.zeros((B, 1))], 1)
        s = np.linalg.norm(d, axis=1)
        axis = np.cross([0, 0, 1.0], d) / np.where(s == 0, 1, s)[:, None]
        R = rodrigues(axis, s) @ R
    return R


# --------------------------------------------------------- (b) numpy RK4


def rk4_rhs(u, v, psi, sigma, a, b):
    """The paper's ball-plane equations in chart 0 (sigma = 1) and chart 1 (-1):
    u' = c a - s b, v' = -sigma (s a + c b) / cos u, psi' = tan u (s a + c b)."""
    c, s = np.cos(psi), np.sin(psi)
    w = s * a + c * b
    cu = np.cos(u)
    return c * a - s * b, -sigma * w / cu, np.sin(u) / cu * w


def rk4_switch(u, v, psi, sigma, margin):
    need = (np.abs(u) > HALF_PI - margin) | (np.abs(v) > np.pi - margin)
    idx = np.nonzero(need)[0]
    if idx.size == 0:
        return u, v, psi, sigma
    uu, vv, pp, ss = u[idx], v[idx], psi[idx], sigma[idx]
    p, x = sphere_frames(uu, vv, ss)
    nu, nv = sphere_inverse(p, ss < 0)
    ns = -ss
    _, x2 = sphere_frames(nu, nv, ns)
    y2 = np.cross(p.T, x2.T).T
    delta = np.arctan2(np.sum(x * y2, 0), np.sum(x * x2, 0))
    u, v, psi, sigma = u.copy(), v.copy(), psi.copy(), sigma.copy()
    u[idx], v[idx], psi[idx], sigma[idx] = nu, nv, pp - delta, ns
    return u, v, psi, sigma


def rk4_integrate(pieces, n, B, margin=0.6):
    """Fixed-step RK4, `n` steps on each piece `(t0, t1, velocity)`; `velocity(t)` gives
    the plane velocity (a, b) of all loops on that piece (corners are exact)."""
    u, v, psi, sigma = np.zeros(B), np.zeros(B), np.zeros(B), np.ones(B)
    for t0, t1, velocity in pieces:
        h = (t1 - t0) / n
        for i in range(n):
            t = t0 + i * h
            ab0, ab1, ab2 = velocity(t), velocity(t + h / 2), velocity(t + h)
            k1 = rk4_rhs(u, v, psi, sigma, *ab0)
            k2 = rk4_rhs(
                u + h / 2 * k1[0], v + h / 2 * k1[1], psi + h / 2 * k1[2], sigma, *ab1
            )
            k3 = rk4_rhs(
                u + h / 2 * k2[0], v + h / 2 * k2[1], psi + h / 2 * k2[2], sigma, *ab1
            )
            k4 = rk4_rhs(u + h * k3[0], v + h * k3[1], psi + h * k3[2], sigma, *ab2)
            u = u + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v = v + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            psi = psi + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            u, v, psi, sigma = rk4_switch(u, v, psi, sigma, margin)
    return rotation_from_state(u, v, psi, sigma)


def polygon_pieces(verts):
    """`(t0, t1, velocity)` per segment: constant plane velocity (B, 2) or (2,)."""
    seg = np.diff(verts, axis=-2) * (V - 1)
    knots = np.linspace(0, 1, V)
    return [
        (knots[k], knots[k + 1], lambda t, w=seg[..., k, :]: (w[..., 0], w[..., 1]))
        for k in range(V - 1)
    ]


def rk4_polygons(verts, n):
    return rk4_integrate(polygon_pieces(verts), n, verts.shape[0])


def rk4_fourier(a, b, n):
    def velocity(t):
        w = fourier_velocity(a, b, t)
        return w[:, 0], w[:, 1]

    return rk4_integrate([(0.0, 1.0, velocity)], n, a.shape[0])


# ------------------------------------------------------------- (a) scipy


def scipy_one(pieces, tol, margin=0.6):
    """One loop with solve_ivp(DOP853), piece by piece (exact corners): terminal events
    at the chart margin, then the closed-form chart change, then a restart."""
    y = np.zeros(3)
    sigma = [1.0]
    steps = 0

    def edge(t, y):
        return min(HALF_PI - margin - abs(y[0]), math.pi - margin - abs(y[1]))

    edge.terminal = True
    edge.direction = -1
    for t0, t1, velocity in pieces:

        def rhs(t, y, velocity=velocity):
            a, b = velocity(t)
            u, v, psi = y
            c, s = math.cos(psi), math.sin(psi)
            w = s * a + c * b
            cu = math.cos(u)
            return [c * a - s * b, -sigma[0] * w / cu, math.sin(u) / cu * w]

        t = t0
        while t < t1:
            sol = solve_ivp(
                rhs, (t, t1), y, method="DOP853", rtol=tol, atol=tol, events=edge
            )
            steps += len(sol.t) - 1
            y, t = sol.y[:, -1], sol.t[-1]
            if sol.status == 1:
                u, v, psi, sg = rk4_switch(
                    y[:1], y[1:2], y[2:3], np.array(sigma), margin=margin + 1e-9
                )
                y = np.array([u[0], v[0], psi[0]])
                sigma[0] = float(sg[0])
    R = rotation_from_state(y[:1], y[1:2], y[2:3], np.array(sigma))[0]
    return R, steps


def scipy_polygons(verts, tol):
    out = [scipy_one(polygon_pieces(v), tol) for v in verts]
    return np.stack([o[0] for o in out]), sum(o[1] for o in out)


def scipy_fourier(a, b, tol):
    out = []
    for ai, bi in zip(a, b, strict=True):

        def velocity(t, ai=ai, bi=bi):
            w = fourier_velocity(ai[None], bi[None], t)[0]
            return float(w[0]), float(w[1])

        out.append(scipy_one([(0.0, 1.0, velocity)], tol))
    return np.stack([o[0] for o in out]), sum(o[1] for o in out)


# ------------------------------------------------------------------ jaxroll

PAIR = jr.ContactPair(jr.Sphere(1.0), jr.Plane())


def user_fourier(t, params):
    """The Fourier loop through the origin as a user would write it."""
    a, b = params
    ang = 2 * jnp.pi * jnp.arange(1, a.shape[0] + 1, dtype=t.dtype) * t
    return (jnp.cos(ang) - 1) @ a + jnp.sin(ang) @ b


def jaxroll_curves(kind, data):
    if kind == "polygons":
        return eqx.filter_vmap(jr.curves.Polyline)(jnp.asarray(data))
    a, b = data
    if kind == "user":
        return eqx.filter_vmap(lambda a, b: jr.curves.UserCurve(user_fourier, (a, b)))(
            jnp.asarray(a), jnp.asarray(b)
        )
    return eqx.filter_vmap(lambda a, b: jr.curves.FourierLoop(jnp.zeros(2), a, b))(
        jnp.asarray(a), jnp.asarray(b)
    )


_CURVES = {}


def one_device():
    return jax.devices()[:1]


def jaxroll_lift(curves, devices=None, **options):
    """The benchmark's `jr.lift_many` call: end points only, per-element result
    codes, on `devices` (default: one device, as the other engines)."""
    devices = one_device() if devices is None else devices
    return jr.lift_many(
        PAIR, jnp.zeros(5), curves, n_save=2, throw=False, devices=devices, **options
    )


def batched_curves(kind, data):
    # The batched curves are input data: built once, outside the timings.
    key = (kind, id(data))
    if key not in _CURVES:
        _CURVES[key] = (data, jax.block_until_ready(jaxroll_curves(kind, data)))
    return _CURVES[key][1]


def jaxroll_run(kind, data, devices=None, route="chart", **options):
    traj = jaxroll_lift(batched_curves(kind, data), devices, route=route, **options)
    R = traj.poses[:, -1, :3, :3]
    jax.block_until_ready(R)
    return np.asarray(R), np.asarray(traj.num_steps), np.asarray(traj.result._value)


_VMAPPED = {}


def jit_vmap_run(kind, data, route, **options):
    """`jax.jit(jax.vmap(jr.lift))` with end-only saves, as a user writes it."""
    options = {k: v for k, v in options.items() if k != "chunk_size"}
    key = (route, tuple(sorted((k, str(v)) for k, v in options.items())))
    if key not in _VMAPPED:

        def one(curve):
            traj = jr.lift(
                PAIR, jnp.zeros(5), curve, n_save=2, throw=False, route=route, **options
            )
            return traj.poses[-1, :3, :3], traj.num_steps, traj.result._value

        _VMAPPED[key] = jax.jit(jax.vmap(one))
    out = jax.block_until_ready(_VMAPPED[key](batched_curves(kind, data)))
    return tuple(np.asarray(x) for x in out)


# ----------------------------------------------------- (c) plain vmap diffrax


def sphere_chart0(q):
    u, v = q[0], q[1]
    return jnp.stack([jnp.cos(u) * jnp.cos(v), -jnp.cos(u) * jnp.sin(v), jnp.sin(u)])


def generic_forms(q):
    """Metric and torsion of chart 0 of the unit sphere by autodiff (MATH.md 1)."""
    J = jax.jacfwd(sphere_chart0)(q)

    def frame(q):
        J = jax.jacfwd(sphere_chart0)(q)
        x = J[:, 0] / jnp.linalg.norm(J[:, 0])
        N = jnp.cross(J[:, 0], J[:, 1])
        n = N / jnp.linalg.norm(N)
        return x, jnp.cross(n, x)

    (x, y), (dx, _) = frame(q), jax.jacfwd(frame)(q)
    M = jnp.stack([x, y]) @ J
    T = (y @ dx) @ jnp.linalg.inv(M)
    return M, T


def plain_vmap_run(kind, data, rtol, solver):
    """What a diffrax user would write for MATH.md section 5 (obj2 = plane)."""
    if kind == "polygons":
        verts = jnp.asarray(data)
        knots = jnp.linspace(0.0, 1.0, V)

        def curve(t, p):
            k = jnp.clip(jnp.searchsorted(knots, t, side="right") - 1, 0, V - 2)
            s = (t - knots[k]) * (V - 1)
            return p[k] + s * (p[k + 1] - p[k])

        params = (verts,)
        jump_ts = knots[1:-1]
    else:
        a, b = (jnp.asarray(x) for x in data)
        k = jnp.arange(1, K + 1)

        def curve(t, p):
            ang = 2 * jnp.pi * k * t
            return (jnp.cos(ang) - 1) @ p[0] + jnp.sin(ang) @ p[1]

        params = ((a, b),)
        jump_ts = None

    def rhs(t, y, p):
        du2 = jax.jacfwd(curve)(t, p)
        M1, T1 = generic_forms(y[:2])
        c, s = jnp.cos(y[2]), jnp.sin(y[2])
        R = jnp.stack([jnp.stack([c, -s]), jnp.stack([-s, -c])])
        du1 = jnp.linalg.solve(M1, R @ du2)
        return jnp.concatenate([du1, (T1 @ (M1 @ du1))[None]])

    def one(p):
        controller = diffrax.PIDController(rtol=rtol, atol=rtol)
        if jump_ts is not None:
            controller = diffrax.ClipStepSizeController(controller, jump_ts=jump_ts)
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(rhs),
            solver,
            0.0,
            1.0,
            None,
            jnp.zeros(3),
            args=p,
            stepsize_controller=controller,
            saveat=diffrax.SaveAt(t1=True),
            max_steps=16384,
            throw=False,
        )
        return sol.ys[-1], sol.stats["num_steps"], sol.result._value

    f = jax.jit(jax.vmap(one))
    return f, params


def plain_vmap_rotation(y):
    y = np.asarray(y)
    return rotation_from_state(y[:, 0], y[:, 1], y[:, 2], np.ones(len(y)))


# --------------------------------------------------------------- utilities


def timed(fn, repeats):
    times = []
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)), times, out


def machine_info():
    model = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "nproc": os.cpu_count(),
        "affinity": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else None,
        "cpu_model": model,
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "jaxlib": jax.lib.__version__ if hasattr(jax.lib, "__version__") else None,
        "diffrax": diffrax.__version__,
        "equinox": eqx.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "devices": [str(d) for d in jax.devices()],
        "loadavg_start": os.getloadavg(),
    }


def max_err(R, Rref):
    return float(np.max(np.abs(R - Rref)))


# --------------------------------------------------------------------- main


def interleaved(fns, repeats):
    """`repeats` rounds that run every route once in turn (a noisy spell on this
    shared machine then hits all of them alike); medians, times and last outputs."""
    times, outs = {k: [] for k in fns}, {}
    for _ in range(repeats):
        for name, fn in fns.items():
            t = time.perf_counter()
            outs[name] = fn()
            times[name].append(time.perf_counter() - t)
    return {k: (float(np.median(v)), v, outs[k]) for k, v in times.items()}


def bench_kind(kind, data, Rref, args, options, solver, repeats, B):
    """All engines on one problem family; returns the report entry. jaxroll (one
    device and all devices) and numpy RK4 are timed in interleaved rounds."""
    entry = {}
    # ---- jaxroll: loosest tolerance on a ladder reaching the target accuracy
    for tol in (1e-8, 5e-9, 2e-9, 1e-9, 5e-10):
        t0 = time.perf_counter()
        R, steps, codes = jaxroll_run(kind, data, rtol=tol, atol=tol, **options)
        first = time.perf_counter() - t0
        if max_err(R, Rref) <= TARGET and np.all(codes == 0):
            break

    # ---- (b) numpy RK4 at equal accuracy: fewest steps on a ladder
    ladder = [8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 1024]
    if kind == "fourier":
        ladder = [x * 5 for x in ladder]
    run_rk4 = (
        (lambda n: rk4_polygons(data, n))
        if kind == "polygons"
        else (lambda n: rk4_fourier(data[0], data[1], n))
    )
    n_ok, err = None, None
    for n in ladder:
        err = max_err(run_rk4(n), Rref)
        if err <= TARGET:
            n_ok = n
            break

    fns = {
        "jaxroll": lambda: jaxroll_run(kind, data, rtol=tol, atol=tol, **options),
        "numpy_rk4": lambda: run_rk4(n_ok),
    }
    # jaxroll on all devices (one per core): lift_many's data parallelism
    devices = jax.devices()
    if len(devices) > 1:
        fns["jaxroll_all_devices"] = lambda: jaxroll_run(
            kind, data, devices=devices, rtol=tol, atol=tol, **options
        )
        t0 = time.perf_counter()
        fns["jaxroll_all_devices"]()
        first_all = time.perf_counter() - t0
    timings = interleaved(fns, repeats)

    med, times, (R, steps, codes) = timings["jaxroll"]
    entry["jaxroll"] = {
        "solver": type(solver).__name__,
        "rtol=atol": tol,
        "chunk_size": args.chunk,
        "seconds": med,
        "times": times,
        "first_call_seconds": first,
        "compile_seconds": first - med,
        "loops_per_s": B / med,
        "steps_total": int(steps.sum()),
        "steps_per_s": float(steps.sum() / med),
        "steps_mean": float(steps.mean()),
        "steps_max": int(steps.max()),
        "max_error": max_err(R, Rref),
    }
    print(kind, "jaxroll", json.dumps(entry["jaxroll"], default=float)[:300])
    if "jaxroll_all_devices" in timings:
        med, times, (R, steps, codes) = timings["jaxroll_all_devices"]
        entry["jaxroll_all_devices"] = {
            "devices": len(devices),
            "rtol=atol": tol,
            "seconds": med,
            "times": times,
            "first_call_seconds": first_all,
            "loops_per_s": B / med,
            "steps_per_s": float(steps.sum() / med),
            "max_error": max_err(R, Rref),
            "failed": int((codes != 0).sum()),
        }
        print(kind, "jaxroll all devices", entry["jaxroll_all_devices"]["loops_per_s"])

    med, times, R = timings["numpy_rk4"]
    steps_per_loop = n_ok * (V - 1 if kind == "polygons" else 1)
    entry["numpy_rk4"] = {
        "steps_per_piece": n_ok,
        "steps_per_loop": steps_per_loop,
        "seconds": med,
        "times": times,
        "loops_per_s": B / med,
        "steps_per_s": B * steps_per_loop / med,
        "max_error": max_err(R, Rref),
    }
    print(kind, "numpy_rk4", json.dumps(entry["numpy_rk4"], default=float)[:300])

    # ---- (a) scipy DOP853, one loop at a time on a sample
    m = args.scipy_sample if not args.quick else 8
    sample = data[:m] if kind == "polygons" else (data[0][:m], data[1][:m])
    run_scipy = (
        (lambda tol: scipy_polygons(sample, tol))
        if kind == "polygons"
        else (lambda tol: scipy_fourier(sample[0], sample[1], tol))
    )
    for stol in (1e-10, 3e-11, 1e-11, 3e-12, 1e-12):
        Rs, ssteps = run_scipy(stol)
        if max_err(Rs, Rref[:m]) <= TARGET:
            break
    med, times, (Rs, ssteps) = timed(lambda stol=stol: run_scipy(stol), 2)
    entry["scipy_dop853"] = {
        "sample": m,
        "rtol=atol": stol,
        "seconds": med,
        "loops_per_s": m / med,
        "steps_per_s": ssteps / med,
        "max_error": max_err(Rs, Rref[:m]),
    }
    print(kind, "scipy", json.dumps(entry["scipy_dop853"], default=float)[:300])

    # ---- (c) plain vmap of diffeqsolve, generic autodiff RHS, same solver/tol
    f, params = plain_vmap_run(kind, data, entry["jaxroll"]["rtol=atol"], solver)
    t0 = time.perf_counter()
    jax.block_until_ready(f(*params))
    first = time.perf_counter() - t0
    med, times, (y, psteps, pcodes) = timed(
        lambda: jax.block_until_ready(f(*params)), repeats
    )
    ok = np.asarray(pcodes) == 0
    Rp = plain_vmap_rotation(y)
    errs = np.max(np.abs(Rp - Rref), axis=(1, 2))
    entry["plain_vmap_diffrax"] = {
        "solver": type(solver).__name__,
        "rtol=atol": entry["jaxroll"]["rtol=atol"],
        "seconds": med,
        "times": times,
        "compile_seconds": first - med,
        "loops_per_s": B / med,
        "steps_per_s": float(np.asarray(psteps).sum() / med),
        "steps_max": int(np.asarray(psteps).max()),
        "failed": int((~ok).sum()),
        "max_error": float(errs[ok].max()) if ok.any() else None,
        "loops_within_target": int((errs <= TARGET).sum()),
    }
    print(
        kind,
        "plain_vmap",
        json.dumps(entry["plain_vmap_diffrax"], default=float)[:300],
    )

    jx = entry["jaxroll"]["loops_per_s"]
    entry["speedup"] = {
        "vs_scipy": jx / entry["scipy_dop853"]["loops_per_s"],
        "vs_numpy_rk4": jx / entry["numpy_rk4"]["loops_per_s"],
        "vs_plain_vmap": jx / entry["plain_vmap_diffrax"]["loops_per_s"],
    }
    if "jaxroll_all_devices" in entry:
        ja = entry["jaxroll_all_devices"]["loops_per_s"]
        entry["speedup_all_devices"] = {
            "vs_scipy": ja / entry["scipy_dop853"]["loops_per_s"],
            "vs_numpy_rk4": ja / entry["numpy_rk4"]["loops_per_s"],
            "vs_plain_vmap": ja / entry["plain_vmap_diffrax"]["loops_per_s"],
            "vs_one_device": ja / jx,
        }
    print(kind, "speedups", entry["speedup"])
    return entry


def rk4_ladder(kind, data, Rref):
    """Fewest NumPy RK4 steps per piece on a ladder reaching the target accuracy."""
    ladder = [8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 1024]
    if kind != "polygons":
        ladder = [x * 5 for x in ladder]
    run_rk4 = (
        (lambda n: rk4_polygons(data, n))
        if kind == "polygons"
        else (lambda n: rk4_fourier(data[0], data[1], n))
    )
    for n in ladder:
        if max_err(run_rk4(n), Rref) <= TARGET:
            return n, run_rk4
    return ladder[-1], run_rk4


def bench_rotation(kind, data, Rref, args, options, repeats, B):
    """The rotation route (`route="auto"` for this pair) side by side with NumPy RK4
    at equal accuracy, `jax.jit(jax.vmap(jr.lift))` with end-only saves, and, for the
    families that have it, the general route (`route="chart"`), all in interleaved
    rounds; each jaxroll route at the loosest tolerance of a ladder reaching the
    target accuracy."""
    entry = {}
    tols = (1e-8, 5e-9, 2e-9, 1e-9, 5e-10)

    def ladder(run):
        for tol in tols:
            t0 = time.perf_counter()
            R, steps, codes = run(tol)
            first = time.perf_counter() - t0
            if max_err(R, Rref) <= TARGET and np.all(codes == 0):
                return tol, first
        return tol, first

    rot = lambda tol: jaxroll_run(
        kind, data, route="auto", rtol=tol, atol=tol, **options
    )
    vm = lambda route, tol: jit_vmap_run(
        kind, data, route, rtol=tol, atol=tol, **options
    )
    tol_r, first_r = ladder(rot)
    tol_v, first_v = ladder(lambda tol: vm("auto", tol))
    n_ok, run_rk4 = rk4_ladder(kind, data, Rref)
    fns = {
        "lift_many": lambda: rot(tol_r),
        "jit_vmap_lift": lambda: vm("auto", tol_v),
        "numpy_rk4": lambda: run_rk4(n_ok),
    }
    firsts = {"lift_many": first_r, "jit_vmap_lift": first_v}
    tols_used = {"lift_many": tol_r, "jit_vmap_lift": tol_v}
    if kind != "user":
        chart = lambda tol: jaxroll_run(
            kind, data, route="chart", rtol=tol, atol=tol, **options
        )
        tol_c, first_c = ladder(chart)
        tol_cv, first_cv = ladder(lambda tol: vm("chart", tol))
        fns["lift_many_chart"] = lambda: chart(tol_c)
        fns["jit_vmap_lift_chart"] = lambda: vm("chart", tol_cv)
        firsts.update(lift_many_chart=first_c, jit_vmap_lift_chart=first_cv)
        tols_used.update(lift_many_chart=tol_c, jit_vmap_lift_chart=tol_cv)
    timings = interleaved(fns, repeats)
    for name, (med, times, out) in timings.items():
        row = {"seconds": med, "times": times, "loops_per_s": B / med}
        if name == "numpy_rk4":
            row.update(steps_per_piece=n_ok, max_error=max_err(out, Rref))
        else:
            R, steps, codes = out
            row.update(
                route="rotation" if name in ("lift_many", "jit_vmap_lift") else "chart",
                **{"rtol=atol": tols_used[name]},
                first_call_seconds=firsts[name],
                steps_mean=float(np.mean(steps)),
                steps_max=int(np.max(steps)),
                failed=int((codes != 0).sum()),
                max_error=max_err(R, Rref),
            )
        entry[name] = row
        print(kind, "rotation bench", name, json.dumps(row, default=float)[:240])
    np_rate = entry["numpy_rk4"]["loops_per_s"]
    entry["speedup"] = {
        "rotation_lift_many_vs_numpy_rk4": entry["lift_many"]["loops_per_s"] / np_rate,
        "rotation_jit_vmap_vs_numpy_rk4": entry["jit_vmap_lift"]["loops_per_s"]
        / np_rate,
        "jit_vmap_over_lift_many_seconds": entry["jit_vmap_lift"]["seconds"]
        / entry["lift_many"]["seconds"],
    }
    if "lift_many_chart" in entry:
        entry["speedup"].update(
            chart_lift_many_vs_numpy_rk4=entry["lift_many_chart"]["loops_per_s"]
            / np_rate,
            rotation_vs_chart=entry["lift_many"]["loops_per_s"]
            / entry["lift_many_chart"]["loops_per_s"],
            chart_jit_vmap_over_lift_many_seconds=entry["jit_vmap_lift_chart"][
                "seconds"
            ]
            / entry["lift_many_chart"]["seconds"],
        )
    print(kind, "rotation speedups", json.dumps(entry["speedup"], default=float))
    return entry


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="small smoke run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--chunk", type=int, default=256)
    ap.add_argument("--scipy-sample", type=int, default=48)
    ap.add_argument(
        "--rotation-only",
        action="store_true",
        help="only the rotation-route comparison (with the chart route beside it)",
    )
    args = ap.parse_args()
    B = 256 if args.quick else 4096
    repeats = 2 if args.quick else args.repeats
    sizes = [64, 256] if args.quick else [64, 256, 1024, 4096, 16384, 65536]
    report = {"machine": machine_info(), "target_accuracy": TARGET, "batch": B}
    solver = diffrax.Dopri8()
    options = dict(solver=solver, chart_margin=0.5, chunk_size=args.chunk)
    print(
        f"machine: {report['machine']['cpu_model']}, nproc {report['machine']['nproc']}"
    )

    problems = {
        "polygons": make_polygons(B, 0),
        "fourier": make_fourier(B, 1),
    }
    # -- references
    refs = {"polygons": exact_polygon_rotations(problems["polygons"])}
    Rf, _, codes = jaxroll_run(
        "fourier", problems["fourier"], rtol=1e-13, atol=1e-13, **options
    )
    assert np.all(codes == 0)
    refs["fourier"] = Rf
    a, b = problems["fourier"]
    Rs, _ = scipy_fourier(a[:16], b[:16], 1e-13)
    report["fourier_reference_vs_scipy_1e-13"] = max_err(Rs, Rf[:16])
    print(
        f"fourier reference vs scipy DOP853(1e-13) on 16 loops: {report['fourier_reference_vs_scipy_1e-13']:.1e}"
    )

    # ---- the rotation route (sphere pairs), with the general route beside it
    problems["user"] = problems["fourier"]
    refs["user"] = refs["fourier"]
    report["rotation"] = {
        kind: bench_rotation(
            kind, problems[kind], refs[kind], args, options, repeats, B
        )
        for kind in ("polygons", "fourier", "user")
    }
    if args.rotation_only:
        report["machine"]["loadavg_end"] = os.getloadavg()
        os.makedirs(RESULTS_DIR, exist_ok=True)
        name = "lift_rotation_quick.json" if args.quick else "lift_rotation.json"
        with open(os.path.join(RESULTS_DIR, name), "w") as f:
            json.dump(report, f, indent=2, default=float)
        return

    for kind in ("polygons", "fourier"):
        report[kind] = bench_kind(
            kind, problems[kind], refs[kind], args, options, solver, repeats, B
        )

    # ---- gradient cost: loss of all end states, forward vs value_and_grad
    tol = report["fourier"]["jaxroll"]["rtol=atol"]
    a, b = (jnp.asarray(x) for x in problems["fourier"])
    W = jnp.asarray(np.random.default_rng(2).normal(size=(3, 3)))

    def loss(a, b):
        curves = eqx.filter_vmap(
            lambda a, b: jr.curves.FourierLoop(jnp.zeros(2), a, b)
        )(a, b)
        traj = jaxroll_lift(curves, route="chart", rtol=tol, atol=tol, **options)
        return jnp.sum(W[None] * traj.poses[:, -1, :3, :3])

    fwd = jax.jit(loss)
    vg = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
    t0 = time.perf_counter()
    jax.block_until_ready(fwd(a, b))
    cf = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(vg(a, b))
    cg = time.perf_counter() - t0
    timings = interleaved(
        {
            "forward": lambda: jax.block_until_ready(fwd(a, b)),
            "value_and_grad": lambda: jax.block_until_ready(vg(a, b)),
        },
        repeats,
    )
    mf, tf, _ = timings["forward"]
    mg, tg, _ = timings["value_and_grad"]
    report["gradient"] = {
        "problem": "fourier",
        "forward_seconds": mf,
        "value_and_grad_seconds": mg,
        "ratio": mg / mf,
        "ratio_per_round": [g / f for f, g in zip(tf, tg, strict=True)],
        "forward_compile_seconds": cf - mf,
        "grad_compile_seconds": cg - mg,
    }
    print("gradient", report["gradient"])

    # ---- throughput vs batch size (jaxroll)
    table = []
    for n in sizes:
        row = {"loops": n}
        for kind in ("polygons", "fourier"):
            data = make_polygons(n, 10) if kind == "polygons" else make_fourier(n, 11)
            tol = report[kind]["jaxroll"]["rtol=atol"]
            t0 = time.perf_counter()
            jaxroll_run(kind, data, rtol=tol, atol=tol, **options)
            first = time.perf_counter() - t0
            reps = 3 if n <= 16384 else 2
            med, times, (_, steps, _) = timed(
                lambda data=data, kind=kind, tol=tol: jaxroll_run(
                    kind, data, rtol=tol, atol=tol, **options
                ),
                reps,
            )
            row[kind] = {
                "seconds": med,
                "loops_per_s": n / med,
                "steps_per_s": float(steps.sum() / med),
                "first_call_seconds": first,
            }
        print(
            "throughput",
            n,
            {k: round(row[k]["loops_per_s"]) for k in ("polygons", "fourier")},
        )
        table.append(row)
    report["throughput"] = table
    report["machine"]["loadavg_end"] = os.getloadavg()

    os.makedirs(RESULTS_DIR, exist_ok=True)
    name = "lift_quick.json" if args.quick else "lift.json"
    with open(os.path.join(RESULTS_DIR, name), "w") as f:
        json.dump(report, f, indent=2, default=float)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for kind in ("polygons", "fourier"):
            ax.loglog(
                [r["loops"] for r in table],
                [r[kind]["loops_per_s"] for r in table],
                "o-",
                label=f"jaxroll, {kind} (1 device)",
            )
            if "jaxroll_all_devices" in report[kind]:
                e = report[kind]["jaxroll_all_devices"]
                ax.loglog(
                    [B],
                    [e["loops_per_s"]],
                    "*",
                    ms=10,
                    color="C0" if kind == "polygons" else "C1",
                    label=f"jaxroll, {kind}, {e['devices']} devices",
                )
            for base, style in (("numpy_rk4", "--"), ("plain_vmap_diffrax", ":")):
                ax.axhline(
                    report[kind][base]["loops_per_s"],
                    ls=style,
                    lw=1,
                    color="C0" if kind == "polygons" else "C1",
                    label=f"{base} ({kind}, {B} loops)",
                )
        ax.set_xlabel("loops per batch")
        ax.set_ylabel("loops / s")
        ax.set_title("Ball on plane, closed loops, float64, end error <= 1e-8")
        ax.legend(fontsize=6)
        fig.tight_layout()
        fig.savefig(
            os.path.join(
                RESULTS_DIR,
                "lift_throughput_quick.png" if args.quick else "lift_throughput.png",
            ),
            dpi=120,
        )
    except ImportError:
        pass
    for key in ("speedup", "speedup_all_devices"):
        print(key, json.dumps({k: report[k].get(key) for k in ("polygons", "fourier")}))


if __name__ == "__main__":
    main()
