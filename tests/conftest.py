"""Test configuration: float64 and strict rank promotion for the whole suite.

Set `JAXROLL_TEST_FLOAT32=1` to run the suite in float32 instead (CI runs the core
tests that way too); tests that need float64 tolerances read `FLOAT64`.
"""

import os

import jax

FLOAT64 = os.environ.get("JAXROLL_TEST_FLOAT32", "0") != "1"
jax.config.update("jax_enable_x64", FLOAT64)
jax.config.update("jax_numpy_rank_promotion", "raise")

from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True, deadline=None, max_examples=30)
settings.register_profile("dev", deadline=None, max_examples=15)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
