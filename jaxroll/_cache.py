"""JAX's persistent compilation cache, turned on for jaxroll's programs.

Every jaxroll entry point runs one compiled program without host callbacks (checks
are result codes raised after the program returns, `jaxroll._results`), so every
program can be stored in JAX's persistent cache: a later process that builds the same
program (same structure, any values) loads it instead of compiling it again. Interior
save times are written by the solver (`jaxroll/_saving.py`), not by
`diffrax.SaveAt(ts=...)`, whose checks of `ts` would be host callbacks.

With the cache on, jaxroll also stores its programs themselves, exported, in
`<cache>/programs/`, so that a later process skips their tracing as well
(`jaxroll/_stored.py`).
"""

import os

__all__ = ["enable_compilation_cache"]

_ENV = "JAXROLL_CACHE_DIR"


def default_cache_dir() -> str:
    """`$JAXROLL_CACHE_DIR` if set, else `$XDG_CACHE_HOME/jaxroll/jax` (default
    `~/.cache/jaxroll/jax`)."""
    env = os.environ.get(_ENV)
    if env:
        return env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(
        os.path.expanduser("~"), ".cache"
    )
    return os.path.join(base, "jaxroll", "jax")


def enable_compilation_cache(path: str | os.PathLike | None = None) -> str:
    """Turn on JAX's persistent compilation cache in the folder `path` (default
    `$JAXROLL_CACHE_DIR`, else `~/.cache/jaxroll/jax`) and return the folder.

    Sets `jax_compilation_cache_dir` and stores every program, however small or fast
    to compile (`jax_persistent_cache_min_compile_time_secs = 0`,
    `jax_persistent_cache_min_entry_size_bytes = -1`). Idempotent: calling it again
    with the same folder changes nothing; another folder switches to it. Call it
    early (right after `import jaxroll`); it applies to every JAX program compiled
    afterwards in this process, jaxroll's or not. jaxroll's own programs are then
    also exported and kept in `<folder>/programs/`, and later processes call them
    without tracing them again (only calls whose static parts are jaxroll's own
    surfaces, curves and options, not user functions; see the README's "Start-up
    and the compilation cache").

    Raises `OSError` if the folder cannot be created.

    **Example:**

        import jaxroll as jr
        jr.enable_compilation_cache()  # e.g. '/home/me/.cache/jaxroll/jax'
        traj = jr.lift(pair, p0, curve)  # compiled once, loaded in later processes
    """
    import jax
    from jax.experimental.compilation_cache import compilation_cache as cc

    folder = os.path.abspath(
        os.path.expanduser(os.fspath(default_cache_dir() if path is None else path))
    )
    os.makedirs(folder, exist_ok=True)
    if jax.config.jax_compilation_cache_dir != folder:
        jax.config.update("jax_compilation_cache_dir", folder)
        # JAX decides once per process whether the cache is in use (at the first
        # compilation); start that decision again for the new folder.
        cc.reset_cache()
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return folder
