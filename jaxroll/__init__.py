"""jaxroll: batch kinematics of two rigid bodies in rolling contact (Li & Canny 1990).

Importing jaxroll never changes JAX's global configuration. For float64 run
`jax.config.update("jax_enable_x64", True)` before creating arrays (or set the
environment variable `JAX_ENABLE_X64=1`).
"""

from . import curves as curves, viz as viz
from ._checks import PoseCheck as PoseCheck, pose_check as pose_check
from ._contact import Config as Config, ContactPair as ContactPair, Disk as Disk
from ._geometry import Geometry as Geometry, geometry as geometry
from ._holonomy import curvature_integral as curvature_integral, holonomy as holonomy
from ._lie import (
    ControllabilityReport as ControllabilityReport,
    GrowthVector as GrowthVector,
    LieBracket as LieBracket,
    Reachability as Reachability,
    SweepReport as SweepReport,
    controllability as controllability,
    growth_vector as growth_vector,
    hall_basis as hall_basis,
    lie_bracket as lie_bracket,
    lie_frame as lie_frame,
    rank_sweep as rank_sweep,
    reachability as reachability,
    sample_configs as sample_configs,
)
from ._lift import (
    Trajectory as Trajectory,
    lift as lift,
    lift_many as lift_many,
    rechart as rechart,
)
from ._plan._design import LoopDesign as LoopDesign, design_loop as design_loop
from ._plan._export import load_plan as load_plan, save_plan as save_plan
from ._plan._plan import plan as plan, plan_many as plan_many
from ._plan._types import Plan as Plan, Segment as Segment, config_error as config_error
from ._progress import Progress as Progress
from ._results import RESULTS as RESULTS
from ._surface import (
    AbstractSurface as AbstractSurface,
    Atlas as Atlas,
    Cylinder as Cylinder,
    Ellipsoid as Ellipsoid,
    ParametricSurface as ParametricSurface,
    Plane as Plane,
    Sphere as Sphere,
    Torus as Torus,
)

__version__ = "0.1.0"
