"""Shape and dtype aliases used in signatures across jaxroll."""

from collections.abc import Sequence
from typing import TypeAlias

from jaxtyping import Array, ArrayLike, Float, Int

Scalar: TypeAlias = Float[Array, ""]
ScalarLike: TypeAlias = Float[ArrayLike, ""]
# What constructors accept and turn into arrays themselves: arrays, scalars and nested
# sequences of numbers, e.g. `Polyline([[0, 0], [1, 0]])` or `Config(p, (0, 1))`.
ArrayLikeOrSequence: TypeAlias = ArrayLike | Sequence
Coords: TypeAlias = Float[ArrayLike, "2"]  # NumPy or JAX
Point: TypeAlias = Float[Array, "3"]
Frame: TypeAlias = Float[Array, "3 3"]
Mat2: TypeAlias = Float[Array, "2 2"]
Pose: TypeAlias = Float[Array, "4 4"]
State: TypeAlias = Float[Array, " n"]
ChartIndex: TypeAlias = int | Int[ArrayLike, ""]
# A configuration as its coordinates (u1, v1, u2, v2, psi), meaning charts (0, 0); the
# disk's has 4. Public functions take `Config | ConfigCoords` (see `jr.Config`).
ConfigCoords: TypeAlias = Float[ArrayLike, " dim"]
BatchConfigCoords: TypeAlias = Float[ArrayLike, "*batch dim"]
