"""`jr.design_loop`: gradient-based design of closed rolling loops (optax).

A loop is a closed `jr.curves.FourierLoop` on obj2 through the start contact point
(its plane trace closes by construction). Its lift is differentiated end to end
(diffrax's adjoint) and a batch of restarts is optimised at once (vmap) with optax;
constraints enter as quadratic penalties.

Two goals:
- `holonomy=delta`: the loop's trace on obj1 closes too and psi changes by `delta`
  (mod 2 pi): Step 3 of Algorithm 4.1 as a design problem; minimise the length.
- `target=pf` with `pf.u2 == p0.u2`: the loop takes (u1, psi) to the target's while
  u2 returns to where it started (Steps 2 and 3 in one loop); minimise the length.
"""

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx
from jaxtyping import Array

from .._checks import config_error
from .._contact import Config, ContactPair, as_config
from .._curves import FourierLoop
from .._lift import lift, rechart
from .._misc import check_real_scalar, cosine_adam, rotation_residual, wrap_angle
from .._progress import Progress, as_meter, default_meter
from .._results import RESULTS
from .._stored import stored_program


class LoopDesign(eqx.Module):
    """Result of `jr.design_loop`.

    - `curve`: the best `jr.curves.FourierLoop` (on obj2, through p0's contact).
    - `trajectory`: its lift (`jr.Trajectory`).
    - `holonomy`: the loop's psi change (wrapped to (-pi, pi]).
    - `closure`: distance between the start and end contact points on obj1 (R^3).
    - `error`: for a `target` design, `config_error` of the end to the target; for a
      holonomy design, `max(closure, |holonomy - delta| mod 2 pi)`.
    - `length`: rolled length; `losses` (steps,): the best restart's loss history.
    - `result`: `RESULTS.successful` if `error <= tol`, else `no_convergence`.
    """

    curve: Any
    trajectory: Any
    holonomy: Array
    closure: Array
    error: Array
    length: Array
    losses: Array
    result: RESULTS


class _DesignProblem(eqx.Module):
    """One `design_loop` problem: the pair, start, goal and length weight (traced
    arrays) and the options that shape the program (static), so that the
    module-level programs below compile once per pair structure and options, not
    once per call."""

    pair: ContactPair
    p0: Config
    pf: Config | None  # target mode
    delta: Array | None  # holonomy mode
    harmonics: int = eqx.field(static=True)
    rtol: float | None = eqx.field(static=True)
    atol: float | None = eqx.field(static=True)
    length_weight: Array

    def unpack(self, theta) -> FourierLoop:
        h = self.harmonics
        a, b = theta[: 2 * h], theta[2 * h :]
        return FourierLoop(self.p0.u2, a.reshape(h, 2), b.reshape(h, 2))

    def run(self, theta, n_save=2):
        return lift(
            self.pair,
            self.p0,
            self.unpack(theta),
            on="obj2",
            rtol=self.rtol,
            atol=self.atol,
            n_save=n_save,
            throw=False,
        )

    def residual(self, theta):
        """The constraints at the loop's end, and its lift: for a target, obj1's
        contact point and rotation residual against the target's (6,); for a
        holonomy, the contact point against the start's and the psi error (4,)."""
        pair, tr = self.pair, self.run(theta)
        end = tr.final
        _, c1, _, _ = pair.contact_frames(end)
        if self.pf is not None:
            _, c1_f, _, _ = pair.contact_frames(self.pf)
            rot_f = pair.pose(self.pf, check=False)[:3, :3]
            rot = rotation_residual(pair.pose(end, check=False)[:3, :3], rot_f)
            return jnp.concatenate([c1 - c1_f, rot]), tr
        _, c1_0, _, _ = pair.contact_frames(self.p0)
        hol = _holonomy_of(pair, self.p0, end)
        return jnp.concatenate([c1 - c1_0, wrap_angle(hol - self.delta)[None]]), tr

    def terms(self, theta):
        """`(loss, penalty)`: the penalty is the squared constraint norm; the loss
        adds the weighted squared length (1e3 for a failed lift)."""
        r, tr = self.residual(theta)
        penalty = jnp.sum(r**2)
        ok = tr.result == RESULTS.successful
        loss = penalty + self.length_weight * tr.rolled_length**2
        return jnp.where(ok, loss, 1e3), penalty

    def constraints(self, theta, args=None):
        r, tr = self.residual(theta)
        return jnp.where(tr.result == RESULTS.successful, r, 1e3)


def _optimizer(learning_rate: Array, steps: Array):
    """optax Adam with the cosine-decayed learning rate (`learning_rate` scalar,
    `steps` the decay horizon, both arrays: `cosine_adam`)."""
    return cosine_adam(learning_rate, steps, alpha=0.05)


@stored_program(store=False)
@eqx.filter_jit
def _design_step(problem, thetas, states, learning_rate: Array, steps: Array):
    """One Adam step of every restart (vmap); the schedule's scalars are arrays, so
    a new learning rate or step count compiles nothing new."""
    opt = _optimizer(learning_rate, steps)
    grad_fn = jax.value_and_grad(problem.terms, has_aux=True)
    (losses, _), grads = jax.vmap(grad_fn)(thetas)
    updates, states = jax.vmap(opt.update)(grads, states, thetas)
    return optax.apply_updates(thetas, updates), states, losses


@stored_program(store=False)
@eqx.filter_jit
def _penalties(problem, thetas):
    return jax.vmap(lambda th: problem.terms(th)[1])(thetas)


@stored_program(store=False)
@eqx.filter_jit
def _polish(problem, theta):
    """Penalties leave a small constraint violation: project onto the constraints
    with Levenberg-Marquardt (optimistix)."""
    return optx.least_squares(
        problem.constraints,
        optx.LevenbergMarquardt(rtol=1e-12, atol=1e-12),
        theta,
        options=dict(jac="bwd"),
        max_steps=50,
        throw=False,
    ).value


@stored_program(store=False)
@eqx.filter_jit
def _design_result(problem, theta, tol: Array) -> "LoopDesign":
    """The designed loop's `LoopDesign`, its `losses` empty (filled in by
    `design_loop`: their length is the step count, which the program does not
    depend on)."""
    pair, p0 = problem.pair, problem.p0
    tr = problem.run(theta, n_save=201)
    end = tr.final
    _, c1_0, _, _ = pair.contact_frames(p0)
    _, c1, _, _ = pair.contact_frames(end)
    closure = jnp.linalg.norm(c1 - c1_0)
    hol = _holonomy_of(pair, p0, end)
    if problem.pf is not None:
        error = config_error(pair, end, problem.pf)
    else:
        error = jnp.maximum(closure, jnp.abs(wrap_angle(hol - problem.delta)))
    result = RESULTS.where(error <= tol, RESULTS.successful, RESULTS.no_convergence)
    return LoopDesign(
        curve=problem.unpack(theta),
        trajectory=tr,
        holonomy=hol,
        closure=closure,
        error=error,
        length=tr.rolled_length,
        losses=jnp.zeros((0,), theta.dtype),
        result=result,
    )


def design_loop(
    pair: ContactPair,
    p0: Any,
    *,
    holonomy: float | None = None,
    target: Any = None,
    harmonics: int = 2,
    restarts: int = 8,
    steps: int = 200,
    learning_rate: float = 0.02,
    length_weight: float = 1e-3,
    scale: float = 0.5,
    tol: float = 1e-6,
    seed: int = 0,
    rtol: float = 1e-8,
    atol: float = 1e-8,
    progress: bool = False,
    progress_meter: Any = None,
) -> LoopDesign:
    """Design a closed rolling loop by gradient descent (optax Adam, batched
    restarts, penalty constraints).

    **Arguments:**
    - `pair`, `p0`: the pair and start configuration.
    - `holonomy`: wanted psi change of a loop that closes on both bodies; or
    - `target`: a configuration with the same u2 as `p0` to reach by one loop.
    - `harmonics`: Fourier harmonics of the loop (4 parameters each).
    - `restarts`: random initial loops optimised in parallel (vmap).
    - `steps`, `learning_rate`: optax Adam schedule (cosine decay).
    - `length_weight`: weight of the squared length in the loss (shorter loops).
      `steps`, `learning_rate`, `length_weight` and `tol` enter the compiled
      programs as arrays: designing again with other values compiles nothing new
      (`harmonics`, `restarts`, `rtol` and `atol` shape the programs).
    - `scale`: size of the random initial coefficients (plane units).
    - `tol`: accepted final error; `seed`: the restarts' seed.
    - `progress_meter`: a diffrax progress meter stepped once per optimisation step
      (default none); `progress=True` is shorthand for a tqdm bar
      (`diffrax.TqdmProgressMeter`, or `diffrax.TextProgressMeter` without tqdm).

    **Returns:** a `LoopDesign`.
    """
    if (holonomy is None) == (target is None):
        raise ValueError("design_loop: give exactly one of `holonomy=` or `target=`.")
    for name, value in (
        ("harmonics", harmonics),
        ("restarts", restarts),
        ("steps", steps),
    ):
        if not (
            isinstance(value, (int, np.integer))
            and not isinstance(value, bool)
            and value >= 1
        ):
            raise ValueError(
                f"design_loop: `{name}` must be a positive int, got {value!r}."
            )
    for name, value, strict in (
        ("learning_rate", learning_rate, True),
        ("tol", tol, True),
        ("length_weight", length_weight, False),
    ):
        check_real_scalar("design_loop", name, value, strict)
    p0 = as_config(p0, pair.dim)
    # Checked here: NaN would otherwise only show as no convergence after all steps.
    if not isinstance(p0.coords, jax.core.Tracer) and not bool(
        jnp.all(jnp.isfinite(p0.coords))
    ):
        raise ValueError(
            f"design_loop: `p0` contains NaN or inf: {np.asarray(p0.coords).tolist()}."
        )
    if holonomy is not None and not isinstance(holonomy, jax.core.Tracer):
        if not np.all(np.isfinite(np.asarray(holonomy, dtype=float))):
            raise ValueError(
                f"design_loop: `holonomy` must be finite, got {holonomy!r}."
            )
    dtype = p0.coords.dtype
    pf = delta = None
    if target is not None:
        pf = as_config(target, pair.dim)
        if not isinstance(pf.coords, jax.core.Tracer) and not bool(
            jnp.all(jnp.isfinite(pf.coords))
        ):
            raise ValueError(
                "design_loop: `target` contains NaN or inf: "
                f"{np.asarray(pf.coords).tolist()}."
            )
        if not bool(jnp.allclose(pf.u2, p0.u2)) or int(pf.chart2) != int(p0.chart2):
            raise ValueError(
                "design_loop: `target` must have the same contact point on obj2 as p0 "
                "(u2 and its chart): a loop returns to where it started on obj2."
            )
    else:
        delta = jnp.asarray(holonomy, dtype)
    problem = _DesignProblem(
        pair,
        p0,
        pf,
        delta,
        int(harmonics),
        None if rtol is None else float(rtol),
        None if atol is None else float(atol),
        jnp.asarray(length_weight, dtype),
    )

    key = jax.random.PRNGKey(seed)
    thetas = scale * jax.random.normal(key, (restarts, 4 * harmonics), dtype)
    lr = jnp.asarray(learning_rate, dtype)
    horizon = jnp.asarray(steps, dtype)
    states = jax.vmap(_optimizer(lr, horizon).init)(thetas)
    history = []
    if progress and progress_meter is None:
        progress_meter = default_meter()
    with Progress(as_meter(progress_meter, "design_loop"), steps) as bar:
        for _ in range(steps):
            thetas, states, losses = _design_step(problem, thetas, states, lr, horizon)
            history.append(np.asarray(losses))
            bar.update(1)
    history = np.stack(history)
    final_losses = np.asarray(_penalties(problem, thetas))
    best = int(np.argmin(np.where(np.isfinite(final_losses), final_losses, np.inf)))
    theta = _polish(problem, thetas[best])
    design = _design_result(problem, theta, jnp.asarray(tol, dtype))
    losses = jnp.asarray(history[:, best])
    return eqx.tree_at(lambda d: d.losses, design, losses)


def _holonomy_of(pair: ContactPair, p0: Config, end: Config) -> Array:
    """psi change between `p0` and `end` measured in p0's charts (the rotation of
    obj1's frame about the contact normal, so chart changes along the way do not
    count)."""
    e = rechart(pair, end, p0.charts)
    return wrap_angle(e.psi - p0.psi)
