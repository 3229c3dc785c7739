"""Step 3 of Algorithm 4.1 by search: lift 10^4 random closed plane loops at once and
keep the one whose trace on the ball closes too and whose holonomy is closest to a
wanted delta psi (docs/math.md section 7: "lift many candidate loops at once, keep those
whose plane trace closes and whose delta psi matches").

The candidates are `jr.curves.FourierLoop`s through the start point on the plane
(closed there by construction), lifted with `jr.lift_many` (vmapped chunks, on
every JAX device). Score of a loop: distance between the start and end contact
points on the ball plus |delta psi - wanted| (mod 2 pi). The best one is the start
for `examples/design_loop.py`'s gradient refinement.

    python examples/holonomy_search.py [--small] [--loops 10000] [--delta 0.3]
"""

import argparse
import os
import time

import jax

jax.config.update("jax_enable_x64", True)
import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxroll as jr  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--small",
        action="store_true",
        default=os.environ.get("JAXROLL_EXAMPLES_SMALL") == "1",
        help="256 loops (a smoke test)",
    )
    ap.add_argument("--loops", type=int, default=10_000, help="number of candidates")
    ap.add_argument("--delta", type=float, default=0.3, help="wanted delta psi")
    ap.add_argument("--harmonics", type=int, default=2, help="Fourier harmonics")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    n = 256 if args.small else args.loops
    chunk = 128 if args.small else 1000
    pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())
    p0 = jr.Config(jnp.array([0.2, -0.4, 0.0, 0.0, 0.0]))
    _, c_start, _, _ = pair.contact_frames(p0)

    key = jax.random.PRNGKey(args.seed)
    ka, kb = jax.random.split(key)
    shape = (n, args.harmonics, 2)
    scale = 0.6 / jnp.arange(1, args.harmonics + 1)[None, :, None]
    a = scale * jax.random.normal(ka, shape)
    b = scale * jax.random.normal(kb, shape)

    @eqx.filter_jit
    def score(final_state, final_charts):
        def one(s, c):
            end = jr.Config(s, c)
            _, c_end, _, _ = pair.contact_frames(end)
            back = jr.rechart(pair, end, p0.charts)
            dpsi = back.coords[-1] - p0.coords[-1]
            miss = jnp.mod(dpsi - args.delta + jnp.pi, 2 * jnp.pi) - jnp.pi
            return jnp.linalg.norm(c_end - c_start), dpsi, miss

        return jax.vmap(one)(final_state, final_charts)

    closure, dpsi, miss, ok = [], [], [], []
    t0 = time.perf_counter()
    with jr.Progress(diffrax.TqdmProgressMeter(refresh_steps=1), total=n) as bar:
        for i in range(0, n, chunk):
            loops = eqx.filter_vmap(lambda a, b: jr.curves.FourierLoop(p0.u2, a, b))(
                a[i : i + chunk], b[i : i + chunk]
            )
            tr = jr.lift_many(pair, p0, loops, rtol=1e-7, atol=1e-7, throw=False)
            c, d, m = score(tr.final_state, tr.final_charts)
            for lst, x in zip((closure, dpsi, miss), (c, d, m), strict=True):
                lst.append(np.asarray(x))
            ok.append(np.asarray(tr.result == jr.RESULTS.successful))
            bar.update(len(c))
    elapsed = time.perf_counter() - t0
    closure, dpsi, miss, ok = map(np.concatenate, (closure, dpsi, miss, ok))
    total = np.where(ok, closure + np.abs(miss), np.inf)
    best = int(np.argmin(total))
    print(
        f"lifted {n} loops in {elapsed:.1f} s ({n / elapsed:.0f} loops/s), "
        f"{ok.mean():.1%} succeeded"
    )
    for tol in (0.3, 0.1, 0.03):
        print(
            f"  closed on the ball to {tol}: {(closure < tol).sum()} loops; and "
            f"|delta psi - {args.delta}| < {tol}: {(total < tol).sum()}"
        )
    print(
        f"best loop #{best}: ball closure {closure[best]:.3e}, delta psi "
        f"{dpsi[best]:+.6f} (wanted {args.delta:+.6f}), score {total[best]:.3e}"
    )
    return {
        "n": n,
        "best": best,
        "closure": float(closure[best]),
        "delta_psi": float(dpsi[best]),
        "score": float(total[best]),
        "success_rate": float(ok.mean()),
        "a": np.asarray(a[best]),
        "b": np.asarray(b[best]),
    }


if __name__ == "__main__":
    main()
