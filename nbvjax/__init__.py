"""nbvjax: next-best-view in-hand 3D object modeling in JAX.

Implements Krainin, Curless & Fox, "Autonomous Generation of Complete 3D Object Models Using Next Best
View Manipulation Planning" (ICRA 2011) as pure, jit-able functions over equinox pytrees.

What a notebook types is here: fusion (``Volume``, ``integrate``, ``extract_mesh``), view quality
(``surface_field``, ``view_gains``), Alg. 1 and Sec. IV (``select_view``, ``select_grasp``, ``PlanConfig``),
the whole loop (``run_scan``, ``ScanConfig``; the simulator's ``Realism``), tracking (``register_frame``,
``register_frames``) and the metrics (``evaluate``). The simulator is
``nbvjax.sim``, the browser viewer ``nbvjax.viewer``, plots ``nbvjax.plot``.
"""

from nbvjax.camera import Intrinsics, look_at, pixel_rays, project
from nbvjax.gain import view_gains
from nbvjax.kinematics import Robot, forward_kinematics
from nbvjax.metrics import evaluate
from nbvjax.planner import PlanConfig, select_grasp, select_view
from nbvjax.raycast import surface_field
from nbvjax.scan import ScanConfig, run_scan
from nbvjax.sensor import DepthSensor
from nbvjax.sim.realism import Realism
from nbvjax.surface import ConfidenceMesh, extract_mesh
from nbvjax.tracking import register_frame, register_frames
from nbvjax.views import fibonacci_directions
from nbvjax.volume import Volume, integrate, integrate_frames

__all__ = [
    "ConfidenceMesh",
    "DepthSensor",
    "Intrinsics",
    "PlanConfig",
    "Realism",
    "Robot",
    "ScanConfig",
    "Volume",
    "evaluate",
    "extract_mesh",
    "fibonacci_directions",
    "forward_kinematics",
    "integrate",
    "integrate_frames",
    "look_at",
    "pixel_rays",
    "project",
    "register_frame",
    "register_frames",
    "run_scan",
    "select_grasp",
    "select_view",
    "surface_field",
    "view_gains",
]
__version__ = "0.1.0"
