"""jaxroll: batch kinematics of two rigid bodies in rolling contact (Li & Canny 1990).

Importing jaxroll never changes JAX's global configuration. For float64 run
`jax.config.update("jax_enable_x64", True)` before creating arrays (or set the
environment variable `JAX_ENABLE_X64=1`).
"""

from . import curves as curves, viz as viz
from ._brackets import (
    LieBracket as LieBracket,
    hall_basis as hall_basis,
    lie_bracket as lie_bracket,
    lie_frame as lie_frame,
)
from ._cache import enable_compilation_cache as enable_compilation_cache
from ._checks import (
    PoseCheck as PoseCheck,
    config_error as config_error,
    pose_check as pose_check,
)
from ._contact import Config as Config, ContactPair as ContactPair, Disk as Disk
from ._forms import Forms as Forms, Geometry as Geometry, PointFrame as PointFrame
from ._geometry import geometry as geometry
from ._holonomy import (
    HolonomyReport as HolonomyReport,
    curvature_integral as curvature_integral,
    holonomy as holonomy,
    holonomy_report as holonomy_report,
)
from ._implicit import (
    ImplicitSurface as ImplicitSurface,
    Superquadric as Superquadric,
)
from ._lift import (
    lift as lift,
    lift_many as lift_many,
    rechart as rechart,
)
from ._plan._design import LoopDesign as LoopDesign, design_loop as design_loop
from ._plan._disk import DiskPlanePlanner as DiskPlanePlanner
from ._plan._plan import (
    AbstractPlanner as AbstractPlanner,
    BallPlanePlanner as BallPlanePlanner,
    ConvexPlanePlanner as ConvexPlanePlanner,
    ShootingPlanner as ShootingPlanner,
    default_planner as default_planner,
    plan as plan,
    plan_many as plan_many,
)
from ._plan._region import (
    AbstractRegion as AbstractRegion,
    ChartBox as ChartBox,
    SurfaceBall as SurfaceBall,
)
from ._plan._shorten import shorten as shorten
from ._progress import Progress as Progress
from ._rank import (
    ControllabilityReport as ControllabilityReport,
    GrowthVector as GrowthVector,
    controllability as controllability,
    growth_vector as growth_vector,
    sample_configs as sample_configs,
)
from ._reach import Reachability as Reachability, reachability as reachability
from ._results import (
    RESULTS as RESULTS,
    JaxrollError as JaxrollError,
    result_from_name as result_from_name,
    result_message as result_message,
    result_name as result_name,
)
from ._roll import (
    CubicSpline as CubicSpline,
    PiecewiseConstant as PiecewiseConstant,
    roll as roll,
    roll_many as roll_many,
)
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
from ._svd import singular_values as singular_values
from ._sweep import SweepReport as SweepReport, rank_sweep as rank_sweep
from ._types import (
    Plan as Plan,
    Segment as Segment,
    Trajectory as Trajectory,
    load_plan as load_plan,
    save_plan as save_plan,
)

__version__ = "0.1.0"
