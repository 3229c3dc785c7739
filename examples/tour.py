"""The README's tour of the API (its "A tour of the API" code blocks, verbatim and in
order): build a pair, read its geometry, roll along a curve, test controllability,
measure holonomy, plan, design a loop by gradient and draw the results.

It writes plan.json, plan.png and roll.gif into the current folder. The test suite
checks that this file and the README agree and runs it (tests/test_examples.py, a
slow test: the tour compiles every kind of program jaxroll has).

Run: `python examples/tour.py`.
"""

# A REPL-style tour: expressions shown for their values, imports after the config.
# ruff: noqa: E402, B018, I001

import jax

jax.config.update("jax_enable_x64", True)  # jaxroll never changes JAX's config
import jax.numpy as jnp
import jaxroll as jr

pair = jr.ContactPair(jr.Sphere(1.0), jr.Plane())  # obj1 rolls on obj2
p0 = jr.Config(jnp.zeros(5))  # (u1, v1, u2, v2, psi), charts (0, 0)

g = jr.geometry(pair.obj1, p0.u1)  # frame, metric, curvature, torsion
X = pair.rolling_fields(p0)  # [X1 X2], eq. (10): p' = X1 w_x + X2 w_y
pair.velocity(p0, omega=jnp.array([0.3, -0.2, 0.5]), v=jnp.array([0.1, 0.2, 0.0]))
g12 = pair.pose(p0)  # obj1 in obj2's frame, 4x4

# Roll along a curve on obj2 (Proposition 4.1); batch with jr.lift_many or jax.vmap
h = jnp.pi / 2
square = jr.curves.Polyline(jnp.array([[0, 0], [h, 0], [h, h], [0, h], [0, 0.0]]))
traj = jr.lift(pair, p0, square)  # Lemma 4.1's square
traj.states, traj.charts, traj.poses, traj.omega, traj.length
jr.pose_check(pair, traj, corners=square.jump_ts).max_slip  # no slip, no spin

# Existence of motion (Algorithm 3.1)
print(jr.controllability(pair))  # growth vector (2, 3, 5): controllable
print(jr.controllability(jr.ContactPair(jr.Sphere(1.0), jr.Sphere(1.0))))  # rank 2 leaf
jr.rank_sweep(
    lambda r: jr.ContactPair(jr.Sphere(1.0), jr.Sphere(r)), jnp.linspace(0.5, 2, 16)
)

# Holonomy (Proposition 4.2): a loop on obj1, delta psi = -iint k dA
loop = jr.curves.Circle(jnp.array([0.0, 0.0]), 0.3)
(
    jr.holonomy(pair, jr.Config(jnp.array([0.3, 0, 0, 0, 0])), loop),
    -jr.curvature_integral(pair.obj1, loop),
)

# Planning (Algorithm 4.1 for obj2 flat; shooting for any pair)
plan = jr.plan(pair, p0, jnp.array([0.5, 1.0, 2.0, -1.0, 0.3]))
plan.status, plan.error, [s.role for s in plan.segments], plan.inputs
plan.save("plan.json")
jr.load_plan("plan.json")
p0s = jnp.zeros((4, 5))  # a batch of starts and targets, (B, 5)
pfs = jnp.outer(jnp.linspace(0.25, 1.0, 4), jnp.array([0.5, 1.0, 2.0, -1.0, 0.3]))
plans = jr.plan_many(pair, p0s, pfs)  # a batch of ball plans, one program

# Loops designed by gradient (optax through the lift)
design = jr.design_loop(pair, p0, holonomy=0.3)

# Pictures (matplotlib): each returns its figure; path= saves it
jr.viz.plan_figure(pair, plan, path="plan.png")
jr.viz.plane_trace(plan)
jr.viz.contact_curve(pair, plan)
jr.viz.time_series(plan)
jr.viz.animate(pair, plan, "roll.gif", frames=30)


cap = jr.ParametricSurface(
    lambda q: jnp.stack([q[0], q[1], 1 - q[0] ** 2 - q[1] ** 2]),
    (-0.5, -0.5),
    (0.5, 0.5),
)
