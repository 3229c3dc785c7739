"""Progress of long library calls, the diffrax way.

Every long call (`jr.lift`, `jr.lift_many`, `jr.plan`, `jr.plan_many`,
`jr.rank_sweep`, `jr.controllability`, `jr.design_loop`) takes
`progress_meter=`, any `diffrax.AbstractProgressMeter`:
`diffrax.NoProgressMeter()` (the default: nothing is printed and nothing is added to
the compiled programs), `diffrax.TextProgressMeter()` (percentages on stdout) or
`diffrax.TqdmProgressMeter()` (a tqdm bar on stderr; needs `tqdm`).

Inside one ODE solve the meter is handed to `diffrax.diffeqsolve`, which reports
the slowest element of a `vmap`ped batch. Loops that run in Python (search rounds,
sweep rounds, chunks of configurations, optimisation steps) and the chunk loop of
`lift_many` drive the same meter through `Progress`, so one call shows one bar and
there is no progress state outside the call.

    import diffrax
    report = jr.controllability(pair, progress_meter=diffrax.TqdmProgressMeter())
"""

import importlib.util

import diffrax
import jax.numpy as jnp

__all__ = ["Progress", "as_meter", "default_meter", "is_silent"]


def default_meter() -> diffrax.AbstractProgressMeter:
    """A meter that shows something: `diffrax.TqdmProgressMeter(refresh_steps=1)` (a
    bar on stderr) when tqdm is installed, else `diffrax.TextProgressMeter()`
    (percentages on stdout). For shorthand flags such as `design_loop(progress=True)`
    and the `jaxroll` command."""
    if importlib.util.find_spec("tqdm") is not None:
        return diffrax.TqdmProgressMeter(refresh_steps=1)
    return diffrax.TextProgressMeter()


def as_meter(progress_meter, where: str) -> diffrax.AbstractProgressMeter:
    """`progress_meter` checked (None means `diffrax.NoProgressMeter()`)."""
    if progress_meter is None:
        return diffrax.NoProgressMeter()
    if not isinstance(progress_meter, diffrax.AbstractProgressMeter):
        raise TypeError(
            f"{where}: `progress_meter` must be a diffrax progress meter (e.g. "
            "diffrax.TqdmProgressMeter() or diffrax.NoProgressMeter()), got "
            f"{type(progress_meter).__name__}."
        )
    return progress_meter


def is_silent(progress_meter) -> bool:
    """Whether the meter prints nothing (`diffrax.NoProgressMeter`)."""
    return progress_meter is None or isinstance(progress_meter, diffrax.NoProgressMeter)


class Progress:
    """Drives a diffrax progress meter from a loop that runs in Python.

    **Arguments:**
    - `progress_meter`: any `diffrax.AbstractProgressMeter` (None: silent).
    - `total`: the amount of work, in any unit (rounds, configurations, steps).

    `update(n)` counts `n` more units done; `set(fraction)` jumps to a fraction in
    `[0, 1]` (for loops of unknown length, e.g. search rounds that stop early);
    leaving the `with` block (or `close()`) finishes the bar. A silent meter costs
    nothing.

        with Progress(meter, total=len(chunks)) as bar:
            for chunk in chunks:
                ...
                bar.update(1)
    """

    def __init__(self, progress_meter=None, total: float = 1.0):
        self.meter = as_meter(progress_meter, "Progress")
        self.total = float(total) if total else 1.0
        self.count = 0.0
        self._silent = is_silent(self.meter)
        self._state = None if self._silent else self.meter.init()
        self._closed = False

    def set(self, fraction: float) -> None:
        """Report that `fraction` (in `[0, 1]`) of the work is done."""
        if self._silent or self._closed:
            return
        fraction = min(max(float(fraction), 0.0), 1.0)
        self._state = self.meter.step(self._state, jnp.asarray(fraction))

    def update(self, n: float = 1) -> None:
        """Count `n` more units of work done."""
        self.count += float(n)
        self.set(self.count / self.total)

    def close(self) -> None:
        """Finish the bar (once)."""
        if not self._closed:
            if not self._silent:
                self.meter.close(self._state)
            self._closed = True

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
