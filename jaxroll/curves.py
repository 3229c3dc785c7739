"""Contact curves for `jr.lift`: `jr.curves.Polyline`, `Circle`, `Arc`, `FourierLoop`,
`Spline`, `Geodesic`, `GeodesicCircle`, `UserCurve` (any jit-able `t -> q(t)`)."""

from ._curves import (
    AbstractCurve as AbstractCurve,
    Arc as Arc,
    Circle as Circle,
    FourierLoop as FourierLoop,
    Geodesic as Geodesic,
    GeodesicCircle as GeodesicCircle,
    Polyline as Polyline,
    Spline as Spline,
    UserCurve as UserCurve,
    as_curve as as_curve,
)
