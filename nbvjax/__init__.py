"""nbvjax: next-best-view in-hand 3D object modeling in JAX.

Implements Krainin, Curless & Fox, "Autonomous Generation of Complete 3D Object Models Using Next Best
View Manipulation Planning" (ICRA 2011) as pure, jit-able functions over equinox pytrees.
"""

from nbvjax.camera import Intrinsics, look_at, pixel_rays, project
from nbvjax.kinematics import Robot, forward_kinematics
from nbvjax.sensor import DepthSensor
from nbvjax.surface import ConfidenceMesh, extract_mesh
from nbvjax.volume import Volume, integrate, integrate_frames

__all__ = [
    "ConfidenceMesh",
    "DepthSensor",
    "Intrinsics",
    "Robot",
    "Volume",
    "extract_mesh",
    "forward_kinematics",
    "integrate",
    "integrate_frames",
    "look_at",
    "pixel_rays",
    "project",
]
__version__ = "0.1.0"
