"""Shape and dtype aliases used in signatures across jaxroll."""

from typing import TypeAlias

from jaxtyping import Array, ArrayLike, Float, Int

Scalar: TypeAlias = Float[Array, ""]
ScalarLike: TypeAlias = Float[ArrayLike, ""]
Coords: TypeAlias = Float[Array, "2"]
Point: TypeAlias = Float[Array, "3"]
Frame: TypeAlias = Float[Array, "3 3"]
Mat2: TypeAlias = Float[Array, "2 2"]
Pose: TypeAlias = Float[Array, "4 4"]
State: TypeAlias = Float[Array, " n"]
ChartIndex: TypeAlias = int | Int[Array, ""]
