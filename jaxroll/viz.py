"""Pictures of plans and trajectories: `jr.viz.plane_trace`, `contact_curve`,
`time_series`, `plan_figure`, `animate`, `rank_map` (matplotlib, the `viz` extra;
imported only when a picture is drawn)."""

from ._viz import (
    ROLE_COLORS as ROLE_COLORS,
    animate as animate,
    contact_curve as contact_curve,
    plan_figure as plan_figure,
    plane_trace as plane_trace,
    rank_map as rank_map,
    role_color as role_color,
    segment_ranges as segment_ranges,
    time_series as time_series,
)
